import pytest
import torch

from meteornet.config import (
    DEFAULTS,
    ConfigError,
    as_run_config,
    list_presets,
    parse_override,
    read_preset,
    resolve_config,
    run_dir,
)


def test_every_preset_resolves_and_builds(tmp_path):
    from meteornet.engine.build import build_model

    names = list_presets()
    for task in ("action", "seg", "flow"):
        assert f"{task}-synthetic-quick" in names and f"{task}-synthetic" in names
    for name in names:
        cfg = resolve_config(preset=name)
        assert cfg["name"] == name and cfg["task"] in ("cls", "seg", "flow")
        with torch.device("meta"):  # every constructor runs; no memory for the weights (NTU's P4Transformer: 126M)
            assert build_model(as_run_config(cfg)).config["name"] == cfg["model"]["name"]


def test_layers_merge_in_order(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("train:\n  epochs: 3\n  lr: 0.01\nmodel:\n  npoints: [64, 32, 16, 8]\n")
    cfg = resolve_config(f, preset="flow-synthetic-quick", overrides=["train.lr=5e-4", "data.params.noise=0.0", "name=x"])
    assert cfg["train"]["epochs"] == 3 and cfg["train"]["lr"] == 5e-4  # file over preset, override over file
    assert cfg["model"] == {"name": "meteornet_flow", "in_channels": 0, "npoints": [64, 32, 16, 8],
                            "sa_radius": [0.61, 0.91, 1.3, 2.7], "width": 0.25}
    assert cfg["data"]["params"]["noise"] == 0.0 and cfg["data"]["params"]["num_points"] == 512
    assert cfg["data"]["params"]["extent"] == 6.0  # the preset's other params are kept
    assert cfg["train"]["batch_size"] == 8 and cfg["train"]["lr_decay"] == DEFAULTS["train"]["lr_decay"]
    assert str(run_dir(cfg)) == "runs/x"


def test_unknown_keys_are_named_with_a_suggestion():
    with pytest.raises(ConfigError, match=r"unknown config key 'train.epoch' \(did you mean train.epochs\?\)"):
        resolve_config(preset="seg-synthetic-quick", overrides=["train.epoch=3"])
    with pytest.raises(ConfigError, match="unknown config key 'trian'"):
        resolve_config(preset="seg-synthetic-quick", overrides=["trian.epochs=3"])
    with pytest.raises(ConfigError, match=r"unknown preset 'seg-synthetic-quik' \(did you mean seg-synthetic-quick"):
        resolve_config(preset="seg-synthetic-quik")


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("task=detect", "task must be one of cls, seg, flow"),
        ("num_frames=0", "num_frames must be an integer >= 1"),
        ("train.batch_size=0", "train.batch_size must be an integer >= 1"),
        ("train.lr=-1", "train.lr must be a positive number"),
        ("train.num_workers=-2", "train.num_workers must be an integer >= 0"),
        ("train.class_weights=inverse", "train.class_weights must be 'auto' or 'none'"),
        ("eval.split=dev", "eval.split must be train, val or test"),
    ],
)
def test_bad_values_are_refused(override, message):
    """Each key's type, range or choices, checked once when the configuration is resolved."""
    with pytest.raises(ConfigError, match=message):
        resolve_config(preset="seg-synthetic-quick", overrides=[override])


def test_overrides_parse_yaml_values():
    assert parse_override("model.npoints=[1,2]") == (["model", "npoints"], [1, 2])
    assert parse_override("train.lr=5e-4") == (["train", "lr"], 5e-4)  # YAML 1.1 alone reads a string
    assert parse_override("train.grad_clip=") == (["train", "grad_clip"], None)
    assert parse_override("data.augment={rotate_z: 10}") == (["data", "augment"], {"rotate_z": 10})
    with pytest.raises(ConfigError, match="must look like section.key=value"):
        parse_override("train.lr")
    with pytest.raises(ConfigError, match="empty key"):
        parse_override("train..lr=1")


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        resolve_config(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [1, 2\n")
    with pytest.raises(ConfigError, match="is not valid YAML"):
        resolve_config(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must hold a mapping"):
        resolve_config(bad)


def test_presets_are_plain_yaml():
    p = read_preset("flow-synthetic-quick")
    assert p["model"]["name"] == "meteornet_flow" and p["task"] == "flow"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("train.threads=abc", "train.threads must be an integer >= 1 or null, got 'abc'"),
        ("train.deterministic=1", "train.deterministic must be true/false, got 1"),
        ("train.bn_momentum=2", r"train.bn_momentum must be a number in \[0, 1\] or original, got 2"),
        ("log.progress=sometimes", "log.progress must be true/false or auto, always or never"),
        ("data.resample=never", r"data.resample must be 'epoch' \(a fresh point subset per epoch\) or 'fixed'"),
        ("model.npointz=[8]", r"unknown config key 'model.npointz' for meteornet_seg_s \(did you mean model.npoints\?\)"),
        ("model.name=meteornet_seg_x", r"model.name 'meteornet_seg_x' is not a registered model \(did you mean meteornet_seg_"),
        ("train=3", "train must be a mapping, got 3"),
    ],
)
def test_the_schema_names_key_and_expectation(override, message):
    with pytest.raises(ConfigError, match=message):
        resolve_config(preset="seg-synthetic-quick", overrides=[override])


def test_typed_view_of_a_resolved_config():
    from meteornet.config import DEFAULTS, RunConfig

    cfg = resolve_config(preset="seg-synthetic-quick", overrides=["train.lr=0.01", "train.threads=2"])
    typed = RunConfig.from_dict(cfg)
    assert typed.train.lr == 0.01 and typed.train.threads == 2 and typed.data.name == cfg["data"]["name"]
    assert typed.model == cfg["model"]
    assert set(DEFAULTS["train"]) == {f for f in RunConfig().train.__dataclass_fields__}


def test_dataset_of_another_task_is_refused():
    with pytest.raises(ConfigError, match="data.name synthetic_flow serves the flow task; the configuration's task is seg"):
        resolve_config(preset="seg-synthetic-quick", overrides=["data.name=synthetic_flow"])


def test_a_stored_config_of_an_older_version_gets_the_new_keys_defaults():
    """A checkpoint stores its resolved config as a dict; one written before a key existed
    still loads (the key takes its default), while a key the schema does not know is named."""
    import copy

    from meteornet.config import as_run_config

    cfg = resolve_config(preset="seg-synthetic-quick")
    old = copy.deepcopy(cfg)
    del old["train"]["class_weights"], old["eval"]["absent_classes"], old["log"]
    rc = as_run_config(old)
    assert rc.train.class_weights == DEFAULTS["train"]["class_weights"]
    assert rc.eval.absent_classes == "predicted" and rc.log.csv is True
    assert rc.train.lr == cfg["train"]["lr"] and as_run_config(rc) is rc
    old["train"]["lr_sched"] = "cosine"
    with pytest.raises(ConfigError, match="unknown config key 'train.lr_sched'"):
        as_run_config(old)
