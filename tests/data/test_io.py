import numpy as np
import pytest

from meteornet.data.formats.point_files import read_points

PTS = np.random.default_rng(0).uniform(-20, 20, (37, 3)).astype(np.float32)


def test_numpy_and_text_formats(tmp_path):
    np.save(tmp_path / "a.npy", np.concatenate([PTS, np.ones((37, 2), np.float32)], 1))
    np.testing.assert_array_equal(read_points(tmp_path / "a.npy"), PTS)
    np.savez(tmp_path / "b.npz", pos1=PTS)
    np.testing.assert_array_equal(read_points(tmp_path / "b.npz"), PTS)
    np.concatenate([PTS, np.zeros((37, 1), np.float32)], 1).astype("<f4").tofile(tmp_path / "c.bin")
    np.testing.assert_array_equal(read_points(tmp_path / "c.bin"), PTS)
    np.savetxt(tmp_path / "d.csv", PTS, delimiter=",")
    np.testing.assert_allclose(read_points(tmp_path / "d.csv"), PTS, rtol=1e-6)
    seq = np.stack([PTS, PTS + 1])
    np.save(tmp_path / "s.npy", seq)
    assert read_points(tmp_path / "s.npy", sequence=True).shape == (2, 37, 3)
    # without sequence a 3-D array is one organised frame (H, W, C), rows in order
    np.testing.assert_array_equal(read_points(tmp_path / "s.npy"), seq.reshape(-1, 3))


def test_ply_pcd_las(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    v = np.array([tuple(p) for p in PTS], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], text=False).write(str(tmp_path / "a.ply"))
    np.testing.assert_array_equal(read_points(tmp_path / "a.ply"), PTS)
    pypcd4 = pytest.importorskip("pypcd4")
    pypcd4.PointCloud.from_xyz_points(PTS).save(tmp_path / "a.pcd")
    np.testing.assert_array_equal(read_points(tmp_path / "a.pcd"), PTS)
    laspy = pytest.importorskip("laspy")
    las = laspy.create(point_format=0, file_version="1.2")
    las.header.scales = [0.001] * 3
    las.header.offsets = [0.0] * 3
    las.x, las.y, las.z = PTS[:, 0], PTS[:, 1], PTS[:, 2]
    las.write(str(tmp_path / "a.las"))
    np.testing.assert_allclose(read_points(tmp_path / "a.las"), PTS, atol=1e-3)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="none.npy does not exist"):
        read_points(tmp_path / "none.npy")
    (tmp_path / "x.obj").write_text("v 1 2 3")
    with pytest.raises(ValueError, match=r"x\.obj: unsupported point file type"):
        read_points(tmp_path / "x.obj")
    np.savez(tmp_path / "k.npz", other=PTS)
    with pytest.raises(ValueError, match=r"k\.npz has none of the keys"):
        read_points(tmp_path / "k.npz")
    np.save(tmp_path / "flat.npy", np.zeros(5))
    with pytest.raises(ValueError, match=r"flat\.npy: expected points"):
        read_points(tmp_path / "flat.npy")
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ValueError, match=r"bad\.npy is unreadable"):
        read_points(tmp_path / "bad.npy")


def test_write_ply_with_vector_and_integer_properties(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    from meteornet.data.formats.point_files import write_ply

    rng = np.random.default_rng(0)
    pts, flow, lab = rng.random((20, 3)), rng.random((20, 3)), rng.integers(0, 5, 20)
    write_ply(tmp_path / "a.ply", pts, comments=("hello",), flow=flow, label=lab)
    ply = plyfile.PlyData.read(str(tmp_path / "a.ply"))
    v = ply["vertex"]
    np.testing.assert_allclose(np.stack([v["flow_x"], v["flow_y"], v["flow_z"]], 1), flow.astype(np.float32))
    np.testing.assert_array_equal(v["label"], lab)
    assert ply.comments == ["hello"] and len(v) == 20
    with pytest.raises(ValueError, match="property label has 3 rows for 20 points"):
        write_ply(tmp_path / "b.ply", pts, label=lab[:3])
