"""The ray-cast LiDAR: ranges to known planes, occlusion, the rings' elevations, the return
model's trends, the rolling shutter, and Embree equal to trimesh's NumPy intersector."""

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")

from meteornet.data.generated.lidar_sim import SENSORS, Sensor, cast, engine, sensor  # noqa: E402


def _box(size, centre):
    return trimesh.creation.box(size, trimesh.transformations.translation_matrix(centre))


FLAT = Sensor("flat", (10.0, 0.0, -10.0), columns=360, min_range=0.1, max_range=200.0, detect_range=1e6)


def test_a_ray_hits_a_known_plane_at_its_range():
    wall = _box((0.2, 400, 400), (10.1, 0, 0))  # the face x = 10 towards the sensor
    s = cast(wall, FLAT, noise=False, dropout=False)
    front = np.abs(np.rad2deg(np.arctan2(s.points[:, 1], s.points[:, 0]))) < 80  # the wall spans +-88 degrees
    el = np.deg2rad(np.asarray(FLAT.elevations_deg))[s.ring]
    az = FLAT.azimuths()[s.column]
    want = 10.0 / (np.cos(el) * np.cos(az))
    np.testing.assert_allclose(s.range[front], want[front], rtol=1e-5)
    ahead = (s.ring == 1) & (s.column == 0)  # elevation 0, azimuth 0: straight at the wall
    assert ahead.sum() == 1 and s.range[ahead][0] == pytest.approx(10.0, abs=1e-4)
    np.testing.assert_allclose(s.points[ahead][0], [10.0, 0.0, 0.0], atol=1e-4)
    assert (s.points[:, 0] > 0).all()  # nothing behind the sensor (no wall there)


def test_a_near_box_occludes_a_far_one():
    near, far = _box((1, 2, 2), (5.5, 0, 0)), _box((1, 8, 8), (10.5, 0, 0))
    mesh = trimesh.util.concatenate([near, far])
    s = cast(mesh, FLAT, noise=False, dropout=False)
    on_near = s.face < len(near.faces)
    az = np.abs(np.rad2deg(np.arctan2(s.points[:, 1], s.points[:, 0])))
    # the near box (|y| <= 1 at x = 5) covers azimuths up to 11.3 degrees: every ray there stops on it
    hidden = az < 10
    assert hidden.any() and on_near[hidden].all()
    np.testing.assert_allclose(s.range[hidden & (s.ring == 1)], 5.0 / np.cos(np.deg2rad(az[hidden & (s.ring == 1)])),
                               rtol=1e-5)
    # beside it the far box is seen, at 10 m
    beside = (az > 13) & (az < 20) & (s.ring == 1)
    assert beside.any() and not on_near[beside].any()
    np.testing.assert_allclose(s.points[beside, 0], 10.0, atol=1e-4)


@pytest.mark.parametrize("name", list(SENSORS))
def test_each_ring_lies_at_its_table_elevation(name):
    sen = sensor(name)
    room = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    room.invert()  # normals inwards: the sensor sits inside
    s = cast(room, sen, noise=False, dropout=False)
    assert len(s) == sen.rings * sen.columns  # every ray hits the sphere once
    el = np.rad2deg(np.arcsin(s.points[:, 2] / np.linalg.norm(s.points, axis=1)))
    np.testing.assert_allclose(el, np.asarray(sen.elevations_deg)[s.ring], atol=1e-4)
    assert np.array_equal(np.bincount(s.ring, minlength=sen.rings), np.full(sen.rings, sen.columns))
    az = np.arctan2(s.points[:, 1], s.points[:, 0])
    np.testing.assert_allclose(np.cos(az - sen.azimuths()[s.column]), 1.0, atol=1e-7)
    assert s.time.min() == 0 and s.time.max() < 1 / sen.rate_hz


def test_the_real_sensor_tables():
    hdl = sensor("hdl64")
    assert hdl.rings == 64 and hdl.elevations_deg[0] == 2.0 and hdl.elevations_deg[-1] == pytest.approx(-24.33)
    assert hdl.rings * hdl.columns == pytest.approx(133_000, rel=0.01)  # ~1.3 M points/s at 10 Hz
    vlp = sensor("vlp16")
    assert vlp.elevations_deg == tuple(float(v) for v in range(15, -16, -2))
    assert sensor("os128").rings == 128
    with pytest.raises(ValueError, match="unknown LiDAR sensor 'hdl32'; known: hdl64, vlp16, os128, av2"):
        sensor("hdl32")
    with pytest.raises(ValueError, match="must fall strictly"):
        Sensor("bad", (0.0, 1.0), columns=10)


def test_returns_fade_with_range_incidence_and_albedo():
    sen = Sensor("s", tuple(np.linspace(5, -5, 21)), columns=720, min_range=0.1, max_range=300, detect_range=40.0)
    rng = np.random.default_rng(0)

    def share(distance, tilt_deg=0.0, albedo=0.8):
        wall = _box((0.2, 60, 60), (0, 0, 0))
        wall.apply_transform(trimesh.transformations.rotation_matrix(np.deg2rad(tilt_deg), [0, 0, 1]))
        wall.apply_translation((distance + 0.1, 0, 0))
        ideal = cast(wall, sen, noise=False, dropout=False)
        real = cast(wall, sen, albedo=np.full(len(wall.faces), albedo), rng=rng)
        central = lambda s: (np.abs(np.rad2deg(sen.azimuths()[s.column])) < 15).sum()  # noqa: E731
        return central(real) / central(ideal)

    assert share(10) > 0.99 and share(70) < share(45) < share(30)  # half detected near 40 m (albedo 0.8)
    assert share(30, tilt_deg=75) < share(30)  # glancing
    assert share(30, albedo=0.2) < share(30, albedo=0.9)  # dark
    wall = _box((0.2, 60, 60), (10.1, 0, 0))
    s1, s2 = cast(wall, sen, rng=np.random.default_rng(3)), cast(wall, sen, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(s1.points, s2.points)  # deterministic from the generator
    exact = cast(wall, sen, noise=False, dropout=False)
    err = s1.range - exact.range[np.isin(exact.ring * sen.columns + exact.column, s1.ring * sen.columns + s1.column)]
    assert abs(err.std() - sen.range_noise) < 0.004 and abs(err.mean()) < 0.004
    with pytest.raises(ValueError, match="albedo must hold one value"):
        cast(wall, sen, albedo=np.ones(3))


def test_a_moving_sensor_distorts_the_sweep_as_a_rolling_shutter():
    wall = _box((0.2, 400, 400), (20.1, 0, 0))
    still = cast(wall, FLAT, noise=False, dropout=False)
    poses = np.tile(np.eye(4), (FLAT.columns, 1, 1))
    poses[:, 0, 3] = 10.0 * FLAT.column_times()  # driving at 10 m/s towards the wall during the sweep
    moving = cast(wall, FLAT, poses, noise=False, dropout=False)
    # each column sees the wall from where the sensor was when it fired
    for s in (still, moving):
        assert np.array_equal(np.unique(s.column), np.unique(still.column))
    x_at = 20.0 - poses[moving.column, 0, 3]
    np.testing.assert_allclose(moving.points[:, 0], x_at, atol=1e-4)
    np.testing.assert_allclose(moving.world[:, 0], 20.0, atol=1e-4)  # the surface itself did not move
    with pytest.raises(ValueError, match=r"one per column \(360, 4, 4\)"):
        cast(wall, FLAT, poses[:5])


@pytest.mark.skipif(engine() != "embree", reason="embreex not installed")
def test_embree_and_the_numpy_intersector_find_the_same_hits():
    mesh = trimesh.util.concatenate([_box((1, 2, 2), (5.5, 0, 0)), _box((2, 3, 1.5), (-4, 6, 0.3)),
                                     trimesh.creation.icosphere(2, 2.0).apply_translation((0, -8, 1))])
    sen = Sensor("s", (8.0, 2.0, -4.0), columns=90, min_range=0.1)
    a = cast(mesh, sen, noise=False, dropout=False, which="embree")
    b = cast(mesh, sen, noise=False, dropout=False, which="numpy")
    assert np.array_equal(a.ring, b.ring) and np.array_equal(a.column, b.column) and np.array_equal(a.face, b.face)
    np.testing.assert_allclose(a.points, b.points, atol=1e-4)


def _scene_of(parts_and_motion, **ego):
    from meteornet.data.generated.lidar_sim.scene import Scene, _actor, _part

    actors = [_actor([_part((m.vertices, m.faces), label, 0.5) for m, label in parts], i, start, speed, yaw_rate)
              for i, (parts, start, speed, yaw_rate) in enumerate(parts_and_motion)]
    return Scene(actors, **ego)


def _rz(a):
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


@pytest.mark.parametrize("slices", [1, 8])
def test_the_flow_of_a_point_on_a_rotating_object(slices):
    from meteornet.data.generated.lidar_sim import sweep

    w, centre = 1.5, np.array([10.0, 0.0, 0.0])  # rad/s about its own vertical axis, 10 m ahead
    scene = _scene_of([([(_box((3, 3, 3), (0, 0, 0)), "car")], (*centre, 0.3), 0.0, w)], sensor_height=0.0)
    sen = Sensor("s", tuple(np.linspace(8, -8, 9)), columns=720, min_range=0.1)
    out = sweep(scene, sen, frame=2, slices=slices, noise=False, dropout=False)
    assert len(out["points"]) > 100 and (out["label"] == 6).all() and (out["instance"] == 0).all()
    dt = 1 / sen.rate_hz
    p = out["points"].astype(np.float64)  # the sensor sits at the origin, still: sensor frame = world
    for key, angle in (("flow", w * dt), ("flow_static_ego", w * dt), ("backward_flow", -w * dt)):
        want = (p - centre) @ _rz(angle).T + centre - p
        np.testing.assert_allclose(out[key], want, atol=2e-4)
    # the points lie on the box as it stood at their own times
    t = out["time"]
    # the box spans azimuths +-9 degrees around 0: seen by the first and the last slice of the sweep
    want_t = [2 * dt] if slices == 1 else [(2 + 0.5 / slices) * dt, (3 - 0.5 / slices) * dt]
    np.testing.assert_allclose(np.unique(t), want_t, atol=1e-12)
    body = np.einsum("nji,nj->ni", np.stack([_rz(0.3 + w * s) for s in t]), p - centre)
    assert np.abs(body).max() <= 1.5 + 1e-4 and np.isclose(np.abs(body).max(axis=1), 1.5, atol=1e-4).all()


def test_ego_motion_moves_static_points_and_is_compensated_in_flow_static_ego():
    from meteornet.data.generated.lidar_sim import sweep

    scene = _scene_of([([(_box((0.2, 80, 40), (20.1, 0, 0)), "building")], (0, 0, 0, 0), 0.0, 0.0)],
                      ego_speed=10.0, sensor_height=0.0)
    sen = Sensor("s", (5.0, 0.0, -5.0), columns=360, min_range=0.1)
    out = sweep(scene, sen, frame=0, slices=4, noise=False, dropout=False)
    dt = 1 / sen.rate_hz
    np.testing.assert_allclose(out["flow"], np.tile([-10.0 * dt, 0, 0], (len(out["flow"]), 1)), atol=1e-4)
    np.testing.assert_allclose(out["backward_flow"][:, 0], 10.0 * dt, atol=1e-4)
    np.testing.assert_allclose(out["flow_static_ego"], 0.0, atol=1e-4)
    # the rolling shutter: each slice sees the wall from where the sensor was then
    np.testing.assert_allclose(out["points"][:, 0], 20.0 - 10.0 * out["time"], atol=1e-4)
    with pytest.raises(ValueError, match="slices must be 1 to the sensor's 360 columns"):
        sweep(scene, sen, 0, slices=0)


def test_a_street_sweep_has_its_classes_and_is_deterministic():
    from meteornet.data.generated.lidar_sim import CLASSES, street, sweep

    scene = street(np.random.default_rng(4))
    a = sweep(scene, sensor("vlp16"), 1, rng=np.random.default_rng(9))
    b = sweep(street(np.random.default_rng(4)), sensor("vlp16"), 1, rng=np.random.default_rng(9))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    seen = {CLASSES[k] for k in np.unique(a["label"])}
    assert {"building", "road", "sidewalk", "car", "pole", "vegetation"} <= seen
    assert 10_000 < len(a["points"]) < 16 * 1800  # some rays find nothing (the sky) or fade
    moving = np.linalg.norm(a["flow_static_ego"], axis=1) > 0.05
    assert moving.any() and set(np.unique(a["label"][moving])) <= {CLASSES.index(c) for c in ("car", "pedestrian", "bicycle")}


def _footprint(actor):
    """The (x0, x1, y0, y1) of a static actor's vertices below 0.5 m (facade relief at the foot only)."""
    from meteornet.data.generated.lidar_sim.scene import planar_pose, transform

    v = transform(planar_pose(*actor.start, 0.0, 0.0, 0.0), actor.vertices)
    v = v[v[:, 2] < 0.5] if (v[:, 2] < 0.5).any() else v
    return v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max()


def _overlap(a, b, tol):
    return min(a[1], b[1]) - max(a[0], b[0]) > tol and min(a[3], b[3]) - max(a[2], b[2]) > tol


@pytest.mark.parametrize("seed", range(6))
def test_cross_streets_are_clear_and_no_building_stands_in_another(seed):
    from meteornet.data.generated.lidar_sim import CLASSES, StreetConfig, street

    scene = street(np.random.default_rng(seed), StreetConfig(cross_streets=(2, 2)))
    static = [a for a in scene.actors if not a.moving]
    kind = [{CLASSES[k] for k in np.unique(a.labels)} for a in static]
    foot = [_footprint(a) for a in static]
    crossings = [f for f, k in zip(foot, kind) if k == {"road"} and f[1] - f[0] < 11]  # the 10 m cross roads
    assert len(crossings) == 4  # two streets, a half on each side
    for f, k in zip(foot, kind):  # lights, trees, signs and parked cars stand clear of the crossings
        if k & {"pole", "vegetation", "traffic_sign", "traffic_light", "car"}:
            assert not any(_overlap(f, c, 0.0) for c in crossings), (k, f)
    buildings = [f for f, k in zip(foot, kind) if k == {"building"}]
    ground = [f for f, k in zip(foot, kind) if k & {"road", "sidewalk"}]
    for i, f in enumerate(buildings):  # 0.3 m: the pilasters of a facade at the sidewalk's edge
        assert not any(_overlap(f, g, 0.35) for g in buildings[i + 1:]), f
        assert not any(_overlap(f, g, 0.35) for g in ground), f


def test_casting_into_several_meshes_takes_the_nearest_hit_as_their_union_does():
    from meteornet.data.generated.lidar_sim.raycast import Target

    a = trimesh.util.concatenate([_box((1, 2, 2), (5.5, 0, 0)), _box((0.2, 80, 40), (20.1, 0, 0))])
    b = trimesh.util.concatenate([_box((1, 1, 3), (8.0, 1.0, 0)), _box((2, 2, 2), (-6, -3, 0))])
    sen = Sensor("s", (6.0, 0.0, -6.0), columns=360, min_range=0.1)
    whole = cast(trimesh.util.concatenate([a, b]), sen, noise=False, dropout=False)
    parts = cast([Target(a), b], sen, noise=False, dropout=False)
    for key in ("ring", "column"):
        np.testing.assert_array_equal(getattr(parts, key), getattr(whole, key))
    # the same box (12 triangles each; a ray along a face's diagonal may take either triangle)
    np.testing.assert_array_equal(parts.face // 12, whole.face // 12)
    np.testing.assert_allclose(parts.points, whole.points, atol=1e-5)
    assert (parts.face >= len(a.faces)).any() and (parts.face < len(a.faces)).any()  # both meshes seen
