"""Tests of methods.perception: back-projection, voxelisation, bounds, action discretisation."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # allow plain `pytest` from the repository root
    sys.path.insert(0, str(_ROOT))

from methods.perception import (  # noqa: E402
    INDEX,
    NUM_ROTATION_BINS,
    OCCUPANCY,
    PAPER_ALPHA,
    RGB,
    SCENE_CENTRE,
    SCENE_SIZE_X,
    XYZ,
    SceneBounds,
    auto_alpha,
    backproject,
    bounds_for,
    canonical_rotation_bins,
    crop_contains,
    deproject,
    discrete_euler_to_quaternion,
    fuse_cameras,
    gripper_pose_to_voxel_action,
    object_extent,
    point_to_voxel_index,
    project,
    quaternion_to_discrete_euler,
    required_alpha,
    scene_bounds,
    voxel_action_to_gripper_pose,
    voxel_index_to_point,
    voxelize,
    voxelize_cloud,
)
from methods.perception.bench import bench_voxelize  # noqa: E402
from methods.perception.reference import fuse_cameras_numpy, voxelize_numpy  # noqa: E402
from methods.perception.synthetic import (  # noqa: E402
    BACKGROUND_DEPTH,
    default_rig,
    look_at,
    pinhole_intrinsics,
    render_plane_and_boxes,
)
from tasks.types import CameraObs  # noqa: E402


def _rotation_angle_deg(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return np.rad2deg((Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude())


@pytest.fixture(scope="module")
def rig() -> dict[str, CameraObs]:
    return default_rig(64, 64)


# ------------------------------------------------------------------------------------ bounds


def test_bounds_paper_constants() -> None:
    full = scene_bounds()
    assert np.allclose(full.size, [2.0, 2.0, 2.0]) and np.allclose(full.centre, SCENE_CENTRE)
    assert bounds_for() == full
    assert PAPER_ALPHA == {"open_jar": 0.3, "open_drawer": 0.4, "put_item_in_drawer": 0.4, "hand_over_item": 0.4}
    crop = bounds_for(PAPER_ALPHA["open_jar"], (0.2, 0.1, 0.9))
    assert np.allclose(crop.size, 0.3 * SCENE_SIZE_X) and np.allclose(crop.centre, (0.2, 0.1, 0.9))
    assert SceneBounds.from_array(crop.as_array()) == crop
    with pytest.raises(ValueError):
        bounds_for(0.0)


# ------------------------------------------------------------------------------ voxelisation


@pytest.mark.parametrize(
    "bounds, point, expected",
    [
        # full scene: lo = (-1, -1, -0.24), voxel 0.04 m -> (1.01, 0.5, 1.01) / 0.04
        (scene_bounds(), (0.01, -0.5, 0.77), (25, 12, 25)),
        # alpha = 0.3 crop on (0.2, 0.1, 0.9): lo = (-0.1, -0.2, 0.6), voxel 0.012 m
        (bounds_for(0.3, (0.2, 0.1, 0.9)), (0.205, 0.0, 1.1), (25, 16, 41)),
    ],
)
def test_known_point_lands_in_known_voxel(bounds: SceneBounds, point: tuple, expected: tuple) -> None:
    V = 50
    assert tuple(point_to_voxel_index(np.array(point), bounds, V)) == expected
    grid = voxelize(np.array([point]), np.array([[0.2, 0.4, 0.6]]), bounds, V)
    assert grid.shape == (10, V, V, V)
    occupied = torch.nonzero(grid[OCCUPANCY]).tolist()
    assert occupied == [list(expected)]
    i, j, k = expected
    assert torch.allclose(grid[XYZ, i, j, k], torch.tensor(point, dtype=torch.float32))
    assert torch.allclose(grid[RGB, i, j, k], torch.tensor([0.2, 0.4, 0.6]))
    # the voxel's centre is within half a voxel of the point
    assert np.all(np.abs(voxel_index_to_point(expected, bounds, V) - point) <= bounds.resolution(V) / 2 + 1e-12)


def test_features_equal_hand_computed_means() -> None:
    bounds = SceneBounds((0, 0, 0), (1, 1, 1))
    V = 4  # voxel edge 0.25
    pts = np.array([[0.1, 0.1, 0.1], [0.2, 0.0, 0.05], [0.8, 0.6, 0.3]], np.float32)
    rgb = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0]], np.uint8)  # uint8 -> /255
    g = voxelize(pts, rgb, bounds, V).numpy()
    assert g.shape == (10, 4, 4, 4)
    np.testing.assert_allclose(g[XYZ, 0, 0, 0], [0.15, 0.05, 0.075], atol=1e-7)
    np.testing.assert_allclose(g[RGB, 0, 0, 0], [0.5, 0.0, 0.5], atol=1e-7)
    np.testing.assert_allclose(g[XYZ, 3, 2, 1], [0.8, 0.6, 0.3], atol=1e-7)
    np.testing.assert_allclose(g[RGB, 3, 2, 1], [0.0, 1.0, 0.0])
    assert g[OCCUPANCY].sum() == 2 and g[OCCUPANCY, 0, 0, 0] == 1 and g[OCCUPANCY, 3, 2, 1] == 1
    # PerAct's index channels: (i, j, k) / V everywhere; empty voxels zero elsewhere
    np.testing.assert_allclose(g[INDEX, 3, 2, 1], [3 / 4, 2 / 4, 1 / 4])
    np.testing.assert_allclose(g[INDEX, 1, 3, 0], [1 / 4, 3 / 4, 0.0])
    assert np.all(g[:6, 1, 3, 0] == 0) and g[OCCUPANCY, 1, 3, 0] == 0
    ii, jj, kk = np.meshgrid(*(np.arange(V) / V,) * 3, indexing="ij")
    np.testing.assert_allclose(g[INDEX], np.stack([ii, jj, kk]))


def test_points_outside_bounds_are_dropped() -> None:
    bounds = SceneBounds((0, 0, 0), (1, 1, 1))
    inside = np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [0.999, 0.2, 0.3]])
    outside = np.array(
        [[1.0, 0.5, 0.5], [0.5, -1e-6, 0.5], [2.0, 2.0, 2.0], [0.5, 0.5, np.nan], [np.inf, 0.5, 0.5], [0.5, -np.inf, 0.2]]
    )
    cin, cout = np.full((3, 3), 0.3), np.full((len(outside), 3), 0.9)
    ref = voxelize(inside, cin, bounds, 10)
    both = voxelize(np.concatenate([inside, outside]), np.concatenate([cin, cout]), bounds, 10)
    assert torch.equal(ref, both) and int(ref[OCCUPANCY].sum()) == 3
    only_out = voxelize(outside, cout, bounds, 10)
    assert only_out[OCCUPANCY].sum() == 0 and torch.all(only_out[:6] == 0)
    assert not crop_contains(bounds, outside[:3]) and crop_contains(bounds, inside)
    empty = voxelize(np.zeros((0, 3)), np.zeros((0, 3)), bounds, 10)
    assert empty[OCCUPANCY].sum() == 0 and torch.all(empty[:6] == 0)


def test_batched_equals_unbatched() -> None:
    rng = np.random.default_rng(0)
    V = 20
    clouds = [rng.uniform(-0.5, 1.5, (n, 3)).astype(np.float32) for n in (300, 50, 0, 1000)]
    cols = [rng.uniform(0, 1, (len(c), 3)).astype(np.float32) for c in clouds]
    per_sample = [bounds_for(0.3 + 0.1 * b, (0.5, 0.5, 0.5 + 0.05 * b)) for b in range(len(clouds))]
    for bounds in (scene_bounds(), per_sample):
        singles = [
            voxelize(p, c, bounds[b] if isinstance(bounds, list) else bounds, V) for b, (p, c) in enumerate(zip(clouds, cols))
        ]
        ragged = voxelize(clouds, cols, bounds, V)
        assert ragged.shape == (4, 10, V, V, V)
        n_max = max(len(c) for c in clouds)
        padded_p = np.full((4, n_max, 3), 7.0, np.float32)  # junk where masked, some inside
        padded_p[:, ::2] = 0.5
        padded_c = np.zeros((4, n_max, 3), np.float32)
        mask = np.zeros((4, n_max), bool)
        for b, (p, c) in enumerate(zip(clouds, cols)):
            padded_p[b, : len(p)], padded_c[b, : len(p)], mask[b, : len(p)] = p, c, True
        padded = voxelize(torch.from_numpy(padded_p), torch.from_numpy(padded_c), bounds, V, mask=torch.from_numpy(mask))
        for b in range(4):
            assert torch.equal(ragged[b], singles[b]) and torch.equal(padded[b], singles[b])
    per_sample_arr = np.stack([b.as_array() for b in per_sample])
    assert torch.equal(voxelize(clouds, cols, per_sample_arr, V), voxelize(clouds, cols, per_sample, V))


def test_torch_equals_numpy_reference(rig: dict[str, CameraObs]) -> None:
    cloud = fuse_cameras(rig)
    pts, cols, seg = fuse_cameras_numpy(rig)
    np.testing.assert_allclose(cloud.points.numpy(), pts, atol=2e-6)
    np.testing.assert_array_equal(cloud.colours.numpy(), cols)
    np.testing.assert_array_equal(cloud.seg.numpy(), seg)
    p32, c32 = cloud.points.numpy(), cloud.colours.numpy()
    for bounds, V in ((scene_bounds(), 50), (bounds_for(0.4, (0.0, 0.0, 0.86)), 50), (scene_bounds(), 17)):
        g_t = voxelize(cloud.points, cloud.colours, bounds, V).numpy()
        g_n = voxelize_numpy(p32, c32, bounds, V)
        assert g_t[OCCUPANCY].sum() > 100
        np.testing.assert_array_equal(g_t[OCCUPANCY], g_n[OCCUPANCY])
        np.testing.assert_allclose(g_t, g_n, atol=2e-6, rtol=0)


def test_out_buffer_and_dtype(rig: dict[str, CameraObs]) -> None:
    cloud = fuse_cameras(rig)
    ref = voxelize_cloud(cloud, scene_bounds(), 30)
    buf = torch.full((1, 10, 30, 30, 30), 5.0)
    voxelize(cloud.points[:10], cloud.colours[:10], scene_bounds(), 30, out=buf)  # dirty it
    got = voxelize(cloud.points, cloud.colours, scene_bounds(), 30, out=buf)
    assert torch.equal(got, ref) and got.data_ptr() == buf.data_ptr()
    g64 = voxelize(cloud.points.double(), cloud.colours.double(), scene_bounds(), 30)
    assert g64.dtype == torch.float64
    assert torch.equal(g64[OCCUPANCY].float(), ref[OCCUPANCY]) or (g64[OCCUPANCY].float() != ref[OCCUPANCY]).sum() < 5
    with pytest.raises(ValueError):
        voxelize(cloud.points, cloud.colours, scene_bounds(), 30, out=torch.empty(1, 10, 31, 31, 31))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu(rig: dict[str, CameraObs]) -> None:
    cpu = fuse_cameras(rig)
    gpu = fuse_cameras(rig, device="cuda")
    assert gpu.points.is_cuda
    torch.testing.assert_close(gpu.points.cpu(), cpu.points, atol=1e-5, rtol=0)
    for V in (50, 100):
        g_gpu = voxelize(cpu.points.cuda(), cpu.colours.cuda(), scene_bounds(), V)
        assert g_gpu.is_cuda
        g_cpu = voxelize(cpu.points, cpu.colours, scene_bounds(), V)
        torch.testing.assert_close(g_gpu.cpu(), g_cpu, atol=1e-5, rtol=0)
        assert torch.equal(g_gpu[OCCUPANCY].cpu(), g_cpu[OCCUPANCY])
    batched = voxelize([cpu.points.cuda()] * 2, [cpu.colours.cuda()] * 2, scene_bounds(), 50)
    torch.testing.assert_close(batched[1].cpu(), voxelize(cpu.points, cpu.colours, scene_bounds(), 50), atol=1e-5, rtol=0)


# ------------------------------------------------------------------ translation round trips


@pytest.mark.parametrize("bounds", [scene_bounds(), bounds_for(0.3, (0.31, -0.22, 0.93)), bounds_for(0.4, (0.0, 0.0, 0.76))])
@pytest.mark.parametrize("V", [50, 100])
def test_index_point_round_trips(bounds: SceneBounds, V: int) -> None:
    idx = np.stack(np.meshgrid(*(np.arange(V),) * 3, indexing="ij"), -1).reshape(-1, 3)
    np.testing.assert_array_equal(point_to_voxel_index(voxel_index_to_point(idx, bounds, V), bounds, V), idx)
    rng = np.random.default_rng(V)
    pts = rng.uniform(bounds.lo, bounds.hi, (5000, 3))
    back = voxel_index_to_point(point_to_voxel_index(pts, bounds, V), bounds, V)
    assert np.all(np.abs(back - pts) <= bounds.resolution(V) / 2 + 1e-12)
    # clipping: points beyond the crop go to the border voxel; unclipped keeps the raw index
    far = np.array([bounds.hi]) + 1.0
    assert np.all(point_to_voxel_index(far, bounds, V) == V - 1)
    assert np.all(point_to_voxel_index(far, bounds, V, clip=False) >= V)


# --------------------------------------------------------------------- rotation round trips


def test_discrete_euler_matches_peract_convention() -> None:
    assert NUM_ROTATION_BINS == 72
    np.testing.assert_array_equal(quaternion_to_discrete_euler([0, 0, 0, 1]), [36, 36, 36])
    q_z90 = Rotation.from_euler("z", 90, degrees=True).as_quat()
    np.testing.assert_array_equal(quaternion_to_discrete_euler(q_z90), [36, 36, 54])
    q_x180 = Rotation.from_euler("x", 180, degrees=True).as_quat()  # 180 + 180 = 360 -> bin 0
    assert quaternion_to_discrete_euler(q_x180)[0] == 0
    # PerAct: disc = round((as_euler('xyz', deg) + 180) / 5), 72 -> 0
    q = Rotation.random(500, random_state=2).as_quat()
    euler = Rotation.from_quat(q).as_euler("xyz", degrees=True) + 180
    peract = np.around(euler / 5).astype(int)
    peract[peract == 72] = 0
    np.testing.assert_array_equal(quaternion_to_discrete_euler(q), peract)
    np.testing.assert_allclose(
        np.abs(np.sum(discrete_euler_to_quaternion(peract) * Rotation.from_euler("xyz", peract * 5 - 180, degrees=True).as_quat(), -1)), 1.0
    )


def test_rotation_bins_round_trips() -> None:
    rng = np.random.default_rng(3)
    n = 5000
    # canonical bins (middle angle strictly inside (-90, 90) degrees): bins -> quat -> bins is identity
    bins = np.stack([rng.integers(0, 72, n), rng.integers(19, 54, n), rng.integers(0, 72, n)], 1)
    np.testing.assert_array_equal(quaternion_to_discrete_euler(discrete_euler_to_quaternion(bins)), bins)
    # any bins: canonicalisation is idempotent and keeps the rotation
    anyb = rng.integers(0, 72, (n, 3))
    canon = canonical_rotation_bins(anyb)
    np.testing.assert_array_equal(canonical_rotation_bins(canon), canon)
    assert np.all((canon >= 0) & (canon < 72))
    assert _rotation_angle_deg(discrete_euler_to_quaternion(anyb), discrete_euler_to_quaternion(canon)).max() < 1e-6
    # quat -> bins -> quat: each Euler angle moves <= 2.5 deg, so the rotation moves <= 7.5 deg
    q = Rotation.random(n, random_state=4).as_quat()
    err = _rotation_angle_deg(q, discrete_euler_to_quaternion(quaternion_to_discrete_euler(q)))
    assert err.max() <= 7.5 + 1e-9


def test_gripper_pose_round_trips() -> None:
    rng = np.random.default_rng(5)
    n = 2000
    bounds, V = bounds_for(0.4, (0.05, -0.1, 0.9)), 50
    pos = rng.uniform(bounds.lo, bounds.hi, (n, 3))
    quat = Rotation.random(n, random_state=6).as_quat()
    pose = np.concatenate([pos, quat], 1)
    idx, rot = gripper_pose_to_voxel_action(pose, bounds, V)
    assert idx.shape == (n, 3) and rot.shape == (n, 3) and idx.dtype == np.int64
    back = voxel_action_to_gripper_pose(idx, rot, bounds, V)
    assert back.shape == (n, 7)
    assert np.all(np.abs(back[:, :3] - pos) <= bounds.resolution(V) / 2 + 1e-12)
    assert _rotation_angle_deg(quat, back[:, 3:]).max() <= 7.5 + 1e-9
    idx2, rot2 = gripper_pose_to_voxel_action(back, bounds, V)
    np.testing.assert_array_equal(idx2, idx)
    regular = (rot[:, 1] > 18) & (rot[:, 1] < 54)  # not at gimbal lock (y = +-90 deg)
    assert regular.mean() > 0.9
    np.testing.assert_array_equal(rot2[regular], rot[regular])
    # at gimbal lock the bins may change representation but not the rotation
    assert _rotation_angle_deg(discrete_euler_to_quaternion(rot), discrete_euler_to_quaternion(rot2)).max() < 1e-6
    one = voxel_action_to_gripper_pose(idx[0], rot[0], bounds, V)
    np.testing.assert_allclose(one, back[0])


# ----------------------------------------------------------------------------- back-projection


def test_backprojected_plane_points_lie_on_plane() -> None:
    H, W, plane_z = 48, 64, 0.76
    K = pinhole_intrinsics(H, W, 55.0)
    T = look_at((0.7, 0.3, 1.9), (0.0, -0.1, plane_z))
    cam = render_plane_and_boxes(K, T, H, W, plane_z=plane_z)
    assert np.all(cam.seg == 0) and cam.depth.max() < 4.0  # the whole view sees the plane
    depth = cam.depth.copy()
    depth[0, :5] = [0.0, -1.0, np.nan, np.inf, 4.5]  # invalid: <= 0, non-finite, beyond max depth
    cam_bad = CameraObs(cam.rgb, depth, cam.seg, K, T)
    cloud = backproject(cam_bad)
    assert len(cloud) == H * W - 5
    np.testing.assert_allclose(cloud.points[:, 2].numpy(), plane_z, atol=2e-5)
    assert torch.all((cloud.colours >= 0) & (cloud.colours <= 1)) and cloud.seg.dtype == torch.int32
    assert len(backproject(cam_bad, max_depth=1.0)) < len(cloud)
    # camera-frame depth of every world point equals the image depth it came from
    uv, z = project(cloud.points, K, T)
    rows, cols = np.indices((H, W))
    valid = np.isfinite(depth) & (depth > 0) & (depth < 4.0)
    np.testing.assert_allclose(uv.numpy(), np.stack([cols[valid], rows[valid]], 1), atol=1e-3)
    np.testing.assert_allclose(z.numpy(), depth[valid], rtol=1e-5)


def test_known_point_projects_to_pixel_and_back() -> None:
    H, W = 96, 128
    K = np.array([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down from z = 1
    T[:3, 3] = (0.0, 0.0, 1.0)
    np.testing.assert_allclose(T, look_at((0, 0, 1), (0, 0, 0), up=(0, 1, 0)), atol=1e-12)
    p = np.array([0.105, 0.195, 0.0])  # camera frame (0.105, -0.195, 1) -> u = 74, v = 28
    uv, z = project(p, K, T)
    np.testing.assert_allclose(uv.numpy(), [[74.0, 28.0]], atol=1e-9)
    np.testing.assert_allclose(z.numpy(), [1.0])
    cam = render_plane_and_boxes(K, T, H, W, plane_z=0.0)
    np.testing.assert_allclose(cam.depth, 1.0, atol=1e-6)
    cloud = backproject(cam)
    np.testing.assert_allclose(cloud.points[28 * W + 74].numpy(), p, atol=1e-6)
    np.testing.assert_allclose(deproject(uv, z, K, T).numpy(), [p], atol=1e-12)


def test_fuse_cameras_selection(rig: dict[str, CameraObs]) -> None:
    front = backproject(rig["front"])
    assert len(fuse_cameras(rig, ["front"])) == len(front)
    both = fuse_cameras(rig, ["front", "left_wrist"])
    assert len(both) == len(front) + len(backproject(rig["left_wrist"]))
    assert torch.equal(both.points[: len(front)], front.points)
    assert len(fuse_cameras(list(rig.values()))) == len(fuse_cameras(rig))
    with pytest.raises(KeyError):
        fuse_cameras(rig, ["overhead"])
    # background pixels (BACKGROUND_DEPTH beyond the max depth) never appear
    assert BACKGROUND_DEPTH > 4.0 and torch.all(fuse_cameras(rig).seg >= 0)
    box = fuse_cameras(rig).of_body(1)
    assert len(box) > 0 and np.all(np.abs(box.points.numpy() - [0.0, 0.0, 0.86]) <= [0.1 + 5e-3, 0.15 + 5e-3, 0.1 + 5e-3])


# ------------------------------------------------------------------------------ alpha helpers


def test_auto_alpha_on_known_box(rig: dict[str, CameraObs]) -> None:
    rng = np.random.default_rng(7)
    half = np.array([0.15, 0.1, 0.25])  # box 0.3 x 0.2 x 0.5 m
    centre = np.array([0.2, -0.3, 1.0])
    corners = centre + half * np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    pts = np.concatenate([corners, centre + rng.uniform(-1, 1, (500, 3)) * half])
    assert object_extent(pts) == pytest.approx(0.5)
    alpha = auto_alpha(pts)
    assert alpha == pytest.approx((0.5 + 0.05) / 2.0)
    assert crop_contains(bounds_for(alpha, centre), pts)
    assert not crop_contains(bounds_for(0.2, centre), pts)  # 0.4 m cube: too small for 0.5 m
    assert required_alpha(pts, centre) == pytest.approx(0.25)
    assert auto_alpha(pts * 10) == 1.0  # clipped to (0, 1]
    assert 0 < auto_alpha(centre[None], padding=0.0) <= 1e-6
    with pytest.raises(ValueError):
        auto_alpha(np.zeros((0, 3)))
    # the synthetic box seen by the cameras (0.2 x 0.3 x 0.2 m): extent 0.3 (up to depth noise)
    box = fuse_cameras(rig).of_body(1).points.numpy()
    assert auto_alpha(box) == pytest.approx((0.3 + 0.05) / 2.0, abs=0.01)


def test_bench_smoke() -> None:
    r = bench_voxelize(n_points=3 * 32 * 32, sizes=(8, 20), repeats=1)
    assert r["n_points"] == 3 * 32 * 32 and r["threads"] == 1
    for V in (8, 20):
        s = r["sizes"][V]
        assert s["occupancy_equal"] and s["max_abs_diff"] < 1e-5 and s["occupied"] > 0
        assert set(s["voxelize_ms"]) == {"torch", "torch_out", "numpy"}
