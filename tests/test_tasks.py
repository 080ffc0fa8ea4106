import math

import pytest
import torch
import torch.nn.functional as F

from meteornet.config import as_run_config
from meteornet.tasks import Classification, SceneFlow, Segmentation


def test_segmentation_loss_is_the_originals_weighted_mean():
    torch.manual_seed(0)
    task = Segmentation(num_classes=3, ignore_index=-1)
    task.class_weights = torch.tensor([0.5, 2.0, 1.0])
    logits = torch.randn(2, 2, 4, 3)
    labels = torch.tensor([[[0, 1, 2, -1], [1, 1, 0, 2]], [[2, 2, 2, 0], [-1, -1, 1, 0]]])
    got = task.loss(logits, {"labels": labels})
    # by hand: sum_i w[y_i] * CE_i over the labelled points / the number of labelled points
    total, n = 0.0, 0
    for lg, y in zip(logits.reshape(-1, 3), labels.reshape(-1)):
        if y < 0:
            continue
        total += float(task.class_weights[y]) * float(-torch.log_softmax(lg, 0)[y])
        n += 1
    assert float(got) == pytest.approx(total / n, rel=1e-6)


def test_class_weights_from_training_frequencies():
    task = Segmentation(num_classes=3)
    data = [{"labels": torch.tensor([[0, 0, 0, 1]])}, {"labels": torch.tensor([[0, 1, -1, -1]])}]
    task.setup(None, data, as_run_config({"train": {"class_weights": "auto"}}))
    freq = torch.tensor([4 / 6, 2 / 6, 0.0])
    assert torch.allclose(task.class_weights, (1 / torch.log(1.2 + freq)).float())
    with pytest.raises(ValueError, match=r"training sample 0 has labels outside \[0, 3\)"):
        task.setup(None, [{"labels": torch.tensor([[0, 3]])}], as_run_config({"train": {"class_weights": "auto"}}))
    task.setup(None, data, as_run_config({"train": {"class_weights": "none"}}))
    assert task.class_weights is None


def test_segmentation_meter_scores_the_newest_frame():
    task = Segmentation(num_classes=2)
    m = task.meter()
    logits = torch.zeros(1, 2, 3, 2)
    logits[0, 0, :, 0] = 1  # frame 0 predicted all 0
    logits[0, 1, :, 1] = 1  # frame 1 (newest) predicted all 1
    m.update(logits, {"labels": torch.tensor([[[1, 1, 1], [1, 1, 0]]])})
    s = m.compute()
    assert s["iou"] == pytest.approx([0.0, 2 / 3]) and s["overall_acc"] == pytest.approx(2 / 3)


def test_flow_loss_is_masked_and_the_target_is_never_shown():
    task = SceneFlow()
    out = torch.zeros(1, 3, 3)
    flow = torch.tensor([[[1.0, 0, 0], [0, 2, 0], [5, 5, 5]]])
    mask = torch.tensor([[True, True, False]])
    assert float(task.loss(out, {"flow": flow, "mask": mask})) == pytest.approx((1 + 4) / 2)

    class Spy(torch.nn.Module):
        grouping = "chained"

        def forward(self, points, features=None, *, backward_flow=None):
            self.seen = backward_flow
            return points[:, -2]

    spy = Spy()
    bf = torch.ones(1, 3, 3, 3)
    task.forward(spy, {"points": torch.zeros(1, 3, 3, 3), "backward_flow": bf})
    assert spy.seen[:, -1].abs().sum() == 0 and torch.equal(spy.seen[:, :-1], bf[:, :-1])
    assert bf[:, -1].sum() == 9  # the batch itself is left alone


def test_flow_meter_matches_the_metric_on_all_points():
    from meteornet.metrics import scene_flow_metrics

    torch.manual_seed(1)
    m = SceneFlow().meter()
    preds, gts = [], []
    for _ in range(3):
        p, g, k = torch.randn(2, 5, 3), torch.randn(2, 5, 3), torch.rand(2, 5) > 0.3
        m.update(p, {"flow": g, "mask": k})
        preds.append(p[k]), gts.append(g[k])
    assert m.compute() == scene_flow_metrics(torch.cat(preds), torch.cat(gts))


def test_flow_meter_scores_moving_points_apart_where_the_data_mark_them():
    torch.manual_seed(2)
    m = SceneFlow().meter()
    err_moving, err_static, acc = [], [], []
    for _ in range(3):
        p, g = torch.randn(2, 40, 3), torch.randn(2, 40, 3)
        k, mov = torch.rand(2, 40) > 0.2, torch.rand(2, 40) > 0.6
        m.update(p, {"flow": g, "mask": k, "moving": mov})
        e, n = (p - g).norm(dim=-1).double(), g.norm(dim=-1).double()
        err_moving.append(e[k & mov]), err_static.append(e[k & ~mov])
        acc.append(((e < 0.1) | (e < 0.1 * n))[k & mov])
    out = m.compute()
    em, es = torch.cat(err_moving), torch.cat(err_static)
    assert out["count_moving"] == em.numel() and out["count"] == em.numel() + es.numel()
    assert out["epe_moving"] == pytest.approx(float(em.mean())) and out["epe_static"] == pytest.approx(float(es.mean()))
    assert out["acc_relaxed_moving"] == pytest.approx(float(torch.cat(acc).double().mean()))
    assert out["epe"] == pytest.approx(float(torch.cat([em, es]).mean()))


def test_flow_meter_static_offset_is_the_error_a_scene_s_static_points_share():
    m = SceneFlow().meter()
    g = torch.randn(2, 50, 3)
    mov = torch.zeros(2, 50, dtype=torch.bool)
    mov[:, :10] = True
    noise = torch.randn(2, 50, 3)
    noise -= noise[:, 10:].mean(1, keepdim=True)  # zero mean over each scene's static points
    shift = torch.tensor([[[0.3, 0.0, 0.0]], [[0.0, -0.4, 0.0]]])  # scene 0 off by 0.3 m, scene 1 by 0.4 m
    p = g + noise + shift
    p[:, :10] += 5.0  # moving points' errors do not count
    m.update(p, {"flow": g, "mask": torch.ones(2, 50, dtype=torch.bool), "moving": mov})
    out = m.compute()
    assert out["static_offset"] == pytest.approx(0.35)
    exact = SceneFlow().meter()
    exact.update(g + noise, {"flow": g, "mask": torch.ones(2, 50, dtype=torch.bool), "moving": mov})
    assert exact.compute()["static_offset"] == pytest.approx(0.0, abs=1e-6)  # float32 inputs


def test_classification_sequence_accuracy_sums_clip_softmax():
    task = Classification()
    m = task.meter()
    # sequence 0 (label 1): clips say 0 (barely) and 1 (strongly) -> summed softmax says 1
    logits = torch.tensor([[0.2, 0.0], [0.0, 5.0], [3.0, 0.0]])
    m.update(logits, {"label": torch.tensor([1, 1, 0]), "sequence_id": torch.tensor([0, 0, 7])})
    s = m.compute()
    assert s["clip_acc"] == pytest.approx(2 / 3) and s["seq_acc"] == 1.0
    assert s["num_sequences"] == 2 and s["num_clips"] == 3
    assert s["per_class_acc"] == [1.0, 1.0]
    loss = task.loss(logits, {"label": torch.tensor([1, 1, 0])})
    assert float(loss) == pytest.approx(float(F.cross_entropy(logits, torch.tensor([1, 1, 0]))))
    assert math.isfinite(float(loss))


def test_chained_flow_reads_the_given_backward_flows_or_estimates_them_by_icp():
    from meteornet.ops.rigid import rigid_backward_flow

    class Probe(torch.nn.Module):  # a chained-grouping network that keeps what it was given
        grouping = "chained"

        def forward(self, points, features=None, backward_flow=None):
            self.seen = backward_flow
            return torch.zeros(points.shape[0], points.shape[2], 3)

    g = torch.Generator().manual_seed(0)
    pts = torch.rand(1, 3, 300, 3, generator=g) * 20
    pts[:, 1] += torch.tensor([0.7, 0.0, 0.0])  # the frames move rigidly
    pts[:, 2] += torch.tensor([1.4, 0.0, 0.0])
    batch = {"points": pts, "backward_flow": torch.randn(1, 3, 300, 3, generator=g), "flow": torch.zeros(1, 300, 3),
             "mask": torch.ones(1, 300, dtype=torch.bool)}
    probe = Probe()
    SceneFlow().forward(probe, batch)
    want = batch["backward_flow"].clone()
    want[:, -1] = 0  # the target's inverse is never shown
    assert torch.equal(probe.seen, want)
    SceneFlow("icp").forward(probe, batch)
    est = rigid_backward_flow(pts)
    est[:, -1] = 0
    assert torch.equal(probe.seen, est) and est[0, 1].abs().max() > 0.1
    SceneFlow("zero").forward(probe, batch)
    assert torch.equal(probe.seen, torch.zeros_like(pts))
    with pytest.raises(ValueError, match="backward_flow must be 'given', 'icp' or 'zero'"):
        SceneFlow("exact")
