"""Tests of the simulation package ``tasks``, all on the real PyBullet simulator (no mocks).

- success predicates read the physical state: the expert succeeds, a noop episode and an expert
  without its stabilizing arm fail, and undoing the achieved state after a success flips the
  predicate back to False;
- keyframe extraction (PerAct's heuristic with the stopped buffer) on synthetic trajectories;
- camera geometry: intrinsics / extrinsics / depth / segmentation agree with what is rendered;
- the Gymnasium-style API of ``tasks.make``;
- variation sampling (roles, NSV, FAS, appearances);
- RRT-Connect in a 2-D toy configuration space.

Images are 64x64 and only the front camera is rendered wherever the picture does not matter.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

import tasks
from tasks.assets import block_urdf
from tasks.base import SCALE_RANGE, episode_arm
from tasks.cabinet import MAX_ROTATION
from tasks.env import BimanualEnv, run_expert
from tasks.hand_over_item import HandOverItem
from tasks.keyframes import ACTING_BUFFER, STABILIZING_BUFFER, keyframes
from tasks.open_drawer import OPEN_DISTANCE, OpenDrawer
from tasks.open_jar import OpenJar
from tasks.planner import rrt_connect
from tasks.put_item_in_drawer import PutItemInDrawer
from tasks.registry import TASK_NAMES
from tasks.robot import HAND_LINK, HOME
from tasks.scene import CAMERA_NAMES, BimanualScene
from tasks.types import JointAction, Observation, PoseAction

TASK_CLASSES = {"open_jar": OpenJar, "open_drawer": OpenDrawer, "put_item_in_drawer": PutItemInDrawer,
                "hand_over_item": HandOverItem}


def make_env(task: str, seed: int, arm: str | None, **kw) -> BimanualEnv:
    kw.setdefault("cameras", ("front",))
    kw.setdefault("image_size", 64)
    env = BimanualEnv(task, seed=seed, acting_arm=arm, **kw)
    env.reset()
    return env


@pytest.fixture
def env_factory():
    made: list[BimanualEnv] = []

    def factory(task, seed, arm, **kw):
        env = make_env(task, seed, arm, **kw)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


def idle(scene, n: int) -> None:
    for _ in range(n):
        scene.step_control()


# ============================================================================ 1. success predicates
def _undo_success(env: BimanualEnv) -> None:
    """Physically undo what the expert achieved, the task's own way."""
    t, s, ex = env.task, env.scene, env.executor
    A, S = t.acting_arm, t.stabilizing_arm
    if env.task_name == "open_drawer":
        # the stabilizing hand lifts off the cabinet top: the drawer stays open, contact is gone
        p, q = s.grasp_pose(S)
        ex.execute_keyframe({S: t.pose(p + [0, 0, 0.10], q, False)})
    elif env.task_name == "open_jar":
        # the stabilizing gripper opens: no grip on the jar any more
        ex.execute_keyframe({S: t.current(S, open_=True)})
    elif env.task_name == "hand_over_item":
        # the receiver lets go: the block drops onto the table
        ex.execute_keyframe({S: t.current(S, open_=True)})
        idle(s, 20)
    elif env.task_name == "put_item_in_drawer":
        # the item is put back on the cabinet's top, outside the drawer
        s.sim.set_pose(t.item, t.cab.top_centre() + [0, 0, 0.03], Rotation.from_euler("z", t.cab.yaw).as_quat())
        idle(s, 10)


@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("seed,arm", [(0, "left"), (1, "right")])
def test_expert_succeeds_and_undoing_it_fails(env_factory, task, seed, arm):
    env = env_factory(task, seed, arm)
    assert env.task.acting_arm == arm
    assert not env.task.success(), "success before anything happened"
    assert run_expert(env) is True
    assert env.task.success()
    _undo_success(env)
    assert not env.task.success(), "the predicate still holds after the achieved state was undone"


@pytest.mark.parametrize("task", TASK_NAMES)
def test_noop_episode_fails(env_factory, task):
    env = env_factory(task, 0, "left")
    idle(env.scene, 20)
    assert env.scene.timestep == 20
    assert env.task.success() is False


def test_open_drawer_without_stabilizing_fails_although_drawer_opened(env_factory):
    env = env_factory("open_drawer", 0, "left")
    assert run_expert(env, skip="stabilizing") is False
    cab = env.task.cab
    # the acting arm did its part: the drawer really is open beyond the threshold ...
    assert cab.opening("bottom") > OPEN_DISTANCE
    # ... so the failure is the missing stabilizing contact
    assert not cab.top_contact(env.scene, env.task.stabilizing_arm)


@pytest.mark.parametrize("height,seen", [(0.008, True), (0.015, True), (0.04, False)])
def test_cabinet_top_proximity_sensor_range(env_factory, height, seen):
    """The paper's proximity sensor on the cabinet top: a hand hovering within PROXIMITY_RANGE
    (2 cm) above the top plate stabilizes it, one 4 cm above does not."""
    from tasks.base import down_quat
    from tasks.cabinet import PROXIMITY_RANGE
    env = env_factory("open_drawer", 0, "left")
    t, S = env.task, env.task.stabilizing_arm
    n = t.cab.front_normal
    q = down_quat(np.arctan2(n[1], n[0]) + np.pi / 2)
    sp = t.stabilize_point()
    env.executor.execute_keyframe({S: PoseAction(sp + [0, 0, 0.10], q, False, collide=True)})
    # the grasp frame sits between the fingertips: the fingertips' lowest point is ~1 cm below it
    env.executor.execute_keyframe({S: PoseAction(sp + [0, 0, height + 0.01], q, False)})
    gap = min(c[8] for hl in (HAND_LINK, 9, 10) for c in env.scene.sim.closest(env.scene.arms[S].body, t.cab.body, 0.2, link_a=hl))
    assert (gap <= PROXIMITY_RANGE) == seen, gap
    assert t.cab.top_contact(env.scene, S) is seen
    assert not t.cab.top_contact(env.scene, t.acting_arm)     # the other hand is at home


def test_joint_velocities_are_control_step_averages(env_factory):
    """Observed joint velocities are the motion over the last control step, so the keyframe
    heuristic sees a Cartesian line as motion (the engine's instantaneous velocities are ~10x
    smaller there) and finds no stop in the middle of the pre-grasp -> handle approach."""
    env = env_factory("open_drawer", 0, "left")
    qs, dqs = [], []

    def rec(scene, targets):
        o = scene.arm_obs("left")
        qs.append(o.joint_positions)
        dqs.append(o.joint_velocities)

    assert run_expert(env, on_step=rec)
    q, dq = np.array(qs), np.array(dqs)
    from tasks.scene import CONTROL_HZ
    np.testing.assert_allclose(dq[1:], np.diff(q, axis=0) * CONTROL_HZ, atol=1e-6)
    moving = np.abs(dq).max(axis=1) > 0.1
    kf = keyframes(np.ones(len(q)), dq, ACTING_BUFFER)
    assert not any(moving[k - 1] and moving[k] and moving[min(k + 1, len(q) - 1)] for k in kf[:-1])


def test_open_jar_without_stabilizing_fails(env_factory):
    env = env_factory("open_jar", 0, "left")
    t = env.task
    held_lid = []
    ok = run_expert(env, skip="stabilizing",
                    on_step=lambda scene, _: held_lid.append(scene.holding(t.acting_arm) == (t.lid, -1)))
    assert ok is False
    # the acting arm did grasp and turn the lid, but a free jar turns with it: never unscrewed
    assert any(held_lid), "the acting arm never grasped the lid"
    assert t.screw is not None and t.angle < np.deg2rad(1.0)
    assert t.scene.holding(t.stabilizing_arm) is None


# ============================================================================ 5. keyframes
def _traj(T, stopped_frames, gripper_closed_from=None, moving=0.5, stopped=0.05):
    """Joint velocities (T, 7): ``moving`` on joint 3 except at ``stopped_frames`` (``stopped``
    on every joint, inside the default stopping_delta 0.1); gripper open, closed from a frame."""
    v = np.zeros((T, 7))
    v[:, 3] = moving
    v[list(stopped_frames)] = stopped
    g = np.ones(T)
    if gripper_closed_from is not None:
        g[gripper_closed_from:] = 0.0
    return g, v


def test_keyframes_stop_buffer_gripper_change_and_last_frame():
    # T = 30. Moving at 0-4, stopped at 5-19, moving at 20-25, stopped at 26-29; the gripper
    # closes at frame 24 (open at 0-23, closed at 24-29). The rule (PerAct keypoint_discovery):
    # - gripper change: frame 24 (g[24] != g[23]);
    # - last frame: 29;
    # - stop at i: velocities small, the buffer run out, i < T-2 (frame 28 = T-2 excluded) and
    #   g[i-2] == g[i-1] == g[i] == g[i+1] (so 22..25 cannot be stops around the change at 24);
    #   after a stop at i the buffer B blocks frames i+1..i+B; frame i+B+1 may stop again.
    # Buffer 4: stops at 5, 10 (5+4+1), 15; 20 is moving; then 26 (buffer long run out; the gripper
    #   window g[24..27] is constant); 27 is blocked, 28 is T-2 -> [5, 10, 15, 24, 26, 29].
    # Buffer 12: stops at 5, 18 (5+12+1); 19 is stopped but blocked, 26 still blocked (18+12 = 30)
    #   -> [5, 18, 24, 29]. No final pop: 29-1 != 24 and 29-1 != 26.
    g, v = _traj(30, list(range(5, 20)) + list(range(26, 30)), gripper_closed_from=24)
    assert keyframes(g, v, ACTING_BUFFER) == [5, 10, 15, 24, 26, 29]
    assert keyframes(g, v, STABILIZING_BUFFER) == [5, 18, 24, 29]
    assert keyframes(g, v) == keyframes(g, v, 4)              # default: the acting buffer
    assert (ACTING_BUFFER, STABILIZING_BUFFER) == (4, 12)


def test_keyframes_velocity_tolerance_and_final_pop():
    # Velocities 0.15 on one joint exceed stopping_delta 0.1: never a stop; only the last frame.
    g, v = _traj(20, range(5, 15), stopped=0.15)
    assert keyframes(g, v, 4) == [19]
    # ... but with stopping_delta 0.2 they count as stopped: 5, 10 -> [5, 10, 19] (frame 15 moves).
    assert keyframes(g, v, 4, stopping_delta=0.2) == [5, 10, 19]
    # A gripper change at T-2 = 8 makes [8, 9]; PerAct drops the keyframe right before the last.
    g, v = _traj(10, [], gripper_closed_from=8)
    assert keyframes(g, v, 4) == [9]
    # A gripper change at frame 0 is never a keyframe (frame 0 never is), at frame 1 it is.
    g, v = _traj(10, [], gripper_closed_from=1)
    assert keyframes(g, v, 4) == [1, 9]
    # gripper_open is thresholded at 0.5 (commanded 0/1 or a fraction of open both work)
    g, v = _traj(10, [], gripper_closed_from=4)
    assert keyframes(g * 0.8 + 0.1, v, 4) == [4, 9]


# ============================================================================ 6. camera geometry
def _project(cam, p_world) -> np.ndarray:
    pc = np.linalg.inv(cam.extrinsics) @ np.r_[p_world, 1.0]
    assert pc[2] > 0, "point behind the camera"
    uvw = cam.intrinsics @ pc[:3]
    return uvw[:2] / uvw[2]


def _back_project(cam, rows, cols) -> np.ndarray:
    rays = np.linalg.inv(cam.intrinsics) @ np.vstack([cols, rows, np.ones_like(rows)]).astype(float)
    pts_cam = rays * cam.depth[rows, cols]
    return (cam.extrinsics[:3, :3] @ pts_cam).T + cam.extrinsics[:3, 3]


def _box_sdf(p, centre, half) -> np.ndarray:
    q = np.abs(np.atleast_2d(p) - centre) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _check_rigid(T: np.ndarray) -> None:
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(T[3], [0, 0, 0, 1])


@pytest.fixture
def scene128():
    s = BimanualScene(cameras=CAMERA_NAMES, image_size=128)
    yield s
    s.close()


@pytest.mark.parametrize("centre", [(0.25, 0.0, 0.03), (0.10, 0.15, 0.03), (0.0, -0.20, 0.03)])
def test_front_camera_projection_segmentation_and_depth(scene128, centre):
    size = 0.06
    centre = np.asarray(centre)
    body = scene128.sim.load_urdf(block_urdf((size,) * 3, "0.1 0.8 0.2 1", name="probe"), centre, fixed=True)
    cam = scene128.render("front")
    _check_rigid(cam.extrinsics)
    assert cam.rgb.shape == (128, 128, 3) and cam.seg.shape == cam.depth.shape == (128, 128)
    mask = cam.seg == body
    assert mask.sum() >= 20, "the block is (nearly) invisible from the front camera"
    rows, cols = np.nonzero(mask)
    # the green block is what the mask pixels show
    rgb = cam.rgb[rows, cols].astype(int)
    assert np.all(rgb[:, 1] > rgb[:, 0]) and np.all(rgb[:, 1] > rgb[:, 2])
    # the block's centre projects into its own mask, near the mask's centroid
    u, v = _project(cam, centre)
    assert mask[int(round(v)), int(round(u))]
    assert np.hypot(u - cols.mean(), v - rows.mean()) <= 2.0
    # back-projecting the depth at the centroid pixel lands on the block's visible surface
    i, j = int(round(rows.mean())), int(round(cols.mean()))
    assert mask[i, j]
    p = _back_project(cam, np.array([i]), np.array([j]))[0]
    assert abs(_box_sdf(p, centre, size / 2)[0]) <= 0.02
    # ... and so does every mask pixel (to within the renderer's pixel accuracy)
    assert np.abs(_box_sdf(_back_project(cam, rows, cols), centre, size / 2)).max() <= 0.02


def test_wrist_camera_moves_with_the_hand(scene128):
    s = scene128
    body = s.arms["left"].body
    cam0 = s.render("left_wrist")
    right0 = s.render("right_wrist").extrinsics
    _check_rigid(cam0.extrinsics)
    hand0 = s.sim.get_pose(body, HAND_LINK)
    q = HOME.copy()
    q[0] += 0.5
    q[1] += 0.3
    for _ in range(30):
        s.step_control({"left": q})
    cam1 = s.render("left_wrist")
    hand1 = s.sim.get_pose(body, HAND_LINK)
    assert np.linalg.norm(hand1[0] - hand0[0]) > 0.1, "the arm did not move"
    assert np.linalg.norm(cam1.extrinsics[:3, 3] - cam0.extrinsics[:3, 3]) > 0.1
    # the camera is rigidly mounted: its pose in the hand frame is the same before and after
    def in_hand(cam, hand):
        H = np.eye(4)
        H[:3, :3] = Rotation.from_quat(hand[1]).as_matrix()
        H[:3, 3] = hand[0]
        return np.linalg.inv(H) @ cam.extrinsics
    assert np.allclose(in_hand(cam0, hand0), in_hand(cam1, hand1), atol=1e-5)
    assert np.linalg.norm(cam1.extrinsics[:3, 3] - hand1[0]) < 0.10
    # the right wrist camera did not move with the left hand
    assert np.linalg.norm(s.render("right_wrist").extrinsics[:3, 3] - right0[:3, 3]) < 0.005
    # it looks along the gripper: a block 12 cm in front of the grasp frame is seen where the
    # extrinsics put it
    gp, gq = s.grasp_pose("left")
    z = Rotation.from_quat(gq).as_matrix()[:, 2]
    assert np.degrees(np.arccos(np.clip(cam1.extrinsics[:3, 2] @ z, -1, 1))) < 30.0
    centre = gp + z * 0.12
    probe = s.sim.load_urdf(block_urdf((0.03,) * 3, "0.1 0.8 0.2 1", name="probe"), centre, gq, fixed=True)
    cam = s.render("left_wrist")
    mask = cam.seg == probe
    assert mask.sum() >= 20
    u, v = _project(cam, centre)
    assert mask[int(round(v)), int(round(u))]
    rows, cols = np.nonzero(mask)
    assert np.hypot(u - cols.mean(), v - rows.mean()) <= 2.0


def test_front_camera_depth_back_projects_onto_the_table_plane():
    # Every pixel that sees the table top (the plane z = 0) must back-project to z = 0 exactly
    # (up to float32 depth). This pins the principal point: half a pixel off lifts the points by
    # ~8 mm at 64x64 (measured: mean 7.8 mm, max 10.7 mm; with cx = W/2, cy = H/2 - 1: < 0.1 mm).
    s = BimanualScene(cameras=("front",), image_size=64)
    try:
        cam = s.render("front")
        rows, cols = np.nonzero(cam.seg == s.table)
        assert len(rows) > 500
        z = _back_project(cam, rows, cols)[:, 2]
        assert np.abs(z).max() < 1e-3
    finally:
        s.close()


# ============================================================================ 7. Gymnasium API
def test_make_reset_step_api():
    env = tasks.make("open_drawer", seed=3, acting_arm="right", image_size=64)
    try:
        obs, info = env.reset()
        assert isinstance(obs, Observation) and isinstance(info, dict)
        assert info["goal"] == OpenDrawer.l_sa == obs.goal
        assert info["variation"]["acting_arm"] == "right" and info["variation"]["seed"] == 3
        assert obs.timestep == 0
        assert set(obs.cameras) == set(CAMERA_NAMES)
        for cam in obs.cameras.values():
            assert cam.rgb.shape == (64, 64, 3) and cam.rgb.dtype == np.uint8
            assert cam.depth.shape == (64, 64) and cam.depth.dtype == np.float32
            assert cam.seg.shape == (64, 64) and cam.seg.dtype == np.int32
            assert cam.intrinsics.shape == (3, 3) and cam.extrinsics.shape == (4, 4)
        assert set(obs.arms) == {"left", "right"}
        assert obs.object_ids == {"cabinet": env.task.cab.body}
        assert np.any(obs.cameras["front"].seg == env.task.cab.body)

        # a keyframe action for one arm: raise the right gripper by 5 cm
        p0 = obs.arms["right"].gripper_pose[:3].copy()
        left0 = obs.arms["left"].gripper_pose[:3].copy()
        action = {"right": PoseAction(p0 + [0, 0, 0.05], obs.arms["right"].gripper_pose[3:], True), "left": None}
        out = env.step(action)
        assert isinstance(out, tuple) and len(out) == 5
        obs2, reward, terminated, truncated, info2 = out
        assert isinstance(obs2, Observation)
        assert reward == 0.0 and isinstance(reward, float)
        assert terminated is False and truncated is False and info2 == {"success": False}
        assert obs2.timestep > 0
        assert np.linalg.norm(obs2.arms["right"].gripper_pose[:3] - (p0 + [0, 0, 0.05])) < 0.01
        assert np.linalg.norm(obs2.arms["left"].gripper_pose[:3] - left0) < 0.01

        # a joint action is one control step
        t = obs2.timestep
        obs3, *_ = env.step({"left": JointAction(HOME, 1.0), "right": JointAction(obs2.arms["right"].joint_positions, 1.0)})
        assert obs3.timestep == t + 1

        # reset with the same seed reproduces the layout
        o_a, _ = env.reset(seed=3)
        o_b, _ = env.reset(seed=3)
        assert np.array_equal(o_a.object_position, o_b.object_position)
    finally:
        env.close()


def test_single_camera_env_and_bad_names():
    env = tasks.make("hand_over_item", seed=0, acting_arm="left", cameras=("front",), image_size=64)
    try:
        obs, _ = env.reset()
        assert list(obs.cameras) == ["front"]
        assert obs.cameras["front"].rgb.shape == (64, 64, 3)
    finally:
        env.close()
    with pytest.raises(KeyError) as e:
        tasks.make("open_fridge")
    for name in ("open_fridge", *TASK_NAMES):
        assert name in str(e.value)
    with pytest.raises(ValueError, match="unknown camera"):
        BimanualScene(cameras=("top",))


# ============================================================================ 8. variations
SEEDS = range(20)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_variation_scale_fas_and_appearance(task):
    cls = TASK_CLASSES[task]
    for seed in SEEDS:
        assert cls.sample_variation(seed, "left", nsv=True).scale == 1.0
        v = cls.sample_variation(seed, "left")
        assert SCALE_RANGE[0] <= v.scale <= SCALE_RANGE[1]
        assert v == cls.sample_variation(seed, "left")                       # determined by the seed
        assert cls.sample_variation(seed, "left", fas=True).acting_arm == "right"
        assert cls.sample_variation(seed, fas=True).acting_arm == "right"
        assert cls.sample_variation(seed).acting_arm in ("left", "right")
        assert v.appearance == cls.appearances[0]
        assert cls.sample_variation(seed, "left", appearance="random").appearance in cls.appearances
    picked = {cls.sample_variation(seed, "left", appearance="random").appearance for seed in SEEDS}
    assert len(picked) > 1, "appearance='random' always picks the same appearance"
    for app in cls.appearances:
        assert cls.sample_variation(0, "left", appearance=app).appearance == app
    with pytest.raises(ValueError, match="unknown appearance"):
        cls.sample_variation(0, "left", appearance="plaid")


@pytest.mark.parametrize("task", ["open_drawer", "put_item_in_drawer"])
def test_cabinet_yaw_sign_matches_acting_arm(task):
    cls = TASK_CLASSES[task]
    for seed in SEEDS:
        left, right = cls.sample_variation(seed, "left"), cls.sample_variation(seed, "right")
        assert -MAX_ROTATION <= left.yaw < 0 < right.yaw <= MAX_ROTATION


@pytest.mark.parametrize("task", ["open_jar", "hand_over_item"])
def test_object_side_matches_acting_arm(task):
    cls = TASK_CLASSES[task]
    for seed in SEEDS:
        assert cls.sample_variation(seed, "left").position[1] > 0      # nearer the left arm (+y)
        assert cls.sample_variation(seed, "right").position[1] < 0


def test_episode_arm_protocol():
    assert [episode_arm(i, 4) for i in range(4)] == ["left", "left", "right", "right"]
    assert [episode_arm(i, 3) for i in range(3)] == ["left", "left", "right"]
    assert {episode_arm(i, 4, fas=True) for i in range(4)} == {"right"}


# ============================================================================ 9. planner
def _disc_world(radius=0.5):
    lower, upper = np.array([-2.0, -2.0]), np.array([2.0, 2.0])

    def free(q):
        q = np.asarray(q)
        return bool(np.all(q >= lower) and np.all(q <= upper) and np.linalg.norm(q) > radius)
    return lower, upper, free


def test_rrt_connect_goes_around_a_disc():
    lower, upper, free = _disc_world(0.5)
    start, goal = np.array([-1.0, 0.0]), np.array([1.0, 0.0])
    path = rrt_connect(start, goal, free, np.random.default_rng(0), step=0.15, res=0.04, lower=lower, upper=upper)
    assert path is not None and len(path) > 2
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], goal)
    # Check every segment at 1 mm against the disc shrunk by 1 mm: the planner samples edges every
    # res = 4 cm, and a chord of 4 cm between two free points can dip at most
    # r - sqrt(r^2 - 0.02^2) = 0.4 mm into a disc of radius 0.5 -- a 1 mm margin is exact, not slack.
    _, _, free_checked = _disc_world(0.5 - 1e-3)
    for a, b in zip(path[:-1], path[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 1e-3)) + 1)
        assert all(free_checked(a + (b - a) * t) for t in np.linspace(0, 1, n))
    # it really goes around: some waypoint is off the x axis by more than the radius
    assert max(abs(p[1]) for p in path) > 0.5
    # the same rng seed plans the same path
    again = rrt_connect(start, goal, free, np.random.default_rng(0), lower=lower, upper=upper)
    assert len(again) == len(path) and all(np.array_equal(a, b) for a, b in zip(again, path))


def test_rrt_connect_trivial_and_impossible_queries():
    lower, upper, free = _disc_world(0.5)
    rng = np.random.default_rng(1)
    # nothing in the way: the direct edge
    direct = rrt_connect([-1.0, 1.0], [1.0, 1.0], free, rng, lower=lower, upper=upper)
    assert len(direct) == 2
    # the goal inside the obstacle, or the start: no path
    assert rrt_connect([-1.0, 0.0], [0.1, 0.0], free, rng, lower=lower, upper=upper) is None
    assert rrt_connect([0.0, 0.2], [1.0, 0.0], free, rng, lower=lower, upper=upper) is None
    # the goal walled in by a ring: no path within the iteration budget
    def ring_free(q):
        r = np.linalg.norm(q)
        return bool(np.all(np.abs(q) <= 2.0) and not (0.8 <= r <= 1.0))
    assert rrt_connect([0.0, 0.0], [1.5, 0.0], ring_free, rng, max_iters=200, lower=lower, upper=upper) is None
