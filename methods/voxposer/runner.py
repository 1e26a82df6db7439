"""VoxPoser as a Runner: ``voxposer`` (training-free; its 10- and 100-demo results are one run).

At an episode's start (``reset``) the perception stage detects the task's entities
(:class:`methods.voxposer.perceive.PerceivedScene`, the configured detector on every selected
camera), the role rule (:func:`methods.perception.roles.assign_roles`) picks the acting arm from
the detection, and the language-model program (:mod:`methods.voxposer.lmp`) turns the task into
phases of per-arm sub-goals. Each phase is planned when the previous one has been carried out,
from the grippers' poses then: a sub-goal that plans composes VoxPoser's four value maps on a
``map_size``^3 grid (:func:`methods.voxposer.valuemap.compose_value_maps`: affordance at the
target, avoidance from the named entities' points) and descends them greedily from the gripper
(:func:`methods.voxposer.valuemap.plan_waypoints`); others are one straight move. ``act`` hands
out the waypoints one keyframe step at a time as ``PoseAction``s (the programs move one arm at a
time, the stabilizing arm first), within the episode's keyframe budget (official: 25 actions,
both arms together). A straight move the arm could not follow (checked on its own kinematic
model: IK along the line, joint jumps, the elbow against the table top) is sent with
``collide=True``, i.e. through the executor's joint-space planner, as the experts' first
approaches are; an intermediate waypoint the arm cannot reach in its orientation is skipped.
Targets that depend on earlier phases are computed from the scene perceived again when their
phase starts.
"""
from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from methods.runner import Runner, register
from methods.voxposer.config import VoxPoserConfig
from methods.voxposer.chat_lmp import LMPRuntimeError
from methods.voxposer.lmp import SubGoal, make_lmp
from methods.voxposer.valuemap import Waypoint, compose_value_maps, plan_waypoints

__all__ = ["VoxPoserRunner", "ENTITY_QUERIES", "MAX_JOINT_STEP"]

#: the largest joint change (rad) per control step of a straight line the arm can follow
#: (straight lines measured 0.03-0.08, a 140-degree twist 0.32; lines that flip the wrist jump by 1.2-3.9)
MAX_JOINT_STEP = 0.4
#: the closest an arm link may come to the table top (z = 0) along a straight line (m)
TABLE_CLEARANCE = 0.005


#: entity name in a sub-goal's ``avoid`` -> (text query, body name for the sim stand-ins)
ENTITY_QUERIES = {"cabinet": ("drawer frame", "cabinet"), "jar": ("jar", "jar"), "lid": ("lid", "lid"),
                  "cube": ("cube", "block"), "item": ("item", "item")}

@register
class VoxPoserRunner(Runner):
    """VoxPoser with scripted language-model programs over perceived value maps."""
    name = "voxposer"
    label = "VoxPoser"
    config_cls = VoxPoserConfig
    policies: ClassVar[tuple[str, ...]] = ()
    #: 2: the official tasks (arms facing each other, one after the other, the new roles), the
    #: 25-keyframe budget, no ground truth (detections through the stand-in channel only)
    version: ClassVar[int] = 3     # 3: the Hand Over program grasps at the fingertips' points

    def __init__(self, config=None, profile: str = "smoke"):
        super().__init__(config, profile)
        c = self.config
        chat = {}
        if c.lmp == "openai":
            chat = dict(base_url=c.lmp_base_url, model=c.lmp_model, api_key_env=c.lmp_api_key_env, cache_dir=c.lmp_cache,
                        time_s=float(c.lmp_time_limit_s), memory_mb=float(c.lmp_memory_mb))
        self.lmp = make_lmp(c.lmp, c.lmp_path, **chat)
        self.trace: list[dict] = []

    def tags(self) -> dict:
        """The detector and the programs' source, and the stand-ins among them (a simulator
        detector; the scripted programs in place of GPT-4)."""
        from methods.perception.detection import LEARNED_NAMES, is_simulator_stand_in
        c = self.config
        stand_ins = {}
        if is_simulator_stand_in(c.detector):
            stand_ins["detector"] = c.detector
        if self.lmp.name == "scripted":
            stand_ins["lmp"] = "scripted"
        out = {"detector": c.detector, "lmp": self.lmp.name, "lmp_source": self.lmp.source, "map_size": c.map_size,
               "stand_ins": stand_ins}
        if c.detector in LEARNED_NAMES:
            from methods.perception.learned import training_tags
            out["detector_training"] = training_tags(c.detector_config)
        if self.lmp.name == "openai":
            from urllib.parse import urlsplit
            out["lmp_model"] = self.lmp.endpoint.model
            out["lmp_endpoint"] = urlsplit(self.lmp.endpoint.base_url).netloc   # host:port, no path or key
        return out

    # ------------------------------------------------------------------ episode
    def reset(self, env, obs, info, acting: str | None = None) -> None:
        """Perceives the scene, chooses the roles (``acting``: keeps those) and writes the program."""
        import torch

        from methods.perception import bounds_for, make_detector
        from methods.perception.roles import found_roles
        from methods.perception.detection import TASK_QUERY
        torch.set_num_threads(1)
        cfg = self.config
        self.task = env.task_name
        self.stand_in = env.stand_in
        det = make_detector(cfg.detector, stand_in=env.stand_in, **cfg.detector_config).detect(obs, TASK_QUERY[self.task])
        self.pending: dict[str, list[Waypoint]] = {"left": [], "right": []}
        self.phases: list = []
        self.trace = []
        found = found_roles(self.task, det)
        if found is None:            # no object, or no pose to choose the roles from: nothing to plan
            self.policy_failure = "not_detected"
            self.acting = acting or "right"
            self.steps, self.budget = 0, 0
            self.trace = [{"event": "not_detected", "detector": det.detector, "points": int(det.n_points)}]
            return
        self.acting = acting or found
        self.scene = self._perceive(obs)
        self.bounds = bounds_for(1.0, centre=cfg.map_centre, x=cfg.map_extent)
        self.steps = 0
        self.budget = min(int(cfg.max_keyframes), int(env.max_keyframes))   # both arms together
        t0 = time.perf_counter()
        if self.lmp.name == "openai":
            self.lmp.bind(self.bounds, cfg.map_size)
            self.lmp.observe(self.scene, obs, start=True)
        try:
            self.phases = list(self.lmp.program(self.task, self.acting, self.scene, goal=env.goal_for(self.acting)))
        except LMPRuntimeError as e:
            self._lmp_failed(e)
        self.trace.insert(0, {"event": "program", "acting": self.acting, "phases": len(self.phases),
                              "s": time.perf_counter() - t0})

    def _lmp_failed(self, e: Exception) -> None:
        """A language model's program failed: the episode ends as ``lmp_error``."""
        self.policy_failure = "lmp_error"
        self.phases = []
        self.trace.append({"event": "lmp_error", "message": str(e)[:500]})

    def replaced(self, env, obs) -> None:
        """The object moved after the roles were chosen (official Open Jar evaluation): perceive and
        plan again on the new scene with the same roles."""
        self.reset(env, obs, {}, acting=self.acting)

    def _perceive(self, obs):
        """The scene perceived in ``obs``, once per observation (a composer query and the sub-goal
        it writes read the same one)."""
        from methods.voxposer.perceive import PerceivedScene
        cached = getattr(self, "_perceived", None)
        if cached is not None and cached[0] is obs:
            return cached[1]
        cfg = self.config
        scene = PerceivedScene(obs, cfg.detector, cfg.detector_config, cfg.cameras, stand_in=self.stand_in)
        self._perceived = (obs, scene)
        return scene

    def _obstacle_points(self, names, scene=None) -> np.ndarray:
        scene = scene or self.scene
        pts = [scene.detect(*ENTITY_QUERIES[n]).points for n in names]
        pts = [p for p in pts if len(p)]
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    @staticmethod
    def _pick_rotation(arm: str, target, rotations) -> np.ndarray:
        """Of equivalent grasp orientations, the first the arm's inverse kinematics reaches at
        ``target`` from its rest pose (the robot's own model, no scene knowledge), else the one it
        reaches best (the experts' choice)."""
        from tasks.robot import HOME, Kinematics
        cands = [np.asarray(q, float) for q in rotations]
        if len(cands) == 1:
            return cands[0]
        kin = Kinematics.shared(arm)
        scores = []
        for q in cands:
            _, ep, er = kin.ik(target, q, HOME)
            if ep < 3e-3 and er < 3e-2:
                return q
            scores.append(ep + 0.1 * er)
        return cands[int(np.argmin(scores))]

    def plan_subgoal(self, sg: SubGoal, obs) -> list[Waypoint]:
        """The waypoints of one sub-goal from the arm's current pose (see the module docstring)."""
        from scipy.spatial.transform import Rotation
        cfg = self.config
        arm = obs.arms[sg.arm]
        p0, q0 = np.asarray(arm.gripper_pose[:3], float), np.asarray(arm.gripper_pose[3:], float)
        open0 = float(arm.gripper_open) >= 0.5
        now = None
        if callable(sg.target) or (sg.plan and sg.avoid):
            now = self._perceive(obs)   # VoxPoser's composers detect() again at every sub-goal
        if sg.target is not None:
            target = np.asarray(sg.target(now) if callable(sg.target) else sg.target, float)
        else:
            target = p0 + np.asarray(sg.offset, float)
        if sg.turn is not None:
            rot = (Rotation.from_euler("z", float(sg.turn)) * Rotation.from_quat(q0)).as_quat()
        elif sg.rotation is None:
            rot = q0
        else:
            r = np.asarray(sg.rotation, float)
            rot = r if r.ndim == 1 else self._pick_rotation(sg.arm, target, r)
        grip = open0 if sg.gripper_open is None else bool(sg.gripper_open)
        t0 = time.perf_counter()
        if sg.plan:
            maps = compose_value_maps(self.bounds, cfg.map_size, target, self._obstacle_points(sg.avoid, now),
                                      start_rotation=q0, target_rotation=rot, start_open=open0, target_open=grip,
                                      clear_radius=cfg.clear_radius, obstacle_dilation=cfg.obstacle_dilation,
                                      avoidance_dilation=cfg.avoidance_dilation, avoidance_sigma=cfg.avoidance_sigma)
            if sg.avoidance is not None:     # a language model's program wrote an avoidance map
                maps.avoidance = np.clip(maps.avoidance + np.asarray(sg.avoidance, np.float32), 0, 1)
            wps, path = plan_waypoints(maps, p0, exact_target=target, avoid_weight=cfg.avoid_weight,
                                       simplify_tol=cfg.simplify_tol, max_segment=cfg.max_segment,
                                       max_waypoints=cfg.max_waypoints)
            wps[-1].gripper_open = grip   # the exact target lies in the target's voxel
        else:
            wps, path = [Waypoint(target, rot, grip)], []
        self.trace.append({"event": "subgoal", "arm": sg.arm, "instruction": sg.instruction,
                           "waypoints": len(wps), "path_voxels": len(path), "s": time.perf_counter() - t0})
        return wps

    @staticmethod
    def reachable(arm: str, joints, w: Waypoint) -> bool:
        """Whether the arm's inverse kinematics reaches waypoint ``w`` (the executor's tolerances)."""
        from tasks.robot import POS_TOL, ROT_TOL, Kinematics
        _, ep, er = Kinematics.shared(arm).ik(np.asarray(w.position, float), np.asarray(w.quaternion, float),
                                              np.asarray(joints, float))
        return bool(ep <= POS_TOL and er <= ROT_TOL)

    @staticmethod
    def line_followable(arm: str, joints, pose, position, quaternion) -> bool:
        """Whether the arm can follow the straight Cartesian line from its gripper ``pose`` (7,)
        at ``joints`` to (``position``, ``quaternion``): the executor's straight-line motion
        (``tasks.executor.Executor.line``) replayed on the arm's own kinematic model, the same
        IK seeded step by step, held to the same tolerances; and no joint may jump more than
        MAX_JOINT_STEP in one control step (an IK solution that flips the wrist mid-line: the
        executor accepts it, but the arm's motors cannot follow it and the arm ends up elsewhere),
        nor any of the arm's links (elbow, forearm) come within TABLE_CLEARANCE of the table top (z = 0: a line that
        keeps a low elbow on the way down to a side grasp; the executor's straight lines do not
        check collisions)."""
        from scipy.spatial.transform import Rotation, Slerp

        from tasks.executor import ANGULAR_SPEED, LINE_TOL, LINEAR_SPEED
        from tasks.robot import POS_TOL, ROT_TOL, Kinematics
        from tasks.scene import CONTROL_HZ
        kin = Kinematics.shared(arm)
        p0, q0 = np.asarray(pose[:3], float), np.asarray(pose[3:], float)
        p1, q1 = np.asarray(position, float), np.asarray(quaternion, float)
        q1 = q1 / np.linalg.norm(q1)
        rots = Rotation.from_quat(np.stack([q0, q1]))
        ang = float((rots[0].inv() * rots[1]).magnitude())
        n = int(np.ceil(max(np.linalg.norm(p1 - p0) / (LINEAR_SPEED / CONTROL_HZ),
                            ang / (ANGULAR_SPEED / CONTROL_HZ), 1)))
        slerp = Slerp([0.0, 1.0], rots)
        q, dev, ep, er, jump, low = np.asarray(joints, float), 0.0, 0.0, 0.0, 0.0, np.inf
        for t in np.linspace(0.0, 1.0, n + 1)[1:]:
            q1, ep, er = kin.ik(p0 + (p1 - p0) * t, slerp([t]).as_quat()[0], q)
            dev, jump, q = max(dev, ep), max(jump, float(np.max(np.abs(q1 - q)))), q1
            low = min(low, Kinematics.shared(arm).table_distance(q))
        return bool(dev <= LINE_TOL and ep <= POS_TOL and er <= ROT_TOL and jump <= MAX_JOINT_STEP
                    and low >= TABLE_CLEARANCE)

    def act(self, obs):
        from tasks.types import PoseAction
        if self.steps >= self.budget:
            return None
        while not any(self.pending.values()):
            if not self.phases:
                return None
            phase = self.phases.pop(0)
            if callable(phase):          # a composer query (lmp: openai), written from the scene now
                self.lmp.observe(self._perceive(obs), obs)
                try:
                    self.phases[:0] = phase(None)
                except LMPRuntimeError as e:
                    self._lmp_failed(e)
                    return None
                continue
            for sg in phase:
                self.pending[sg.arm] = self.plan_subgoal(sg, obs)
        action: dict = {}
        for a in ("left", "right"):
            st = obs.arms[a]
            # an intermediate waypoint the arm cannot reach in its orientation (the rotation map
            # holds the target's rotation all along the path, which the arm may not take near its
            # base) is skipped; the sub-goal's last waypoint never is
            while len(self.pending[a]) > 1 and not self.reachable(a, st.joint_positions, self.pending[a][0]):
                self.trace.append({"event": "skipped", "arm": a, "step": self.steps})
                self.pending[a].pop(0)
            if self.pending[a]:
                w = self.pending[a].pop(0)
                # a waypoint the arm cannot reach along a straight line (a large reorientation on
                # the way, e.g. from the rest pose to a side grasp) asks for collision checking:
                # the executor tries the line first for every action, then plans with OMPL, and
                # with collide=True that plan goes around the scene rather than through it
                straight = self.line_followable(a, st.joint_positions, st.gripper_pose, w.position, w.quaternion)
                if not straight:
                    self.trace.append({"event": "joint_space", "arm": a, "step": self.steps})
                action[a] = PoseAction(position=np.asarray(w.position, float), quaternion=np.asarray(w.quaternion, float),
                                       gripper_open=bool(w.gripper_open), collide=not straight)
            else:
                action[a] = None
        self.steps += 1
        return action
