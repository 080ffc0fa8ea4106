"""The ``*-original`` presets hold the released training scripts' values (docs/training.md cites
each with its source line) and build the released network."""

import re
from pathlib import Path

import pytest

from meteornet.config import as_run_config, list_presets, resolve_config
from meteornet.engine.build import bn_momentum, build_model, lr_factor
from meteornet.models import count_parameters

DOC = Path(__file__).resolve().parents[1] / "docs" / "training.md"

# the released values: xingyul/meteornet action_cls/command_train.sh, semantic_seg_synthia/
# command_train_direct.sh and command_train_chained_flow.sh, xingyul/flownet3d command_train.sh;
# the schedules of every train.py (decay 0.7 every 200k samples, floor 1e-5, BN 0.5 halved)
RELEASED = {
    "msr-action": {"lr": 1e-3, "batch_size": 16, "epochs": 150, "num_points": 2048, "params": 16_877_620},
    "synthia-direct": {"lr": 1.6e-3, "batch_size": 12, "epochs": 150, "num_points": 8192, "params": 1_444_172},
    "synthia-chained": {"lr": 1e-3, "batch_size": 8, "epochs": 150, "num_points": 8192, "params": 1_444_172},
    "flownet3d": {"lr": 1e-3, "batch_size": 16, "epochs": 151, "num_points": 2048, "params": 1_230_083},
}
ORIGINAL = [p for p in list_presets() if p.endswith("-original")]


def _kind(name: str) -> str:
    if name.startswith("msr-action"):
        return "msr-action"
    if name.startswith("synthia"):
        return "synthia-chained" if "chained" in name else "synthia-direct"
    return "flownet3d"


def test_there_is_an_original_preset_per_paper_variant():
    assert sorted(ORIGINAL) == sorted([f"msr-action-{t}f-original" for t in (4, 8, 12, 16, 24)]
                                      + [f"synthia-seg-{t}f-{g}-original" for t in (2, 3) for g in ("direct", "chained")]
                                      + ["flow-ft3d-flownet3d-original"])


@pytest.mark.parametrize("name", ORIGINAL)
def test_an_original_preset_holds_the_released_values(name):
    rc = as_run_config(resolve_config(preset=name, overrides=["data.root=."]))
    want = RELEASED[_kind(name)]
    t = rc.train
    assert (t.lr, t.batch_size, t.epochs) == (want["lr"], want["batch_size"], want["epochs"])
    assert rc.data.params["num_points"] == want["num_points"]
    assert (t.lr_decay, t.decay_samples, t.lr_min, t.bn_momentum, t.weight_decay) == (0.7, 200_000, 1e-5, "original", 0.0)
    # the schedules as the released code computes them (staircase, in samples = steps x batch)
    steps_per_decay = 200_000 / t.batch_size
    assert lr_factor(int(steps_per_decay) - 1, t) == 1.0 and lr_factor(int(steps_per_decay) + 1, t) == pytest.approx(0.7)
    assert lr_factor(10**9, t) == pytest.approx(1e-5 / t.lr)
    assert bn_momentum(0, t) == 0.5 and bn_momentum(int(steps_per_decay) + 1, t) == 0.25 and bn_momentum(10**9, t) == 0.01
    model = build_model(rc)
    assert count_parameters(model) == want["params"]
    if _kind(name) != "flownet3d":
        assert rc.model["fidelity"] == "original" and model.fidelity == "original"
    if name.startswith("synthia"):
        assert rc.eval.absent_classes == "all" and rc.train.class_weights == "auto"
        assert rc.model["grouping"] == ("chained" if "chained" in name else "direct")
    if name.startswith("msr"):
        assert rc.data.augment["scale"] == [0.9, 1.1] and rc.data.augment["scale_per_axis"] is True


def test_the_docs_cite_every_released_value():
    text = DOC.read_text()
    section = text[text.index("## The released training"):]
    for cite in ("command_train.sh:12", "command_train_direct.sh:12", "command_train_chained_flow.sh:13",
                 "command_train.sh:11", "command_train_direct.sh:11", "command_train_chained_flow.sh:12",
                 "command_train.sh:10", "train.py:68-71", "msr_dataset.py:65", "synthia_dataset_direct.py:200",
                 "--max_epoch 151"):
        assert cite in section, cite
    for name in ("msr-action-{4,8,12,16,24}f-original", "synthia-seg-{2,3}f-{direct,chained}-original",
                 "flow-ft3d-flownet3d-original"):
        assert name in section
    assert re.search(r"half_crop_w_context", section)  # what is still not the released training is said
