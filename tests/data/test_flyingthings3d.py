import json

import numpy as np
import pytest
import torch

from meteornet.cli import main
from meteornet.data.real.flyingthings3d import (
    backproject,
    frame_points,
    read_pfm,
    sample_list,
    scene_flow,
    visible_next,
    write_pfm,
)
from meteornet.data.real.flyingthings3d import check_flyingthings3d, prepare_flyingthings3d
from meteornet.data.real.scene_flow_files import FlyingThings3DMultiFrame

H, W = 6, 8


def test_pfm_round_trip_and_row_order(tmp_path):
    img = np.arange(H * W, dtype=np.float32).reshape(H, W)
    write_pfm(tmp_path / "a.pfm", img)
    raw = (tmp_path / "a.pfm").read_bytes()
    assert raw.startswith(b"Pf\n8 6\n-1.0\n")
    first_stored = np.frombuffer(raw[len(b"Pf\n8 6\n-1.0\n"):], "<f4", count=W)
    np.testing.assert_array_equal(first_stored, img[-1])  # PFM stores the bottom row first
    np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), img)
    rgb = np.random.default_rng(0).normal(size=(H, W, 3)).astype(np.float32)
    write_pfm(tmp_path / "b.pfm", rgb)
    np.testing.assert_array_equal(read_pfm(tmp_path / "b.pfm"), rgb)
    # big-endian (positive scale), as some writers produce
    (tmp_path / "c.pfm").write_bytes(b"Pf\n2 1\n1.0\n" + np.array([1.5, -2.0], ">f4").tobytes())
    np.testing.assert_array_equal(read_pfm(tmp_path / "c.pfm"), [[1.5, -2.0]])
    (tmp_path / "d.pfm").write_bytes(b"P6\n2 1\n255\n")
    with pytest.raises(ValueError, match="d.pfm: not a PFM file"):
        read_pfm(tmp_path / "d.pfm")
    (tmp_path / "e.pfm").write_bytes(b"Pf\n4 4\n-1.0\n" + b"\x00" * 12)
    with pytest.raises(ValueError, match="e.pfm: PFM data is 12 bytes, 4 x 4 x 1 needs 64"):
        read_pfm(tmp_path / "e.pfm")


def test_known_pixel_geometry():
    # pixel (u, v) = (3, 2) at disparity 50: z = 1050 / 50 = 21, x = (3 - 480) * 21 / 1050, y = (2 - 270) * 21 / 1050
    p = backproject(np.array([3.0]), np.array([2.0]), np.array([50.0]))
    np.testing.assert_allclose(p, [[-9.54, -5.36, 21.0]])
    disp = np.full((H, W), 50.0, np.float32)
    disp[0, :] = 20.0  # z = 52.5: beyond the depth cut of 35
    disp[1, 0] = 0.0  # no depth
    idx, pts = frame_points(disp)
    assert len(idx) == H * W - W - 1 and 0 not in idx and W not in idx
    # moves by optical flow (+2, -1) px and disparity change +10: z2 = 1050 / 60 = 17.5
    dc = np.full((H, W), 10.0, np.float32)
    of = np.zeros((H, W, 3), np.float32)
    of[..., 0], of[..., 1] = 2.0, -1.0
    flow = scene_flow(disp, dc, of, idx, pts)
    k = list(idx).index(2 * W + 3)
    want = backproject(np.array([5.0]), np.array([1.0]), np.array([60.0]))[0] - p[0]
    np.testing.assert_allclose(flow[k], want, rtol=1e-6)
    np.testing.assert_allclose(flow[k], [(5 - 480) * 17.5 / 1050 + 9.54, (1 - 270) * 17.5 / 1050 + 5.36, -3.5], rtol=1e-6)
    # visibility: the next frame sees disparity 60 where the points land, except one pixel hidden
    # behind a nearer surface (disparity 80) and the points that leave the image (v = 2 -> 1 ... fine,
    # u = 6, 7 -> 8, 9 leave)
    nxt = np.full((H, W), 60.0, np.float32)
    nxt[1, 5] = 80.0  # where pixel (3, 2) lands
    vis = visible_next(disp, dc, of, nxt, idx, tol=1.0)
    u, v = idx % W, idx // W
    assert not vis[k]
    np.testing.assert_array_equal(vis[u >= 6], False)
    assert vis[(u < 6) & ~((u == 3) & (v == 2))].all()


def _video(raw, split, letter, number, frames, shift):
    """A plane at disparity 50 (z = 21) moving 1 px right per frame, disparity change 0,
    with a far background row (beyond the depth cut)."""
    for f in frames:
        disp = np.full((H, W), 50.0, np.float32)
        disp[0] = 20.0
        d = raw / "disparity" / split / letter / number / "left"
        d.mkdir(parents=True, exist_ok=True)
        write_pfm(d / f"{f:04d}.pfm", disp)
        for direction, sign, name in (("into_future", 1, "OpticalFlowIntoFuture"), ("into_past", -1, "OpticalFlowIntoPast")):
            dc = raw / "disparity_change" / split / letter / number / direction / "left"
            fl = raw / "optical_flow" / split / letter / number / direction / "left"
            dc.mkdir(parents=True, exist_ok=True)
            fl.mkdir(parents=True, exist_ok=True)
            write_pfm(dc / f"{f:04d}.pfm", np.zeros((H, W), np.float32))
            of = np.zeros((H, W, 3), np.float32)
            of[..., 0] = sign * shift
            write_pfm(fl / f"{name}_{f:04d}_L.pfm", of)


def test_prepare_check_load_and_train(tmp_path, capsys):
    raw = tmp_path / "raw"
    _video(raw, "TRAIN", "A", "0000", range(6, 10), 1.0)  # one 4-frame sample (t = 8)
    _video(raw, "TRAIN", "B", "0003", range(6, 11), 1.0)  # two (t = 8, 9)
    _video(raw, "TEST", "A", "0001", range(6, 10), 1.0)
    assert [c[2] for c in sample_list(raw, "TRAIN", None, 0)] == [8, 8, 9]
    assert len(sample_list(raw, "TRAIN", 2, 0)) == 2 and sample_list(raw, "TRAIN", 2, 0) == sample_list(raw, "TRAIN", 2, 0)
    out = tmp_path / "prepared"
    assert main(["data", "prepare", "flyingthings3d", "--raw", str(raw), "--out", str(out), "--points", "16",
                 "--workers", "1"]) == 0
    assert "4 written" in capsys.readouterr().out  # 3 train + 1 test
    files = sorted((out / "train").glob("*.npz"))
    assert [f.name for f in files] == ["A_0000_0008.npz", "B_0003_0008.npz", "B_0003_0009.npz"]
    with np.load(files[0]) as z:
        assert {"points1", "points2", "points3", "points4", "flow", "mask", "backward_flow1", "backward_flow3"} <= set(z.files)
        p1, flow, mask, bf = z["points1"], z["flow"], z["mask"], z["backward_flow1"]
    assert p1.shape == (16, 3)
    np.testing.assert_allclose(p1[:, 2], 21.0, rtol=1e-6)  # the far row (z = 52.5) is cut
    np.testing.assert_allclose(flow, np.tile([21.0 / 1050, 0, 0], (16, 1)), atol=1e-6)  # 1 px at z = 21
    np.testing.assert_allclose(bf, -flow, atol=1e-6)
    u = np.rint(p1[:, 0] * 1050 / 21 + 480)
    np.testing.assert_array_equal(mask, u < W - 1)  # the last column leaves the image
    assert check_flyingthings3d(out) == []
    again = prepare_flyingthings3d(raw, out, workers=1, progress=False, num_points=16)
    assert not again.written and len(again.skipped) == 4

    ds = FlyingThings3DMultiFrame(out, "train", num_frames=3, num_points=8)
    item = ds[0]
    assert item["points"].shape == (3, 8, 3) and item["flow"].shape == (8, 3) and item["backward_flow"].shape == (3, 8, 3)
    np.testing.assert_allclose(item["backward_flow"][1], -item["flow"], atol=1e-6)  # reference frame t -> t-1
    assert torch.equal(item["backward_flow"][2], torch.zeros(8, 3))  # frame t+1's is not in the file

    run = tmp_path / "run"
    rc = main(["train", "--preset", "flow-ft3d-meteornet-3f-chained", "--out", str(run), f"data.root={out}",
               "data.params.num_points=16", "model.npoints=[8,4,2,2]", "train.epochs=1", "train.batch_size=2",
               "log.progress=never", "log.tensorboard=false"])
    assert rc == 0
    res = json.loads((run / "results.json").read_text())
    assert res["split"] == "test" and "MeteorNet multi-frame FlyingThings3D" in res["protocol"] and res["metrics"]["epe"] >= 0

    # damage
    with np.load(files[1]) as z:
        d = dict(z)
    np.savez(files[1], **{**d, "mask": np.zeros(16, bool)})
    np.savez(files[2], **{k: v for k, v in d.items() if k != "points3"})
    d["flow"] = d["flow"].copy()
    d["flow"][0, 0] = np.inf
    np.savez(out / "test" / "A_0001_0008.npz", **d)
    text = "\n".join(check_flyingthings3d(out))
    assert "B_0003_0008.npz: mask is all False" in text
    assert "B_0003_0009.npz lacks key(s) points3" in text
    assert "A_0001_0008.npz: flow holds NaN or inf" in text
    (out / "test" / "A_0001_0008.npz").unlink()
    assert any("the test split is empty" in p for p in check_flyingthings3d(out))


def _flownet3d_reference(disp, disp_next, dchange, oflow):
    """FlowNet3D's proc_dataset_gen_point_pairs_color.py for every pixel, written from its text:
    arrays as its load_pfm returns them (rows bottom first), y' = row, centre (480, 270)."""
    disp, disp_next, dchange, oflow = (a[::-1].astype(np.float64) for a in (disp, disp_next, dchange, oflow))
    h, w = disp.shape
    depth, depth_next, future_depth = 1050.0 / disp, 1050.0 / disp_next, 1050.0 / (disp + dchange)

    def pos(y, x, d):
        return np.array([(x - 480.0) * d / 1050.0, (y - 270.0) * d / 1050.0, d])

    def bilinear(vmap, y, x):
        x1, y1 = int(x), int(y)
        x2, y2 = min(x1 + 1, w - 1), min(y1 + 1, h - 1)
        return (vmap[y1, x1] * (x2 - x) * (y2 - y) + vmap[y1, x2] * (x - x1) * (y2 - y)
                + vmap[y2, x1] * (x2 - x) * (y - y1) + vmap[y2, x2] * (x - x1) * (y - y1))

    out = []
    for y in range(h):
        for x in range(w):
            if depth[y, x] >= 35:
                continue
            p1 = pos(y, x, depth[y, x])
            fx, fy = x + oflow[y, x, 0], y - oflow[y, x, 1]
            flow = pos(fy, fx, future_depth[y, x]) - p1
            inside = 0 < fy < h and 0 < fx < w
            mask = inside and bilinear(depth_next, fy, fx) - future_depth[y, x] > -0.5
            out.append((p1, flow, mask))
    return out


def test_flownet3d_axes_and_mask_rule_follow_its_recipe(tmp_path):
    """A scene prepared with axes=flownet3d and mask_rule=flownet3d gives the same points, flows
    and masks as FlowNet3D's own preparation of the same PFM files; axes=image is the y-down
    mirror of it (y_FlowNet3D = -y + (H - 1 - 540) z / 1050)."""
    from meteornet.data.real.flyingthings3d import prepare_sample, to_flownet3d

    rng = np.random.default_rng(3)
    raw = tmp_path / "raw"
    base = raw / "disparity" / "TRAIN" / "A" / "0000" / "left"
    base.mkdir(parents=True)
    dcd = raw / "disparity_change" / "TRAIN" / "A" / "0000" / "into_future" / "left"
    ofd = raw / "optical_flow" / "TRAIN" / "A" / "0000" / "into_future" / "left"
    dcd.mkdir(parents=True)
    ofd.mkdir(parents=True)
    disps = {}
    for f in range(6, 10):
        disps[f] = rng.uniform(40, 60, (H, W)).astype(np.float32)
        disps[f][0, :3] = 20.0  # beyond the depth cut
        write_pfm(base / f"{f:04d}.pfm", disps[f])
    dc = rng.uniform(-3, 3, (H, W)).astype(np.float32)
    of = np.zeros((H, W, 3), np.float32)
    of[..., :2] = rng.uniform(-2.5, 2.5, (H, W, 2))
    write_pfm(dcd / "0008.pfm", dc)
    write_pfm(ofd / "OpticalFlowIntoFuture_0008_L.pfm", of)
    n = int((1050.0 / disps[8] < 35).sum())
    for axes in ("flownet3d", "image"):
        prepare_sample(raw, "TRAIN", "A", "0000", 8, tmp_path / f"{axes}.npz", n, 0, axes=axes, mask_rule="flownet3d")
    ref = _flownet3d_reference(disps[8], disps[9], dc, of)
    assert len(ref) == n
    with np.load(tmp_path / "flownet3d.npz") as z:
        p1, flow, mask = z["points1"].astype(np.float64), z["flow"].astype(np.float64), z["mask"]
    for p, fl, m in ref:  # every pixel once (all n drawn), in another order
        k = int(np.argmin(np.abs(p1 - p).sum(1)))
        np.testing.assert_allclose(p1[k], p, atol=1e-4)
        np.testing.assert_allclose(flow[k], fl, atol=1e-4)
        assert bool(mask[k]) == m
    assert 0 < mask.sum() < n  # the rule rejects some points and keeps others on this scene
    with np.load(tmp_path / "image.npz") as z:
        np.testing.assert_allclose(z["points1"] @ to_flownet3d(H).T, p1, atol=1e-4)
        np.testing.assert_allclose(z["flow"] @ to_flownet3d(H).T, flow, atol=1e-4)
    with pytest.raises(ValueError, match="axes must be 'flownet3d'"):
        prepare_flyingthings3d(raw, tmp_path / "x", axes="up")
