"""Tests of the simulation package ``tasks``, on the real simulators (no mocks): every test that
builds a scene runs on PyBullet and on SAPIEN (the ``sim`` parameter; SAPIEN's cases are skipped
where sapien is not installed), the same task code on both backends.

- success predicates read the physical state: the expert succeeds, a noop episode and an expert
  without its stabilizing arm fail with the right cause, undoing the achieved state after a
  success flips the predicate back, and each predicate fails on a scripted near-miss (a drawer
  opened 0.06 m, the item just outside the success box, the lid lifted short of the success
  region, the cube at the sensor but still in the stabilizing hand);
- grasps: the drawer handle is held by friction through a pull (nothing attached) and slips when
  the fingers squeeze too weakly; the official hold sensor on the cabinet top;
- the expert's official order (one arm at a time, the stabilizing arm first);
- episode ends: an unreachable target ends it as ``ik_failed``, one outside the action bounds as
  ``invalid_action``, 25 keyframe actions truncate it;
- keyframe extraction (PerAct's heuristic with the stopped buffer) on synthetic trajectories;
- camera geometry: intrinsics / extrinsics / depth / segmentation agree with what is rendered;
- the Gymnasium-style API of ``tasks.make``;
- variation sampling: the official spawn boundaries (footprint inside), the nearest-arm rules,
  yaw and scale ranges, the feasibility redraw and its counted limit, roles, NSV, FAS, appearances.
Motion planning (the line, IK sampling, OMPL) is tests/test_planner.py's.

Images are 64x64 and only the front camera is rendered wherever the picture does not matter.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import tasks
from tasks.assets import JarGeometry, block_urdf
from tasks.base import MAX_PLACEMENT_DRAWS, SCALE_RANGE, PlacementError, Variation, episode_arm
from tasks.cabinet import (CABINET_BOUNDARY_CENTRE, HOLD_ABOVE, HOLD_BELOW, HOLD_RADIUS, MAX_ROTATION,
                           PAPER_CABINET_AREA, CabinetFrame)
from tasks.env import BimanualEnv, run_expert
from tasks.executor import MOTION_FAILURES
import tasks.hand_over_item as ho
from tasks.hand_over_item import HandOverItem
from tasks.keyframes import ACTING_BUFFER, STABILIZING_BUFFER, keyframes
from tasks.layout import ACTION_BOUNDS, BASES, nearer_arm, official_to_world
from tasks.open_drawer import OPEN_DISTANCE, PRE_GRASP, PULL, OpenDrawer
from tasks.open_jar import OpenJar
from tasks.put_item_in_drawer import ITEM, SENSOR, PutItemInDrawer
from tasks.registry import TASK_NAMES
from tasks.robot import ATTACH_CENTRE, ATTACH_HALF_EXTENTS, HAND_LINK, HOME, TIP_OFFSET, reach
from tasks.scene import CAMERA_NAMES, BimanualScene
from tasks.types import JointAction, Observation, PoseAction

TASK_CLASSES = {"open_jar": OpenJar, "open_drawer": OpenDrawer, "put_item_in_drawer": PutItemInDrawer,
                "hand_over_item": HandOverItem}


def _sapien_installed() -> bool:
    try:
        import sapien  # noqa: F401
    except ImportError:
        return False
    return True


# the simulators every scene-building test runs on
_NEEDS_SAPIEN = pytest.mark.skipif(not _sapien_installed(),
                                   reason="SAPIEN 3 is not installed (pip install sapien==3.0.3)")
SIMS = ["pybullet", pytest.param("sapien", marks=_NEEDS_SAPIEN)]
# ... and those of a test that renders: SAPIEN's renderer (Vulkan; Mesa's lavapipe on a CPU) takes
# 10-25 s to start in a process, so a SAPIEN rendering case is a slow test
RENDER_SIMS = ["pybullet", pytest.param("sapien", marks=[_NEEDS_SAPIEN, pytest.mark.slow])]


def make_env(task: str, seed: int, arm: str | None, **kw) -> BimanualEnv:
    kw.setdefault("cameras", ("front",))
    kw.setdefault("image_size", 64)
    env = BimanualEnv(task, seed=seed, acting_arm=arm, **kw)
    env.reset()
    return env


@pytest.fixture(params=SIMS)
def env_factory(request):
    made: list[BimanualEnv] = []

    def factory(task, seed, arm, **kw):
        kw.setdefault("sim", request.param)
        env = make_env(task, seed, arm, **kw)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()


def idle(scene, n: int) -> None:
    for _ in range(n):
        scene.step_control()


def run_phases(env: BimanualEnv, n: int) -> None:
    """The expert's first ``n`` phases (each must plan and run)."""
    for phase in itertools.islice(env.task.expert(), n):
        rep = env.executor.execute_keyframe({a: phase.get(a) for a in ("left", "right")})
        assert rep.failure is None, rep


# ============================================================================ 1. success predicates
def _undo_success(env: BimanualEnv) -> str:
    """Physically undo what the expert achieved, the task's own way; returns the cause expected."""
    t, s, ex = env.task, env.scene, env.executor
    A, S = t.acting_arm, t.stabilizing_arm
    if env.task_name == "open_drawer":
        # the stabilizing hand lifts off the cabinet top: the drawer stays open, the hold sensor is empty
        p, q = s.grasp_pose(S)
        ex.execute_keyframe({S: t.pose(p + [0, 0, 0.10], q, False)})
        return "not_stabilized"
    if env.task_name == "open_jar":
        # the stabilizing gripper opens: no grasp on the jar any more
        ex.execute_keyframe({S: t.current(S, open_=True)})
        return "jar_not_held"
    if env.task_name == "hand_over_item":
        # the receiver (the acting arm) lets go: the cube drops onto the table
        ex.execute_keyframe({A: t.current(A, open_=True)})
        idle(s, 20)
        return "dropped"
    # put_item_in_drawer: the item is put back on the cabinet's top, outside the drawer
    s.sim.set_pose(t.item, t.cab.top_centre() + [0, 0, 0.03], Rotation.from_euler("z", t.cab.yaw).as_quat())
    idle(s, 10)
    return "item_outside"


@pytest.mark.integration
@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("seed,arm", [(0, "left"), (1, "right")])
def test_expert_succeeds_and_undoing_it_fails(env_factory, task, seed, arm):
    env = env_factory(task, seed, arm)
    assert env.task.acting_arm == arm
    assert env.task.unmet() is not None, "success before anything happened"
    at_rest = env.waypoint_miss()
    assert run_expert(env) == "success"
    assert env.task.success() and env.task.unmet() is None
    # the waypoint misses: the expert reaches each of its waypoints (within 1 cm: the press and the
    # grasps stop at contact), the arms at rest are far from them
    done = env.waypoint_miss()
    assert set(done) == {"acting", "stabilizing"} and all(done.values())
    assert all(d < 0.01 for v in done.values() for d in v), done
    assert all(d > 0.1 for v in at_rest.values() for d in v), at_rest
    cause = _undo_success(env)
    assert cause in type(env.task).causes
    assert env.task.unmet() == cause, "the predicate still holds (or fails for another reason) after the undo"
    assert not env.task.success()


NOOP_CAUSE = {"open_drawer": "drawer_not_open", "open_jar": "lid_on", "put_item_in_drawer": "drawer_not_open",
              "hand_over_item": "not_picked"}


@pytest.mark.integration
@pytest.mark.parametrize("task", TASK_NAMES)
def test_noop_episode_fails(env_factory, task):
    env = env_factory(task, 0, "left")
    idle(env.scene, 20)
    assert env.scene.timestep == 20
    assert env.task.success() is False
    assert env.task.unmet() == NOOP_CAUSE[task]
    assert NOOP_CAUSE[task] in TASK_CLASSES[task].causes      # the causes a task declares


@pytest.mark.integration
def test_open_drawer_without_stabilizing_fails_although_drawer_opened(env_factory):
    env = env_factory("open_drawer", 0, "left")
    assert run_expert(env, skip="stabilizing") == "not_stabilized"
    cab = env.task.cab
    # the acting arm did its part: the drawer really is open beyond the threshold ...
    assert cab.opening("bottom") > OPEN_DISTANCE
    # ... so the failure is the empty hold sensor
    assert not cab.held(env.scene)


@pytest.mark.integration
def test_open_jar_without_stabilizing_fails(env_factory):
    env = env_factory("open_jar", 0, "left")
    t = env.task
    held_lid = []
    cause = run_expert(env, skip="stabilizing",
                       on_step=lambda scene, _: held_lid.append(scene.holding(t.acting_arm) == (t.lid, -1)))
    assert cause == "jar_not_held"
    # the acting arm did its part: the lid grasped (attached), off the jar and in the success region ...
    assert any(held_lid), "the acting arm never grasped the lid"
    assert t.seat is None and t.lid_in_region()
    # ... so the failure is the missing grasp on the bottle
    assert not any(t.grasp_on_jar(a) for a in ("left", "right"))


def test_hold_sensor_geometry():
    """The official hold sensor (open_drawer): a cylinder of HOLD_RADIUS about the chest top's
    vertical axis, from HOLD_BELOW under to HOLD_ABOVE over the top plate, scaled with the chest."""
    for scale in (0.9, 1.0):
        for yaw in (-0.3, 0.2):
            cab = CabinetFrame(Variation(seed=0, acting_arm="left", scale=scale, position=(-0.1, 0.05), yaw=yaw))
            top, s = cab.top_centre(), cab.g.scale
            side = np.cross(cab.front_normal, [0, 0, 1])
            assert cab.in_hold_sensor(top)
            assert cab.in_hold_sensor(top + [0, 0, 0.99 * HOLD_ABOVE * s])
            assert not cab.in_hold_sensor(top + [0, 0, 1.01 * HOLD_ABOVE * s])
            assert cab.in_hold_sensor(top - [0, 0, 0.99 * HOLD_BELOW * s])
            assert not cab.in_hold_sensor(top - [0, 0, 1.01 * HOLD_BELOW * s])
            for d in (side, cab.front_normal):      # round: the same radius every way
                assert cab.in_hold_sensor(top + d * 0.99 * HOLD_RADIUS * s)
                assert not cab.in_hold_sensor(top + d * 1.01 * HOLD_RADIUS * s)


@pytest.mark.integration
@pytest.mark.parametrize("dz,dxy,held", [(0.001, 0.0, True), (0.01, 0.0, True), (0.04, 0.0, False),
                                         (0.001, 0.07, False)])
def test_hold_sensor_with_the_stabilizing_hand(env_factory, dz, dxy, held):
    """The stabilizing hand pressing on the top's centre (as the expert does) or hovering 1 cm over it
    is in the hold sensor; 4 cm over it (the expert's pre-press point) or 7 cm to the side it is not.
    Either arm counts (official), so the acting arm at HOME must not."""
    env = env_factory("open_drawer", 0, "left")
    t, S, cab = env.task, env.task.stabilizing_arm, env.task.cab
    top, q = cab.top_centre(), OpenDrawer.press_quat(cab)
    side = np.cross(cab.front_normal, [0, 0, 1])
    assert env.executor.execute_keyframe({S: PoseAction(top + [0, 0, 0.10] + side * dxy, q, False, collide=True)}).failure is None
    assert env.executor.execute_keyframe({S: PoseAction(top + [0, 0, dz] + side * dxy, q, False)}).failure is None
    tip = env.scene.grasp_pose(S)[0]
    assert np.linalg.norm(tip - (top + [0, 0, dz] + side * dxy)) < 0.01
    assert cab.in_hold_sensor(tip) is held
    assert cab.held(env.scene) is held
    assert not cab.in_hold_sensor(env.scene.grasp_pose(t.acting_arm)[0])


# ============================================================================ 2. near-misses
def test_drawer_opened_short_of_the_threshold_is_not_open(env_factory):
    """Official: the bottom drawer more than 0.07 m from its start. 0.06 m is a near-miss."""
    env = env_factory("open_drawer", 0, "left")
    t = env.task
    assert OPEN_DISTANCE == 0.07
    t.sim.reset_joints(t.cab.body, [0], [0.06])
    assert t.cab.opening("bottom") == pytest.approx(0.06)
    assert t.unmet() == "drawer_not_open"
    t.sim.reset_joints(t.cab.body, [0], [0.08])
    assert t.unmet() == "not_stabilized"        # past the threshold, the next condition decides
    t.sim.reset_joints(t.cab.body, [0, 2], [0.0, 0.2])
    assert t.unmet() == "drawer_not_open"       # the bottom drawer counts, not the top one


def _place_item(t: PutItemInDrawer, local_xyz) -> None:
    """The item at ``local_xyz`` in the cabinet frame plus the top drawer's opening (no physics step)."""
    p = np.asarray(local_xyz, float) + [t.cab.opening("top"), 0, 0]
    t.sim.set_pose(t.item, t.cab.to_world(p), t.cab.rot.as_quat())


def test_item_just_outside_the_success_box_is_outside(env_factory):
    """Official success_top: part of the item inside a 0.30 x 0.30 x 0.075 m box on the top drawer's
    floor, moving with the drawer. An item resting just beyond the box (past the drawer's front
    edge) or on the cabinet's top is a near-miss; one overlapping the box's edge is a success."""
    env = env_factory("put_item_in_drawer", 0, "left")
    t, g = env.task, env.task.cab.g
    t.sim.reset_joints(t.cab.body, [2], [0.17])
    floor = g.drawer_interior_local(2)[0][2]
    front = SENSOR[0] * g.scale / 2                # the box's face on the drawer's front side
    z = floor + ITEM / 2 + 0.002
    _place_item(t, (0.0, 0.0, z))
    assert t.item_in_sensor() and t.unmet() is None
    # overlapping the front edge by a centimetre: still part of the item inside
    _place_item(t, (front + ITEM / 2 - 0.01, 0.0, z))
    assert t.unmet() is None
    # beyond the front edge by 2 cm more than the item's (yawed) half-diagonal: outside
    _place_item(t, (front + ITEM + 0.02, 0.0, z))
    assert not t.item_in_sensor() and t.unmet() == "item_outside"
    # beside the drawer, as high as its floor
    _place_item(t, (0.0, SENSOR[1] * g.scale / 2 + ITEM + 0.02, z))
    assert t.unmet() == "item_outside"
    # where it starts: on the cabinet's top
    _place_item(t, (0.0, 0.0, g.height + ITEM / 2 + 0.001))
    assert t.unmet() == "item_outside"
    # with the drawer shut and the item on the top, the drawer is the first unmet condition
    t.sim.reset_joints(t.cab.body, [2], [0.0])
    _place_item(t, (0.0, 0.0, g.height + ITEM / 2 + 0.001))
    assert t.unmet() == "drawer_not_open"


@pytest.mark.integration
def test_lid_lifted_short_of_the_success_region_is_outside(env_factory, monkeypatch):
    """A scripted near-miss through the physics: the expert lifts the lid 3 cm instead of 15, short
    of the success region (it begins 5 cm above the seated lid): the lid is off its seat, the jar
    held, and the lid not in the region."""
    from tasks import open_jar
    monkeypatch.setattr(open_jar, "LIFT", 0.03)
    env = env_factory("open_jar", 0, "left")
    t = env.task
    assert run_expert(env) == "lid_outside"
    assert t.seat is None and not t.lid_seated() and not t.lid_in_region()
    assert t.grasp_on_jar(t.stabilizing_arm)


def _hand_over_until(env: BimanualEnv, done):
    """Runs the expert's phases, each planned and run, up to and including the first for which
    ``done(phase)`` holds; returns the expert (its remaining phases)."""
    expert = env.task.expert()
    for phase in expert:
        rep = env.executor.execute_keyframe({a: phase.get(a) for a in ("left", "right")})
        assert rep.failure is None, rep
        if done(phase):
            return expert
    raise AssertionError("the expert ended first")


@pytest.mark.integration
@pytest.mark.parametrize("arm", ["left", "right"])
def test_cube_at_the_sensor_in_the_stabilizing_hand_is_not_handed_over(env_factory, arm):
    """The stabilizing arm picks the cube and carries it into the acting arm's success sensor
    itself: the sensor alone would count it, the hand-over predicate does not."""
    env = env_factory("hand_over_item", 0, arm)
    t, S = env.task, env.task.stabilizing_arm
    phases = list(itertools.takewhile(lambda ph: t.acting_arm not in ph, t.expert()))
    for ph in phases:                             # pick, lift and turn horizontal
        assert env.executor.execute_keyframe({a: ph.get(a) for a in ("left", "right")}).failure is None
    assert env.scene.grasping(S, t.cube) and t.unmet() == "not_handed_over"
    p, q = env.scene.grasp_pose(S)
    target = p + (t.points(t.v)["sensor"] - env.scene.sim.get_pose(t.cube)[0])
    assert env.executor.execute_keyframe({S: PoseAction(target, q, False)}).failure is None
    assert t.in_sensor() and env.scene.grasping(S, t.cube)
    assert t.unmet() == "not_handed_over"


@pytest.mark.integration
def test_cube_held_by_both_hands_is_not_handed_over(env_factory):
    env = env_factory("hand_over_item", 1, "right")
    t = env.task
    _hand_over_until(env, lambda ph: t.acting_arm in ph and not ph[t.acting_arm].gripper_open)  # the acting close
    assert env.scene.grasping(t.acting_arm, t.cube) and env.scene.grasping(t.stabilizing_arm, t.cube)
    assert env.scene.holding(t.acting_arm) is None and env.scene.holding(t.stabilizing_arm) is None  # friction
    assert t.unmet() == "not_handed_over"


@pytest.mark.parametrize("arm", ["left", "right"])
def test_hand_over_layout_moves_with_the_task_root(arm):
    """Official ``relative_to=self.workspace``: the cube's start, the acting arm's start and grasp
    points and the success sensor are fixed offsets from the task root (numbers in the official
    task frame, x towards the left arm = world +y), so the whole layout moves with it; the
    stabilizing waypoints are the cube's (0.13 above, 0.013 below its centre, then 0.25 above)."""
    v = HandOverItem.sample_variation(3, arm)
    d = np.array([0.05, -0.03, 0.0])
    moved = Variation(**{**v.to_dict(), "position": (v.position[0] + d[0], v.position[1] + d[1])})
    assert np.allclose(HandOverItem.root(moved) - HandOverItem.root(v), d)
    before, after = HandOverItem.points(v), HandOverItem.points(moved)
    assert set(before) == {"start", "grasp", "sensor"}
    assert all(np.allclose(after[k] - before[k], d) for k in before)
    assert all(a1 == a0 and np.allclose(p1 - p0, d) for (a0, p0, _), (a1, p1, _) in
               zip(HandOverItem.reach_targets(v), HandOverItem.reach_targets(moved)))
    root, cube = HandOverItem.root(v), np.array([*v.position, 0.0])
    x_cube, x_start, x_grasp = {"right": (0.14002, 0.0, 0.169), "left": (-0.08002, 0.05, -0.11)}[arm]
    towards_acting = np.array([0.0, 1.0 if arm == "left" else -1.0, 0.0])
    back = TIP_OFFSET * towards_acting       # our grasp frame: the official tip less TIP_OFFSET along the approach
    assert 0.005 < TIP_OFFSET < 0.01
    assert np.allclose(cube[:2] - root[:2], official_to_world(x_cube, 0.0))
    assert np.allclose(before["start"], root + [*official_to_world(x_start, 0.0), 0.2716] + back)
    assert np.allclose(before["grasp"], root + [*official_to_world(x_grasp, 0.0), 0.2716] + back)
    assert np.allclose(before["sensor"], root + [*official_to_world(x_start, 0.0), 0.2916])
    # the acting arm starts on its own side of the cube and grasps just past its centre
    assert 0.12 < np.dot(before["start"] - back - cube, towards_acting) < 0.15
    assert -0.035 < np.dot(before["grasp"] - back - cube, towards_acting) < -0.025
    S = "right" if arm == "left" else "left"
    stab = [p - cube for a, p, _ in HandOverItem.reach_targets(v) if a == S]
    assert np.allclose([d[2] for d in stab], np.array([0.13 + TIP_OFFSET, -0.013 + TIP_OFFSET, 0.25]) + ho.CUBE / 2)
    assert np.allclose(stab[2][:2] + TIP_OFFSET * towards_acting[:2], 0.0)     # the lifted tip: straight up


@pytest.mark.integration
@pytest.mark.parametrize("arm", ["left", "right"])
def test_hand_over_stabilizer_lifts_straight_up_and_turns_horizontal(env_factory, arm):
    env = env_factory("hand_over_item", 2, arm)
    t, S, A = env.task, env.task.stabilizing_arm, arm
    c0, _ = env.scene.sim.get_pose(t.cube)
    rest = _hand_over_until(env, lambda ph: S in ph and not ph[S].gripper_open and
                     abs(ph[S].position[2] - (c0[2] + ho.LIFT)) < 1e-9 and
                     abs(Rotation.from_quat(ph[S].quaternion).as_matrix()[2, 2]) < 0.1)
    p, q = env.scene.grasp_pose(S)
    R = Rotation.from_quat(q).as_matrix()
    tip = p + TIP_OFFSET * R[:, 2]                  # where the official tip is
    assert np.linalg.norm(tip[:2] - c0[:2]) < 0.005 and abs(tip[2] - (c0[2] + ho.LIFT)) < 0.005   # straight up
    towards_acting = np.asarray(BASES[A]) - np.asarray(BASES[S])
    towards_acting /= np.linalg.norm(towards_acting)
    assert R[:, 2] @ towards_acting > 0.99          # the approach axis points at the acting arm
    assert abs(R[2, 1]) > 0.99                       # the fingers close vertically
    c, _ = env.scene.sim.get_pose(t.cube)
    assert np.linalg.norm(c[:2] - c0[:2]) < 0.03 and c[2] > c0[2] + 0.2 and env.scene.grasping(S, t.cube)
    for phase in rest:                              # the acting arm's
        assert env.executor.execute_keyframe({a: phase.get(a) for a in ("left", "right")}).failure is None
    assert t.unmet() is None and t.in_sensor()
    assert np.linalg.norm(env.scene.sim.get_pose(t.cube)[0][:2] - t.points(t.v)["sensor"][:2]) < ho.SENSOR_R + ho.CUBE / 2


# ============================================================================ 3. friction grasps
def _pull_bottom_drawer(env: BimanualEnv, finger_force: float | None) -> tuple[bool, bool]:
    """The acting arm's official open_drawer motion on the bottom handle (pre-grasp, grasp, close,
    pull); ``finger_force`` set before closing. Returns (grasping after the close, after the pull)."""
    t, A, cab = env.task, env.task.acting_arm, env.task.cab
    n, h = cab.front_normal, cab.handle("bottom")
    qh = t.best_quat(A, h, cab.handle_quats())
    ex = env.executor
    assert ex.execute_keyframe({A: t.pose(h + n * PRE_GRASP, qh, True, collide=True)}).failure is None
    assert ex.execute_keyframe({A: t.pose(h, qh, True)}).failure is None
    if finger_force is not None:
        env.scene.finger_force = finger_force
    assert ex.execute_keyframe({A: t.pose(h, qh, False)}).failure is None
    closed = env.scene.grasping(A, cab.body, 0)
    assert ex.execute_keyframe({A: t.pose(h + n * PULL * cab.g.scale, qh, False)}).failure is None
    return closed, env.scene.grasping(A, cab.body, 0)


@pytest.mark.integration
def test_friction_grasp_holds_the_handle_through_a_pull(env_factory):
    env = env_factory("open_drawer", 0, "left")
    A, cab = env.task.acting_arm, env.task.cab
    assert not env.scene.attachable          # open_drawer attaches nothing (official)
    closed, after = _pull_bottom_drawer(env, None)
    assert closed and after, "the fingers lost the handle during the pull"
    assert env.scene.holding(A) is None, "the handle was attached: officially it is held by friction"
    assert cab.opening("bottom") > 0.8 * PULL * cab.g.scale
    assert min(env.scene.finger_positions(A)) > 0.002      # the fingers stopped on the bar, not closed


@pytest.mark.integration
def test_friction_grasp_slips_when_the_fingers_squeeze_too_weakly(env_factory):
    env = env_factory("open_drawer", 0, "left")
    cab = env.task.cab
    closed, after = _pull_bottom_drawer(env, 0.5)          # 0.5 N per finger instead of 40 N
    assert closed, "the weak fingers did not even close on the handle"
    assert not after, "a 0.5 N grasp held the handle through the pull"
    assert cab.opening("bottom") < 0.02
    assert env.task.unmet() == "drawer_not_open"


# the official attach sensor: a registered body reaching into the box between the fingers is
# attached when the gripper is commanded closed, before the fingers move, touched or not
@pytest.mark.parametrize("sim", SIMS)
@pytest.mark.parametrize("offset,attached", [
    ((0.0, 0.0, -0.015), True),       # between the open fingers, touching neither
    ((0.0, 0.02, -0.025), True),      # off-centre along the closing direction, deeper in
    ((0.0, 0.0, 0.030), False),       # 3 cm beyond the grasp point: past the fingertips
    ((0.035, 0.0, -0.015), False),    # beside the finger pads (the box is 2 cm across them)
    ((0.0, 0.0, -0.052), False),      # back at the palm, 3 mm behind the box
])
def test_closing_attaches_a_registered_body_inside_the_attach_box(sim, offset, attached):
    scene = BimanualScene(cameras=(), backend=sim)
    try:
        arm, other = "left", "right"
        p, q = scene.grasp_pose(arm)
        R = Rotation.from_quat(q)
        block = scene.sim.load_urdf(block_urdf((0.02,) * 3, name="probe", mass=0.05), p + R.apply(offset), q)
        scene.attachable.add((block, -1))
        a = scene.arms[arm].body
        if attached:                                # attached although nothing touches it
            assert not any(c.link_a > 0 for c in scene.sim.closest(a, block, 0.002)), "the block touches the hand"
        # the box is where the official sensor is: 2 x 10 cm, 4.5 cm deep, between the fingers
        assert np.allclose(np.multiply(ATTACH_HALF_EXTENTS, 2), (0.02, 0.10, 0.045))
        c, qb = scene.attach_box(arm)
        assert np.allclose(c, p + R.apply(ATTACH_CENTRE)) and np.allclose(qb, q)
        fingers = scene.finger_positions(arm)
        scene.set_gripper(other, 0.0)               # the other gripper is nowhere near it
        assert scene.holding(other) is None
        scene.set_gripper(arm, 0.0)
        assert scene.holding(arm) == ((block, -1) if attached else None)
        assert np.allclose(scene.finger_positions(arm), fingers)    # decided before the fingers moved
        rel0 = R.inv().apply(scene.sim.get_pose(block)[0] - p)
        for _ in range(10):
            scene.step_control()
        p1, q1 = scene.grasp_pose(arm)
        rel1 = Rotation.from_quat(q1).inv().apply(scene.sim.get_pose(block)[0] - p1)
        if attached:                                 # it stays where it was in the hand
            assert np.linalg.norm(rel1 - rel0) < 0.003 and scene.holding(arm) == (block, -1)
        else:                                        # closed, nothing is attached later, even inside the box
            assert scene.holding(arm) is None
            scene.sim.set_pose(block, p1 + Rotation.from_quat(q1).apply(ATTACH_CENTRE), q1)
            scene.step_control()
            assert scene.holding(arm) is None
        scene.set_gripper(arm, 1.0)
        assert scene.holding(arm) is None
    finally:
        scene.close()


@pytest.mark.integration
def test_the_lid_and_the_item_are_attached_by_the_attach_box(env_factory):
    """In the tasks: the acting gripper closing on the jar's lid attaches it, the item in Put
    Item in Drawer too (officially registered graspable); the hand-over cube never is."""
    for task, body in (("open_jar", "lid"), ("put_item_in_drawer", "item")):
        env = env_factory(task, 0, "left")
        held = []
        assert run_expert(env, on_step=lambda scene, _: held.append(scene.holding(env.task.acting_arm))) == "success"
        assert (getattr(env.task, body), -1) in held
    env = env_factory("hand_over_item", 0, "left")
    held = []
    assert run_expert(env, on_step=lambda scene, _: held.append((scene.holding("left"), scene.holding("right")))) == "success"
    assert set(held) == {(None, None)} and not env.scene.attachable


# ============================================================================ 4. the expert's order
@pytest.mark.integration
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_runs_one_arm_at_a_time_stabilizing_first(env_factory, task):
    """Official order: all the stabilizing arm's waypoints, then the acting arm's (Hand Over Item's
    official code then opens the stabilizer). No phase moves both arms, and the acting arm does not
    move while the stabilizing arm's waypoints run."""
    env = env_factory(task, 0, "left")
    t = env.task
    A, S = t.acting_arm, t.stabilizing_arm
    movers: list[str] = []
    expert = t.expert

    def recording_expert():
        for phase in expert():
            arms = [a for a, x in phase.items() if x is not None]
            assert len(arms) == 1, f"a phase moves {arms}"
            movers.append(arms[0])
            yield phase

    t.expert = recording_expert
    q = {a: [] for a in (A, S)}
    phase_of: list[int] = []

    def on_step(scene, _):
        for a in (A, S):
            q[a].append(scene.arm_q(a))
        phase_of.append(len(movers) - 1)

    q0 = env.scene.arm_q(A)
    assert run_expert(env, on_step=on_step) == "success"
    first_acting = movers.index(A)
    assert first_acting > 0 and set(movers[:first_acting]) == {S}
    after = movers[first_acting:]
    if task == "hand_over_item":
        assert after[-1] == A and after.count(S) == 1       # the release (official: the code opens it)
    else:
        assert set(after) == {A}
    qa = np.array(q[A])
    during_stab = np.array([movers[i] == S for i in phase_of])
    stab_before = during_stab & (np.array(phase_of) < first_acting)
    assert stab_before.sum() > 20
    assert np.abs(qa[stab_before] - q0).max() < 1e-3, "the acting arm moved during the stabilizing arm's waypoints"
    assert np.abs(qa[~during_stab] - q0).max() > 0.1, "the acting arm never moved"


@pytest.mark.integration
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

    assert run_expert(env, on_step=rec) == "success"
    q, dq = np.array(qs), np.array(dqs)
    from tasks.scene import CONTROL_HZ
    np.testing.assert_allclose(dq[1:], np.diff(q, axis=0) * CONTROL_HZ, atol=1e-6)
    moving = np.abs(dq).max(axis=1) > 0.1
    kf = keyframes(np.ones(len(q)), dq, ACTING_BUFFER)
    assert not any(moving[k - 1] and moving[k] and moving[min(k + 1, len(q) - 1)] for k in kf[:-1])


# ============================================================================ 4b. episode ends
FAR = np.array([0.64, -0.52, 0.05])            # inside ACTION_BOUNDS, ~1.23 m from the left base


def test_unreachable_target_ends_the_episode_as_ik_failed(env_factory):
    env = env_factory("open_drawer", 0, "left")
    lo, hi = ACTION_BOUNDS
    assert np.all(FAR > lo) and np.all(FAR < hi)
    assert np.linalg.norm(FAR - np.asarray(BASES["left"])) > 1.2      # the Panda reaches ~0.86 m
    q0, t0 = env.scene.arm_q("left"), env.scene.timestep
    _, quat = env.scene.grasp_pose("left")
    _, reward, terminated, truncated, info = env.step({"left": PoseAction(FAR, quat, True), "right": None})
    assert (reward, terminated, truncated) == (0.0, True, False)
    assert info == {"success": False, "failure": "ik_failed"} and env.failure == "ik_failed"
    assert np.allclose(env.scene.arm_q("left"), q0, atol=1e-4) and env.scene.timestep == t0   # nothing moved


@pytest.mark.parametrize("position,quat", [
    ((0.2, 0.2, 1.2), (0, 0, 0, 1)),                       # above the box (z from the table to 1 m over it)
    ((0.2, 0.2, -0.05), (0, 0, 0, 1)),                     # under the table plane
    ((1.3, 0.0, 0.3), (0, 0, 0, 1)),                       # beyond the workspace + 0.2 m in x
    ((0.7, 0.0, 0.3), (0, 0, 0, 1)),                       # on the table, 4.5 cm beyond the box in x
    ((0.0, -0.56, 0.3), (0, 0, 0, 1)),                     # 3.5 cm beyond the box in y (over the right base)
    ((0.2, 0.2, 0.3), (0, 0, 0, 2.0)),                     # a non-unit quaternion
    ((0.2, np.nan, 0.3), (0, 0, 0, 1)),                    # not finite
])
def test_out_of_bounds_or_malformed_target_is_an_invalid_action(env_factory, position, quat):
    env = env_factory("open_drawer", 0, "left")
    _, reward, terminated, truncated, info = env.step(
        {"right": PoseAction(np.array(position, float), np.array(quat, float), True), "left": None})
    assert terminated and not truncated and reward == 0.0
    assert info["failure"] == "invalid_action" and env.failure == "invalid_action"
    assert env.scene.timestep == 0
    assert set(MOTION_FAILURES) == {"invalid_action", "ik_failed", "plan_failed"}


@pytest.mark.integration
def test_a_runner_episode_records_the_motion_failure(env_factory):
    """Through ``Runner.run_episode`` (a planned motion this time): the failure cause of an episode
    ended by an unreachable target is ``ik_failed``, after one keyframe action."""
    from methods.runner import Runner

    class Reacher(Runner):
        name = "test_reacher"

        def act(self, obs):
            return {"left": PoseAction(FAR, obs.arms["left"].gripper_pose[3:], True, collide=True), "right": None}

    env = env_factory("open_drawer", 0, "left")
    res = Reacher().run_episode(env, seed=0)
    assert res.failure == "ik_failed" and res.success is False and res.keyframes == 1


@pytest.mark.integration
def test_keyframe_budget_truncates_after_25_actions(env_factory):
    """Official rollout: 25 keyframe actions in all (both arms together), then the episode ends as
    a failure with the task's first unmet condition."""
    env = env_factory("open_drawer", 0, "left")
    assert env.max_keyframes == 25
    for i in range(25):
        arm = ("right", "left")[i % 2]            # alternating, as the keyframe runners do
        p, q = env.scene.grasp_pose(arm)
        _, _, terminated, truncated, info = env.step({arm: PoseAction(p, q, True), ("left" if arm == "right" else "right"): None})
        assert not terminated
        assert truncated is (i == 24), i
    assert env.keyframe_steps == 25 and info == {"success": False, "failure": "drawer_not_open"}


@pytest.mark.integration
def test_keyframe_episode_runs_its_25_actions_past_the_control_step_cap(env_factory, monkeypatch):
    """The official rollout ends a keyframe episode after its 25 actions only, however many
    control steps their motions take; ``max_control_steps`` is the episode length of joint-space
    policies (one action a control step) and truncates those alone."""
    monkeypatch.setattr(OpenDrawer, "max_control_steps", 30)
    env = env_factory("open_drawer", 0, "left")
    for i in range(25):
        arm, other = ("right", "left")[i % 2], ("left", "right")[i % 2]
        p, q = env.scene.grasp_pose(arm)
        p = p + [0.0, 0.0, 0.03 if i % 4 < 2 else -0.03]        # a short move up or down
        _, _, terminated, truncated, info = env.step({arm: PoseAction(p, q, True), other: None})
        assert not terminated and truncated is (i == 24), (i, env.scene.timestep)
    assert env.keyframe_steps == 25 and env.scene.timestep > 4 * 30
    env.reset()
    q = {a: env.scene.arm_q(a) for a in ("left", "right")}
    for i in range(30):
        _, _, terminated, truncated, _ = env.step({a: JointAction(q[a], 1.0) for a in q})
        assert not terminated and truncated is (i == 29), i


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


@pytest.fixture(params=RENDER_SIMS)
def scene128(request):
    s = BimanualScene(cameras=CAMERA_NAMES, image_size=128, backend=request.param)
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


@pytest.mark.parametrize("sim", RENDER_SIMS)
def test_front_camera_depth_back_projects_onto_the_table_plane(sim):
    # Every pixel that sees the table top (the plane z = 0) must back-project to z = 0 exactly
    # (up to float32 depth). This pins the principal point: half a pixel off lifts the points by
    # ~8 mm at 64x64 (measured: mean 7.8 mm, max 10.7 mm; with cx = W/2, cy = H/2 - 1: < 0.1 mm).
    s = BimanualScene(cameras=("front",), image_size=64, backend=sim)
    try:
        cam = s.render("front")
        rows, cols = np.nonzero(cam.seg == s.table)
        assert len(rows) > 500
        z = _back_project(cam, rows, cols)[:, 2]
        assert np.abs(z).max() < 1e-3
    finally:
        s.close()


# ============================================================================ 7. Gymnasium API
@pytest.mark.parametrize("sim", RENDER_SIMS)
def test_make_reset_step_api(sim):
    env = tasks.make("open_drawer", seed=3, acting_arm="right", image_size=64, sim=sim)
    try:
        obs, info = env.reset()
        assert isinstance(obs, Observation) and isinstance(info, dict)
        assert info["goal"] == OpenDrawer.goal_for("right") == env.privileged().goal
        assert info["goal"] == "hold the drawer with left hand and open the bottom drawer with right hand"
        assert info["variation"]["acting_arm"] == "right" and info["variation"]["seed"] == 3
        assert obs.timestep == 0
        assert set(obs.cameras) == set(CAMERA_NAMES)
        for cam in obs.cameras.values():
            assert cam.rgb.shape == (64, 64, 3) and cam.rgb.dtype == np.uint8
            assert cam.depth.shape == (64, 64) and cam.depth.dtype == np.float32
            assert cam.seg.shape == (64, 64) and cam.seg.dtype == np.int32
            assert cam.intrinsics.shape == (3, 3) and cam.extrinsics.shape == (4, 4)
        assert set(obs.arms) == {"left", "right"}
        priv = env.privileged()
        assert priv.object_ids == {"cabinet": env.task.cab.body} and priv.acting_arm == "right"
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
        assert terminated is False and truncated is False
        assert info2 == {"success": False, "failure": "drawer_not_open"}
        assert obs2.timestep > 0 and env.keyframe_steps == 1
        assert np.linalg.norm(obs2.arms["right"].gripper_pose[:3] - (p0 + [0, 0, 0.05])) < 0.01
        assert np.linalg.norm(obs2.arms["left"].gripper_pose[:3] - left0) < 0.01

        # a joint action is one control step
        t = obs2.timestep
        obs3, *_ = env.step({"left": JointAction(HOME, 1.0), "right": JointAction(obs2.arms["right"].joint_positions, 1.0)})
        assert obs3.timestep == t + 1

        # reset with the same seed reproduces the layout
        env.reset(seed=3)
        a = env.privileged().object_position
        env.reset(seed=3)
        assert np.array_equal(a, env.privileged().object_position)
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
    with pytest.raises(ValueError, match="spawn"):
        OpenDrawer.sample_variation(0, "left", spawn="tiny")


GOALS = {
    "open_jar": "grasp the jar with right hand and grasp the lid of the jar with left hand to unscrew it in an "
                "anti_clockwise direction until it is removed from the jar",
    "open_drawer": "hold the drawer with right hand and open the bottom drawer with left hand",
    "put_item_in_drawer": "open the top drawer with right hand and put the item in the top drawer with left hand",
    "hand_over_item": "grasp the block with right hand and hand it over to the left hand",
}


@pytest.mark.parametrize("task", TASK_NAMES)
def test_official_language_goals(task):
    """The official sentences (left acting, right stabilizing); the right-acting one swaps the arms."""
    cls = TASK_CLASSES[task]
    assert cls.goal_for("left") == GOALS[task]
    swapped = GOALS[task].replace("right", "@").replace("left", "right").replace("@", "left")
    assert cls.goal_for("right") == swapped


# ============================================================================ 8. variations
SEEDS = range(4)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_variation_scale_fas_and_appearance(task, monkeypatch):
    cls = TASK_CLASSES[task]
    assert SCALE_RANGE == (0.9, 1.01)              # official resize_object_of_interest
    v0 = cls.sample_variation(0, "left")           # with the real reach check
    assert v0 == cls.sample_variation(0, "left")   # determined by the seed
    # the rest is about the variation's fields: the reach check (slow IK, tested below) is stubbed
    monkeypatch.setattr(cls, "feasible", classmethod(lambda c, v: True))
    for seed in SEEDS:
        assert cls.sample_variation(seed, "left", nsv=True).scale == 1.0
        v = cls.sample_variation(seed, "left")
        if task == "hand_over_item":               # officially not resized
            assert v.scale == 1.0
        else:
            assert SCALE_RANGE[0] <= v.scale <= SCALE_RANGE[1]
        assert v.draws >= 1 and v.spawn == "official" and v.acting_arm == "left"
        assert cls.sample_variation(seed, "left", fas=True).acting_arm == "right"
        assert cls.sample_variation(seed, fas=True).acting_arm == "right"
        assert cls.sample_variation(seed).acting_arm in ("left", "right")
        assert v.appearance == cls.appearances[0]
    assert {cls.sample_variation(s).acting_arm for s in range(12)} == {"left", "right"}
    kw = {"colours": "fixed"} if cls.appearance_is_colour else {}     # Hand Over's appearances are colours
    picked = {cls.sample_variation(seed, "left", appearance="random", **kw).appearance for seed in range(12)}
    assert len(picked) > 1 and picked <= set(cls.appearances), "appearance='random' always picks the same one"
    for app in cls.appearances:
        assert cls.sample_variation(0, "left", appearance=app, **kw).appearance == app
    with pytest.raises(ValueError, match="unknown appearance"):
        cls.sample_variation(0, "left", appearance="plaid", **kw)


def _draws(cls, arm: str, n: int, area: float = 1.0, seed: int = 0) -> list[Variation]:
    """``n`` raw draws of the task's sampler (boundary and nearest-arm rule, no reach check)."""
    rng = np.random.default_rng(seed)
    out, reasons = [], {}
    for _ in range(10 * n):
        v = Variation(seed=0, acting_arm=arm, scale=float(rng.uniform(*SCALE_RANGE)) if cls.scaled else 1.0)
        why = cls._sample_layout(v, rng, area)          # None: accepted, else the reason it is redrawn
        if why is None:
            out.append(v)
            if len(out) == n:
                return out
        else:
            reasons[why] = reasons.get(why, 0) + 1
    raise AssertionError(f"{cls.name}: {len(out)} of {10 * n} draws accepted at area {area} (redrawn: {reasons})")


def _cabinet_footprint(v: Variation) -> np.ndarray:
    """The official footprint's corners (official task frame x +-0.19, y -0.19 .. +0.44, the drawers'
    travel included; here the chest's local x points out of its front), scaled, in the world."""
    cab = CabinetFrame(v)
    s = cab.g.scale
    return np.array([cab.to_world([x * s, y * s, 0.0])[:2] for x in (-0.19, 0.44) for y in (-0.19, 0.19)])


@pytest.mark.parametrize("task", ["open_drawer", "put_item_in_drawer"])
def test_cabinet_footprint_inside_its_boundary(task):
    """The footprint, turned by the sampled yaw, lies inside the boundary (the paper's 0.65 x 0.91 m)
    and the draws spread over most of what remains."""
    cls, area = TASK_CLASSES[task], 1.0
    lo = CABINET_BOUNDARY_CENTRE - np.asarray(PAPER_CABINET_AREA) * area / 2
    hi = CABINET_BOUNDARY_CENTRE + np.asarray(PAPER_CABINET_AREA) * area / 2
    roots = []
    for arm in ("left", "right"):
        for v in _draws(cls, arm, 150, area):
            c = _cabinet_footprint(v)
            assert np.all(c >= lo - 1e-9) and np.all(c <= hi + 1e-9), (v, c)
            roots.append(v.position)
    spread = np.ptp(np.array(roots), axis=0)
    # what the footprint leaves of the boundary: ~0.26 x 0.23 m before the yaw takes its share
    assert spread[0] > 0.15 and spread[1] > 0.12, spread


@pytest.mark.parametrize("task", ["open_drawer", "put_item_in_drawer", "open_jar", "hand_over_item"])
def test_reduced_spawn_is_a_smaller_area(task, monkeypatch):
    """``spawn: reduced`` (the earlier simplification, a named switch) gives layouts whose object
    centre (the cabinet's footprint centre) lies in a box REDUCED_AREA times the official boundary's
    size about the same centre."""
    cls = TASK_CLASSES[task]
    monkeypatch.setattr(cls, "feasible", classmethod(lambda c, v: True))
    cabinet = task in ("open_drawer", "put_item_in_drawer")
    mod = __import__(f"tasks.{'cabinet' if cabinet else task}", fromlist=["x"])
    size = np.asarray(mod.PAPER_CABINET_AREA if cabinet else mod.BOUNDARY_SIZE)
    centre = np.asarray(mod.CABINET_BOUNDARY_CENTRE if cabinet else mod.BOUNDARY_CENTRE)

    def object_centre(v):
        if not cabinet:
            return np.asarray(v.position)
        return np.asarray(v.position) + Rotation.from_euler("z", v.yaw).apply([*(mod.FOOTPRINT_OFFSET * v.scale), 0])[:2]

    for arm in ("left", "right"):
        red = [cls.sample_variation(s, arm, spawn="reduced") for s in range(30)]
        off = np.array([object_centre(cls.sample_variation(s, arm)) for s in range(30)])
        assert all(v.spawn == "reduced" for v in red)
        red_c = np.array([object_centre(v) for v in red])
        assert np.all(np.abs(red_c - centre) <= size * cls.reduced_area / 2 + 1e-9)
        assert np.prod(np.ptp(red_c, axis=0)) < 0.75 * np.prod(np.ptp(off, axis=0))


@pytest.mark.parametrize("task", ["open_drawer", "put_item_in_drawer"])
def test_cabinet_yaw_range_matches_the_role_rule(task):
    """Official base_rotation_bounds: in Open Drawer the arm the front faces acts, in Put Item in
    Drawer it stabilizes (opens the top drawer); a negative yaw turns the front towards the left
    arm (+y). Feasible layouts keep the rule."""
    cls = TASK_CLASSES[task]
    for arm in ("left", "right"):
        yaws = np.array([v.yaw for v in _draws(cls, arm, 100)])
        faces = arm if task == "open_drawer" else ("right" if arm == "left" else "left")
        if faces == "left":
            assert np.all((-MAX_ROTATION <= yaws) & (yaws <= 0))
        else:
            assert np.all((0 <= yaws) & (yaws <= MAX_ROTATION))
        assert np.ptp(yaws) > 0.8 * MAX_ROTATION
        for seed in SEEDS:
            v = cls.sample_variation(seed, arm)
            n = CabinetFrame(v).front_normal
            assert (n[1] >= 0) == (faces == "left"), (seed, arm, n)     # the front turned towards that arm
    assert MAX_ROTATION == pytest.approx(np.pi / 8)


@pytest.mark.parametrize("task,spawn", [
    ("open_jar", "official"), ("open_jar", "reduced"),
    pytest.param("hand_over_item", "official", marks=pytest.mark.slow),   # its reach checks: 10 s and more
    ("hand_over_item", "reduced")])
def test_object_inside_its_boundary_and_nearest_arm_rule(task, spawn):
    """Open Jar: the jar (its lid's radius) inside the official 0.433 x 0.485 m boundary, nearer the
    acting arm's base, any yaw. Hand Over Item: the 6 cm cube inside 0.43 x 0.48 m, nearer the
    stabilizing arm's base (it picks the cube up), yaw 0."""
    import tasks.hand_over_item as ho
    import tasks.open_jar as oj
    mod = oj if task == "open_jar" else ho
    cls = TASK_CLASSES[task]
    area = 1.0 if spawn == "official" else cls.reduced_area
    size, centre = np.asarray(mod.BOUNDARY_SIZE) * area, np.asarray(mod.BOUNDARY_CENTRE)
    assert sorted(mod.BOUNDARY_SIZE) == ([0.433, 0.485] if task == "open_jar" else [0.43, 0.48])
    for arm in ("left", "right"):
        near = arm if task == "open_jar" else ("right" if arm == "left" else "left")
        vs = _draws(cls, arm, 200, area)
        pos = np.array([v.position for v in vs])
        half = (np.array([JarGeometry(scale=round(v.scale, 4)).lid_r for v in vs]) if task == "open_jar"
                else np.full(len(vs), ho.CUBE / 2))
        assert np.all(np.abs(pos - centre) <= size / 2 - half[:, None] + 1e-9)
        d_near = np.linalg.norm(pos - np.asarray(BASES[near][:2]), axis=1)
        d_far = np.linalg.norm(pos - np.asarray(BASES["left" if near == "right" else "right"][:2]), axis=1)
        assert np.all(d_near < d_far)
        assert all(nearer_arm(p) == near for p in pos)
        # one half of the boundary (the nearer arm's), nearly all of it
        assert np.ptp(pos[:, 0]) > 0.8 * (size[0] - 2 * half.max())
        assert np.ptp(pos[:, 1]) > 0.4 * (size[1] - 2 * half.max())
        yaws = np.array([v.yaw for v in vs])
        if task == "open_jar":
            assert yaws.min() < -2.5 and yaws.max() > 2.5
        else:
            assert np.all(yaws == 0.0)
    if spawn == "official":
        for seed in SEEDS:                      # feasible layouts keep the rule
            for arm in ("left", "right"):
                near = arm if task == "open_jar" else ("right" if arm == "left" else "left")
                assert nearer_arm(cls.sample_variation(seed, arm).position) == near


# ---------------------------------------------------------------- the feasibility redraw
@pytest.mark.integration
def test_layout_outside_reach_is_redrawn(monkeypatch, env_factory):
    """A seed whose first layout puts an expert waypoint outside the arms' reach: the sampler draws
    again (official: a waypoint with no path is a retry cause), counts the draws, and the layout it
    keeps is reachable and solvable by the expert."""
    cls = OpenDrawer
    tried: list[tuple[Variation, bool]] = []
    feasible = cls.feasible

    def recording(v):
        ok = feasible(v)
        tried.append((Variation(**v.to_dict()), ok))
        return ok

    monkeypatch.setattr(cls, "feasible", recording)
    seed, arm = next((s, a) for s in range(40) for a in ("left", "right") if cls.sample_variation(s, a).draws > 1)
    tried.clear()
    v = cls.sample_variation(seed, arm)
    assert v.draws == len(tried) > 1 and tried[-1][1] and not any(ok for _, ok in tried[:-1])
    assert v.extra["redrawn"] == {"reach": v.draws - 1}          # the reasons, counted
    first = tried[0][0]
    assert first.draws == 1 and (first.position, first.yaw) != (v.position, v.yaw)
    failing = [(a, p) for a, p, qs in cls.reach_targets(first) if reach(a, p, qs)[0] is None]
    assert failing, "the first draw was refused although every reach target is reachable"
    assert all(reach(a, p, qs)[0] is not None for a, p, qs in cls.reach_targets(v))
    monkeypatch.undo()
    env = env_factory("open_drawer", seed, arm)
    assert env.task.v.draws == v.draws
    assert run_expert(env) == "success"


def test_redraw_limit_is_counted(monkeypatch):
    calls = []
    monkeypatch.setattr(OpenJar, "feasible", classmethod(lambda cls, v: calls.append(v.draws) or False))
    with pytest.raises(PlacementError, match="no feasible layout"):
        OpenJar.sample_variation(0, "left")
    assert MAX_PLACEMENT_DRAWS == 100
    assert 0 < len(calls) <= MAX_PLACEMENT_DRAWS and max(calls) <= MAX_PLACEMENT_DRAWS
    assert calls == sorted(calls) and len(set(calls)) == len(calls)


def test_episode_arm_protocol():
    """Official: episodes below floor(N / 2) left-acting (the dataset generator's
    ``int(episodes_per_task / 2)``; evaluation's ``ep_number < 12`` of 25)."""
    assert [episode_arm(i, 25) for i in range(25)] == ["left"] * 12 + ["right"] * 13
    assert [episode_arm(i, 10) for i in range(10)] == ["left"] * 5 + ["right"] * 5
    assert [episode_arm(i, 4) for i in range(4)] == ["left", "left", "right", "right"]
    assert [episode_arm(i, 3) for i in range(3)] == ["left", "right", "right"]
    assert {episode_arm(i, 4, fas=True) for i in range(4)} == {"right"}


def test_test_split_of_25_evaluates_12_left_then_13_right():
    """Through ``harness.evaluation.evaluate`` (the episodes either side of the switch, as a shard of the 25
    runs them): episode 11 is the last left-acting one, 12 the first right-acting one."""
    from harness.evaluation.evaluate import evaluate
    from methods.runner import get_runner
    res = evaluate(get_runner("noop")(), "hand_over_item", 25, "test", cameras=("front",), image_size=16,
                   progress=False, episode_range=(11, 13))
    assert [e["acting_arm"] for e in res["per_episode"]] == ["left", "right"]
    assert [e["seed"] for e in res["per_episode"]] == [8_800_011, 8_800_012]


def test_cameras_render_when_read_and_refuse_a_stale_read():
    """An observation's cameras render on first read (an open-loop policy's steps in between
    render nothing), give the same pictures as an eager render, and a camera first read after the
    simulation stepped on raises instead of showing a later state."""
    from tasks.env import BimanualEnv
    from tasks.types import LazyCameras, StaleObservation
    env = BimanualEnv("open_drawer", seed=3, cameras=("front", "left_wrist"), image_size=32)
    try:
        obs, _ = env.reset()
        assert isinstance(obs.cameras, LazyCameras) and obs.cameras.rendered() == ()
        eager = env.scene.render("front")
        assert np.array_equal(obs.cameras["front"].rgb, eager.rgb)
        assert np.array_equal(obs.cameras["front"].depth, eager.depth)
        assert obs.cameras.rendered() == ("front",) and set(obs.cameras) == {"front", "left_wrist"}
        later = env.observe()
        kept = later.rendered()                    # what a recorder keeps: every camera, now
        fresh = env.observe()
        env.scene.step_control()
        assert obs.cameras["front"] is obs.cameras["front"]       # read before: still there
        with pytest.raises(StaleObservation, match="left_wrist"):
            fresh.cameras["left_wrist"]
        assert kept.cameras["left_wrist"].rgb.shape == (32, 32, 3) and isinstance(kept.cameras, dict)
    finally:
        env.close()
