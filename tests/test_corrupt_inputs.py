"""Damaged files from disk: every one gives an error that names it (never a traceback from
deep inside NumPy / PyTorch, never a silent wrong answer), and a damaged file in a dataset
folder is listed by ``data check`` while the others still load."""

import numpy as np
import pytest
import torch

from meteornet.data.formats.point_files import read_points
from meteornet.engine.checkpoint import load_checkpoint, save_checkpoint
from meteornet.models import create_model


def _model():
    torch.manual_seed(0)
    return create_model("flownet3d", npoints=(64, 32, 16, 8))


@pytest.fixture
def checkpoint(tmp_path):
    path = tmp_path / "a.pt"
    save_checkpoint(path, model=_model(), config={"model": {"name": "flownet3d"}}, epoch=1, step=1)
    return path


def test_a_truncated_checkpoint_is_named(tmp_path, checkpoint):
    data = checkpoint.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 5):
        bad = tmp_path / f"cut{cut}.pt"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=f"checkpoint {bad} is (unreadable|corrupt|not a PyTorch checkpoint)"):
            load_checkpoint(bad, model=_model())


def test_a_bit_flip_in_the_weights_is_caught(tmp_path, checkpoint):
    """torch.load alone loads such a file with one weight changed; the CRC check refuses it."""
    data = bytearray(checkpoint.read_bytes())
    import zipfile

    with zipfile.ZipFile(checkpoint) as z:
        info = max(z.infolist(), key=lambda i: i.file_size)  # the largest tensor record
    offset = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + info.file_size // 2
    data[offset] ^= 0x10
    bad = tmp_path / "flip.pt"
    bad.write_bytes(bytes(data))
    torch.load(bad, weights_only=True)  # PyTorch itself does not notice
    with pytest.raises(ValueError, match=f"checkpoint {bad} is corrupt: record .* fails its CRC-32 check"):
        load_checkpoint(bad, model=_model())
    load_checkpoint(checkpoint, model=_model())  # the intact copy still loads
    with pytest.raises(ValueError, match=r"is a folder; expected a .pt file"):
        load_checkpoint(tmp_path)


def test_truncated_point_files_are_named(tmp_path):
    pts = np.random.default_rng(0).uniform(-1, 1, (50, 4)).astype(np.float32)
    np.savez(tmp_path / "a.npz", points=pts[:, :3])
    data = (tmp_path / "a.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cut.npz"):
        read_points(tmp_path / "cut.npz")
    pts.tofile(tmp_path / "a.bin")
    (tmp_path / "cut.bin").write_bytes((tmp_path / "a.bin").read_bytes()[:-6])
    with pytest.raises(ValueError, match=r"cut.bin: a kitti .bin holds float32 x4 per point .* 198 floats is not a "
                                         r"multiple of 4 \(truncated\?\)"):
        read_points(tmp_path / "cut.bin")
    pytest.importorskip("pypcd4")
    header = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 50\nHEIGHT 1\n"
              "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 50\nDATA binary\n").encode()
    (tmp_path / "a.pcd").write_bytes(header + pts[:, :3].tobytes())
    assert read_points(tmp_path / "a.pcd").shape == (50, 3)
    (tmp_path / "cut.pcd").write_bytes(header + pts[:30, :3].tobytes())
    with pytest.raises(ValueError, match="cut.pcd: its header says 50 points, its data holds 30"):
        read_points(tmp_path / "cut.pcd")


def test_one_damaged_file_of_a_hundred_is_listed_and_the_rest_load(tmp_path, capsys):
    from meteornet.cli import main
    from meteornet.data.real.scene_flow_files import FlyingThings3DFlowNet3D

    rng = np.random.default_rng(1)
    for i in range(100):
        p1 = rng.uniform(-3, 3, (40, 3)).astype(np.float32)
        np.savez(tmp_path / f"TRAIN_A_{i:04d}_left_0006-0.npz", points1=p1, points2=p1 + 0.1, color1=np.zeros_like(p1),
                 color2=np.zeros_like(p1), flow=np.full_like(p1, 0.1), valid_mask1=np.ones(40, bool))
        if i == 0:
            np.savez(tmp_path / f"TEST_A_{i:04d}_left_0006-0.npz", points1=p1, points2=p1 + 0.1, color1=np.zeros_like(p1),
                     color2=np.zeros_like(p1), flow=np.full_like(p1, 0.1), valid_mask1=np.ones(40, bool))
    victim = tmp_path / "TRAIN_A_0037_left_0006-0.npz"
    victim.write_bytes(victim.read_bytes()[:300])
    assert main(["data", "check", "flyingthings3d_flownet3d", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert victim.name in out and "1 problem(s)" in out
    ds = FlyingThings3DFlowNet3D(tmp_path, "train", num_points=16)
    good = [i for i in range(len(ds)) if ds.files[i] != victim]
    assert len(good) == 99 and all(ds[i]["points"].shape == (2, 16, 3) for i in good)
    with pytest.raises(ValueError, match=victim.name):
        ds[ds.files.index(victim)]


def test_checkpoint_errors_say_what_the_file_is(tmp_path, checkpoint):
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.pt is not a PyTorch checkpoint \(it is empty\)"):
        load_checkpoint(tmp_path / "empty.pt")
    (tmp_path / "text.pt").write_text("hello " * 50)
    with pytest.raises(ValueError, match=r"text.pt is not a PyTorch checkpoint \(its 300 bytes are not a zip archive"):
        load_checkpoint(tmp_path / "text.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt is a PyTorch file but not a meteornet checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    import fractions

    torch.save({"x": fractions.Fraction(1, 3)}, tmp_path / "pickled.pt")  # a pickled object: loading it runs code
    with pytest.raises(ValueError, match="holds Python objects other than tensors .* not written by meteornet") as e:
        load_checkpoint(tmp_path / "pickled.pt")
    assert "weights_only=False" not in str(e.value)
    state = torch.load(checkpoint, weights_only=True)
    state["format"] = 99
    torch.save(state, tmp_path / "future.pt")
    with pytest.raises(ValueError, match="another meteornet version .*format 99"):
        load_checkpoint(tmp_path / "future.pt")
