"""``meteornet data prepare kitti_flow`` against a transcription of the released
``gen_kitti_flow.py``, on scene-flow and raw-drive files written in KITTI's formats."""

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2", reason="the KITTI PNGs need opencv-python-headless (the synthia extra)")

from meteornet.cli import main  # noqa: E402
from meteornet.data.real.kitti_flow import check_kitti_meteornet, window_flow  # noqa: E402
from meteornet.data.real.scene_flow_files import KITTIMultiFrame  # noqa: E402

H, W = 12, 16
DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0005_sync"
F, CX, CY = 10.0, 8.0, 6.0
P0 = np.array([[F, 0, CX, 0], [0, F, CY, 0], [0, 0, 1, 0]])
P2 = np.array([[F, 0, CX, 0.6], [0, F, CY, 0.02], [0, 0, 1, 0.003]])
P3 = np.array([[F, 0, CX, -4.8], [0, F, CY, 0.03], [0, 0, 1, 0.002]])
ANG = 0.01
R_RECT = np.array([[np.cos(ANG), -np.sin(ANG), 0], [np.sin(ANG), np.cos(ANG), 0], [0, 0, 1]])
R_VELO = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)
T_VELO = np.array([0.01, -0.07, -0.27])


def _row(m):
    return " ".join(f"{v:.12e}" for v in np.asarray(m).reshape(-1))


def _write(tmp_path, frame0=40, samples=3):
    rng = np.random.default_rng(5)
    sf, raw = tmp_path / "sceneflow", tmp_path / "raw"
    (sf / "devkit" / "mapping").mkdir(parents=True)
    lines = []
    for i in range(samples):
        lines.append("" if i == 1 else f"{DATE} {DRIVE} {frame0 + 10 * i:010d}")
    (sf / "devkit" / "mapping" / "train_mapping.txt").write_text("\n".join(lines) + "\n")
    for sub in ("disp_occ_0", "disp_occ_1", "flow_occ"):
        (sf / "training" / sub).mkdir(parents=True)
    for i in range(samples):
        d0 = rng.uniform(2, 40, (H, W))
        d0[rng.random((H, W)) < 0.3] = 0  # no ground truth there
        d0[:6, :7] = 0  # a region without any: its points get no flow
        d1 = np.where(d0 > 0, d0 + rng.uniform(-1, 1, (H, W)), 0)
        fl = np.zeros((H, W, 3))
        fl[..., 2] = 32768 + 64 * rng.uniform(-3, 3, (H, W))  # R: u
        fl[..., 1] = 32768 + 64 * rng.uniform(-3, 3, (H, W))  # G: v
        fl[..., 0] = (d0 > 0)  # B: valid
        cv2.imwrite(str(sf / "training" / "disp_occ_0" / f"{i:06d}_10.png"), (d0 * 256).astype(np.uint16))
        cv2.imwrite(str(sf / "training" / "disp_occ_1" / f"{i:06d}_10.png"), (d1 * 256).astype(np.uint16))
        cv2.imwrite(str(sf / "training" / "flow_occ" / f"{i:06d}_10.png"), np.round(fl).astype(np.uint16))
    (raw / DATE).mkdir(parents=True)
    (raw / DATE / "calib_cam_to_cam.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\nP_rect_00: {_row(P0)}\nR_rect_00: {_row(R_RECT)}\n"
        f"P_rect_02: {_row(P2)}\nP_rect_03: {_row(P3)}\n")
    (raw / DATE / "calib_velo_to_cam.txt").write_text(f"calib_time: 15-Mar-2012 11:37:16\nR: {_row(R_VELO)}\nT: {_row(T_VELO)}\n")
    velo = raw / DATE / DRIVE / "velodyne_points" / "data"
    velo.mkdir(parents=True)
    for i in range(samples):
        for k in range(4):
            n = 400
            p = np.stack([rng.uniform(-2, 30, n), rng.uniform(-15, 15, n), rng.uniform(-6, 4, n), rng.random(n)], 1)
            p.astype("<f4").tofile(velo / f"{frame0 + 10 * i + k:010d}.bin")
    return sf, raw


def _reference(sf, raw, index, frame):
    """gen_kitti_flow.py for one sample, transcribed from its text (its find_nearest walks
    argsort's order, a stable insertion sort on these windows of at most 16 pixels)."""
    sid = f"{index:06d}"
    disp0 = cv2.imread(str(sf / "training/disp_occ_0" / f"{sid}_10.png"), cv2.IMREAD_UNCHANGED) / 256.0
    flow0 = cv2.imread(str(sf / "training/flow_occ" / f"{sid}_10.png"), cv2.IMREAD_UNCHANGED)
    disp1 = cv2.imread(str(sf / "training/disp_occ_1" / f"{sid}_10.png"), cv2.IMREAD_UNCHANGED) / 256.0
    baseline = (P2[0, 3] - P3[0, 3] + P2[1, 3] - P3[1, 3]) / P2[0, 0]
    rect4 = np.eye(4)
    rect4[:3, :3] = R_RECT
    velo4 = np.eye(4)
    velo4[:3, :3], velo4[:3, 3] = R_VELO, T_VELO
    p_velo_to_img = P2 @ rect4 @ velo4

    def popup(P, depth, flow=None):
        valid = depth > 1e-8
        xx, yy = np.meshgrid(np.arange(depth.shape[1]), np.arange(depth.shape[0]))
        if flow is not None:
            xx = xx + (flow[:, :, 2] - 32768.0) / 64.0
            yy = yy + (flow[:, :, 1] - 32768.0) / 64.0
        u, v, z = xx[valid], yy[valid], depth[valid]
        return np.stack([(u * (z + P[2, 3]) - P[0, 2] * z - P[0, 3]) / P[0, 0],
                         (v * (z + P[2, 3]) - P[1, 2] * z - P[1, 3]) / P[1, 1], z], 1)

    def transform(m, p):
        h = np.concatenate([p, np.ones((len(p), 1))], 1) @ m.T
        return h[:, :3] / h[:, 3:4]

    def project(m, p):
        h = np.concatenate([p, np.ones((len(p), 1))], 1) @ m.T
        return h[:, :2] / h[:, 2:3]

    with np.errstate(divide="ignore", invalid="ignore"):
        flow_map = (popup(P0, baseline * F / disp1, flow0) - popup(P0, baseline * F / disp0)).reshape(H, W, 3)
    out = {}
    for k in range(4):
        p = np.fromfile(raw / DATE / DRIVE / "velodyne_points" / "data" / f"{frame + k:010d}.bin", "<f4").reshape(-1, 4)[:, :3]
        p = p[p[:, 0] > 0]
        pp = project(p_velo_to_img, p)
        fov = (np.round(pp[:, 1]) < H) & (np.round(pp[:, 1]) >= 0) & (np.round(pp[:, 0]) < W) & (np.round(pp[:, 0]) >= 0)
        p, pp = p[fov], pp[fov]
        if k == 0:
            valid = disp0 > 0
            xx, yy = np.meshgrid(np.arange(W), np.arange(H))
            flow = np.full((len(pp), 3), np.nan)
            for i, s in enumerate(pp):
                sx, ex = max(int(s[0]) - 2, 0), min(int(s[0]) + 2, W)
                sy, ey = max(int(s[1]) - 2, 0), min(int(s[1]) + 2, H)
                dist = (np.square(xx[sy:ey, sx:ex] - int(s[0])) + np.square(yy[sy:ey, sx:ex] - int(s[1]))).reshape(-1)
                vals, ok = flow_map[sy:ey, sx:ex].reshape(-1, 3), valid[sy:ey, sx:ex].reshape(-1)
                for d in dist.argsort(kind="stable"):
                    if ok[d]:
                        flow[i] = vals[d]
        out[f"points{k + 1}"] = transform(rect4, transform(velo4, p.astype(np.float64)))
    out["flow"], out["mask"] = flow, ~np.isnan(flow[:, 0])
    return out


def test_prepare_kitti_flow_writes_what_the_released_script_writes(tmp_path, capsys):
    sf, raw = _write(tmp_path)
    out = tmp_path / "kitti_flow"
    assert main(["data", "prepare", "kitti_flow", "--raw", str(sf), "--kitti-raw", str(raw), "--out", str(out),
                 "--workers", "1"]) == 0
    report = capsys.readouterr().out
    assert "2 written" in report and "000001" in report  # the empty mapping line keeps its number, skipped
    assert sorted(p.name for p in out.glob("*.npz")) == ["000000.npz", "000002.npz"]
    for index in (0, 2):
        want = _reference(sf, raw, index, 40 + 10 * index)
        with np.load(out / f"{index:06d}.npz") as z:
            assert set(z.files) == {"points1", "points2", "points3", "points4", "flow", "mask"}
            for k in ("points1", "points2", "points3", "points4"):
                np.testing.assert_allclose(z[k], want[k], rtol=0, atol=1e-9)
            np.testing.assert_array_equal(z["mask"], want["mask"])
            np.testing.assert_allclose(z["flow"], want["flow"], rtol=0, atol=1e-9)  # NaN where mask is False
            assert 0 < z["mask"].sum() < len(z["mask"])
    # the loader and the checker read them (NaN flow where mask is False is the format)
    item = KITTIMultiFrame(out, "test", num_frames=4, num_points=32, num_train=0)[0]
    assert np.isfinite(item["flow"].numpy()).all()
    assert check_kitti_meteornet(out) == [f"{out}: 2 samples; the paper's split trains on the first 100 and tests on the rest"]
    again = main(["data", "prepare", "kitti_flow", "--raw", str(sf), "--kitti-raw", str(raw), "--out", str(out), "--workers", "1"])
    assert again == 0 and "0 written" in capsys.readouterr().out  # resumable


def test_window_flow_farthest_as_released_or_nearest():
    valid = np.zeros((6, 6), bool)
    valid[2, 2] = valid[3, 3] = valid[0, 1] = True
    values = np.arange(36, dtype=float).reshape(6, 6, 1)
    px = np.array([[2.7, 2.2], [5.9, 5.9]])  # int() -> (2, 2): window rows / cols 0..3; (5, 5): rows / cols 3..6
    far = window_flow(px, values, valid)
    near = window_flow(px, values, valid, nearest=True)
    assert far[0, 0] == values[0, 1, 0] and near[0, 0] == values[2, 2, 0]  # (0,1) is at distance 5, (2,2) at 0
    assert far[1, 0] == near[1, 0] == values[3, 3, 0]  # the one valid pixel of the second window
    assert np.isnan(window_flow(np.array([[5.0, 0.5]]), values, valid)).all()  # no valid pixel near (5, 0)


def test_prepare_kitti_flow_names_what_is_missing(tmp_path, capsys):
    sf, raw = _write(tmp_path, samples=1)
    assert main(["data", "prepare", "kitti_flow", "--raw", str(sf), "--out", str(tmp_path / "o")]) != 0
    assert "needs the KITTI raw drives too" in capsys.readouterr().err
    (raw / DATE / DRIVE / "velodyne_points" / "data" / f"{42:010d}.bin").unlink()
    assert main(["data", "prepare", "kitti_flow", "--raw", str(sf), "--kitti-raw", str(raw), "--out", str(tmp_path / "o"),
                 "--workers", "1"]) == 1
    assert f"{42:010d}.bin is missing (frame f0+2 of sample 000000)" in capsys.readouterr().out
