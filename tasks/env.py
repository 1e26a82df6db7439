"""Gymnasium environment over one task, and the scripted expert's episode loop.

``tasks.make("open_drawer", seed=3, acting_arm="left", nsv=True)`` returns a ``BimanualEnv``.
An action is a dict ``{"left": PoseAction | JointAction | None, "right": ...}``: pose actions run
a whole keyframe motion (then the gripper), joint actions one control step.

Episode end (the official rollout, ``peract/helpers/custom_rlbench_env_two_robots.py``):
``terminated`` on success (checked after every control step of a motion) and on a failed motion
(``info["failure"]`` is ``ik_failed``, ``plan_failed`` or ``invalid_action``: the episode is a
failure); ``truncated`` after ``max_keyframes`` keyframe actions in all (official: 25, one arm's
action each, alternating stabilizing and acting), however many control steps their motions take
(the official rollout has no other limit); a joint-space policy, which acts every control step and
has no keyframe count, is truncated after the task's ``max_control_steps`` control steps instead.
``info["failure"]`` is otherwise the task's first unmet success condition (``Task.unmet``), or
``"success"``.

Re-placement after the roles (official Open Jar evaluation: building the language goal reruns
``init_episode``, which samples the jar's pose again after the acting arm was chosen): with
``replace_after_roles=True`` a task whose ``replaces_after_roles`` leaves ``reset`` with
``pending_replacement`` set; the caller chooses the roles on that first observation, then calls
``replace_after_roles()``, which moves the object to the task's next feasible re-placement, lets it
settle and returns the observation the episode starts from. Until then ``step`` refuses to run.
The demos never re-place (the default is False; ``harness.evaluation.evaluate`` turns it on).

Evaluation diagnostics (never in what a policy sees): ``waypoint_miss()`` measures, per role, how
near each arm's grasp point came to the expert's waypoints of the layout, at the end of every step.
``watch(fn, every)`` has the scene call ``fn(scene)`` after every N-th control step of an episode
(the evaluation's video recorder, harness/evaluation/video.py); an env never watched calls nothing.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from tasks.base import MAX_PLACEMENT_DRAWS, PlacementError, Task
from tasks.executor import Executor
from tasks.registry import get_task
from tasks.scene import CAMERA_NAMES, BimanualScene
from tasks.types import ARMS, JointAction, Observation, PoseAction, Privileged, StandIn


class BimanualEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, task: str, seed: int = 0, acting_arm: str | None = None, *, fas: bool = False,
                 nsv: bool = False, appearance: str | None = None, spawn: str = "official", cameras=CAMERA_NAMES,
                 image_size: int = 128, detailed_visuals: bool = False, sim: str = "pybullet",
                 colours: str = "official", replace_after_roles: bool = False):
        from tasks.sim import BACKENDS
        if sim not in BACKENDS:
            raise ValueError(f"unknown simulator {sim!r}; known: {', '.join(BACKENDS)}")
        self.sim = sim
        self.task_cls: type[Task] = get_task(task)
        self.task_name = task
        self.cfg = dict(acting_arm=acting_arm, fas=fas, nsv=nsv, appearance=appearance, spawn=spawn, colours=colours,
                        replace_after_roles=bool(replace_after_roles))
        self.cameras = tuple(cameras)
        self.image_size = image_size
        self.detailed_visuals = detailed_visuals
        self._seed = seed
        self.action_space, self.observation_space = _spaces(self.cameras, image_size)
        self.scene: BimanualScene | None = None
        self.task: Task | None = None
        self.executor: Executor | None = None
        self.keyframe_steps = 0
        self.failure: str | None = None          # the motion failure that ended the episode, if any
        self.stand_in = StandIn(self._ground_truth)     # counts its own reads
        self.privileged_reads = 0
        self.reached: dict[str, list[np.ndarray]] = {a: [] for a in ARMS}   # grasp points after each step
        self._observer: tuple[int, Any] | None = None     # see watch()
        self.pending_replacement = False         # see the module doc

    # ---------------------------------------------------------------- gymnasium API
    @property
    def episode_seed(self) -> int | None:
        """The seed of the current episode's layout (set by ``reset``)."""
        return self._seed

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Observation, dict]:
        if seed is not None:
            self._seed = int(seed)
        cfg = dict(self.cfg)
        if options:
            cfg.update({k: v for k, v in options.items() if k in cfg})
        self.close()
        for v in self.task_cls.layouts(self._seed, cfg["acting_arm"], fas=cfg["fas"], nsv=cfg["nsv"],
                                       appearance=cfg["appearance"], spawn=cfg["spawn"], colours=cfg["colours"]):
            self.scene = BimanualScene(self.cameras, self.image_size, self.detailed_visuals, backend=self.sim)
            self.task = self.task_cls(self.scene, v)
            self.task.build()
            if not self._arms_touch_objects():
                break
            self.close()          # an arm at rest inside the layout's objects: draw again (official)
        else:
            raise PlacementError(f"{self.task_name}: no feasible layout in {MAX_PLACEMENT_DRAWS} draws "
                                 f"(seed {self._seed})")
        self.executor = Executor(self.scene, seed=self._seed)
        self.pending_replacement = bool(cfg["replace_after_roles"] and self.task_cls.replaces_after_roles)
        return self._settle()

    def replace_after_roles(self) -> tuple[Observation, dict]:
        """The official evaluation's re-placement (see the module doc): the object moves to the first
        of the task's ``replacements`` that clears the arms at rest, the scene settles, and the
        episode starts from the observation returned. The roles (the task's acting arm) stay."""
        if not self.pending_replacement:
            raise RuntimeError(f"{self.task_name}: no re-placement pending (reset with replace_after_roles=True "
                               f"on a task that re-places)")
        for v in self.task_cls.replacements(self.task.v):
            self.task.move_objects(v)
            if not self._arms_touch_objects():
                break
        else:
            raise PlacementError(f"{self.task_name}: no feasible re-placement in {MAX_PLACEMENT_DRAWS} draws "
                                 f"(seed {self._seed})")
        self.pending_replacement = False
        return self._settle()

    def _settle(self) -> tuple[Observation, dict]:
        self.scene.observer = None     # the watcher counts from the episode's start
        for _ in range(10):   # let objects settle (official: 10 steps)
            self.scene.step_control()
        self.scene.timestep = 0
        self.scene.observer = self._observer
        self.keyframe_steps = 0
        self.failure = None
        self.reached = {a: [] for a in ARMS}
        self.note_reached()
        return self.observe(), {"variation": self.task.v.to_dict(), "goal": self.task.goal}

    def watch(self, fn, every: int = 1) -> None:
        """Calls ``fn(scene)`` after every ``every``-th control step of the episode, counted from
        the reset (a keyframe motion's, its gripper's, a joint action's, a runner's own), in this
        episode and the next ones; ``fn=None`` stops it. The evaluation's hook (its video
        recorder): nothing a policy sees changes, and an env never watched calls nothing."""
        if fn is not None and (int(every) != every or every < 1):
            raise ValueError(f"every: a positive whole number of control steps, got {every!r}")
        self._observer = None if fn is None else (int(every), fn)
        if self.scene is not None:
            self.scene.observer = self._observer

    def _arms_touch_objects(self, margin: float = 0.01) -> bool:
        sim = self.scene.sim
        return any(sim.closest(a.body, b, margin) for a in self.scene.arms.values()
                   for b in self.task.object_ids().values())

    def move_to_start(self, offsets: dict[str, np.ndarray]) -> None:
        """The demos' unrecorded first move: each arm's tip from HOME to HOME + offset, orientation
        kept (official starting-state noise)."""
        for arm, d in offsets.items():
            p, q = self.scene.grasp_pose(arm)
            rep = self.executor.execute_keyframe({arm: PoseAction(p + np.asarray(d, float), q, True)})
            if rep.failure:
                raise RuntimeError(f"start noise: {arm} arm cannot reach its offset start ({rep.failure})")
        self.scene.timestep = 0

    def observe(self, cameras=None) -> Observation:
        return self.scene.observe(cameras)

    def privileged(self) -> Privileged:
        """Ground truth of the current state (the expert, the oracles, the evaluation)."""
        self.privileged_reads += 1
        return self._ground_truth()

    def _ground_truth(self) -> Privileged:
        t = self.task
        return Privileged(object_position=np.asarray(t.object_position(), float), object_ids=dict(t.object_ids()),
                          acting_arm=t.acting_arm, goal=t.goal)

    def policy_view(self) -> "PolicyView":
        return PolicyView(self)

    @property
    def max_keyframes(self) -> int:
        """Keyframe actions per episode, both arms together (official: 25)."""
        return self.task.max_keyframes

    def step(self, action: dict[str, Any]) -> tuple[Observation, float, bool, bool, dict]:
        assert self.task is not None, "call reset() first"
        if self.pending_replacement:
            raise RuntimeError(f"{self.task_name}: the re-placement after the roles is pending: call "
                               f"replace_after_roles() before the first step")
        pose = {a: x for a, x in action.items() if isinstance(x, PoseAction)}
        joint = {a: x for a, x in action.items() if isinstance(x, JointAction)}
        if pose:
            rep = self.executor.execute_keyframe({a: pose.get(a) for a in ARMS}, until=self.task.success)
            self.keyframe_steps += 1
            self.failure = rep.failure
        if joint:
            self.executor.execute_joint(joint)
        self.note_reached()
        if self.failure:
            return self.observe(), 0.0, True, False, {"success": False, "failure": self.failure}
        unmet = self.task.unmet()
        success = unmet is None
        truncated = ((bool(pose) and self.keyframe_steps >= self.max_keyframes) or
                     (bool(joint) and self.scene.timestep >= self.task.max_control_steps))
        return (self.observe(), float(success), success, truncated and not success,
                {"success": success, "failure": unmet or "success"})

    # ---------------------------------------------------------------- evaluation diagnostics
    def note_reached(self) -> None:
        """Records both arms' grasp points (after a reset, a keyframe motion or a control step)."""
        for a in ARMS:
            self.reached[a].append(np.asarray(self.scene.grasp_pose(a)[0], float))

    def waypoint_miss(self) -> dict[str, list[float]]:
        """Per role ("acting", "stabilizing"), one distance in metres for each of the expert's
        waypoints of that role in this layout (``Task.reach_targets``, the expert's order): from the
        waypoint to the nearest grasp point the role's arm held at the end of a step (its start
        included). The expert scores about 0 everywhere; an arm that never went to a waypoint scores
        its distance from there; {} when no episode ran (a runner that never reset the env). Reads
        the layout (privileged): the evaluation's, never a policy's."""
        t = self.task
        out: dict[str, list[float]] = {}
        if t is None:
            return out
        for role, arm in (("acting", t.acting_arm), ("stabilizing", t.stabilizing_arm)):
            held = np.asarray(self.reached[arm])
            out[role] = [round(float(np.min(np.linalg.norm(held - np.asarray(p, float), axis=1))), 4)
                         for a, p, _ in self.task_cls.reach_targets(t.v) if a == arm]
        return out

    def close(self) -> None:
        if self.scene is not None:
            self.scene.close()
        self.scene = self.task = self.executor = None


class PolicyView:
    """What a runner's ``reset`` gets of the environment: the task's name and language templates
    (public: a VLM picks between them), the episode's seed (for a policy's own sampling noise), the
    cameras, the keyframe budget, and the stand-in channel. No simulator, no task object, no ground
    truth."""

    __slots__ = ("task_name", "episode_seed", "cameras", "image_size", "max_keyframes", "stand_in", "_goal_for")

    def __init__(self, env: BimanualEnv):
        self.task_name = env.task_name
        self.episode_seed = env.episode_seed     # for a policy's own sampling noise (Diffusion Policy)
        self.cameras = env.cameras
        self.image_size = env.image_size
        self.max_keyframes = env.max_keyframes
        self.stand_in = env.stand_in
        self._goal_for = env.task_cls.goal_for

    def goal_for(self, acting_arm: str) -> str:
        """The task's language goal for an episode in which ``acting_arm`` acts."""
        return self._goal_for(acting_arm)


def _spaces(cameras, size: int) -> tuple[gym.spaces.Space, gym.spaces.Space]:
    """Gymnasium spaces describing the typed structures: an action per arm (a keyframe pose, or
    joint targets + gripper), and the observation's arrays. Actions are passed as ``PoseAction`` /
    ``JointAction`` objects with these fields."""
    from gymnasium import spaces
    inf = np.inf
    pose = spaces.Dict({"position": spaces.Box(-inf, inf, (3,)), "quaternion": spaces.Box(-1, 1, (4,)),
                        "gripper_open": spaces.Discrete(2), "collide": spaces.Discrete(2)})
    joint = spaces.Dict({"joint_positions": spaces.Box(-inf, inf, (7,)), "gripper_open": spaces.Box(0, 1, ())})
    action = spaces.Dict({arm: spaces.OneOf([pose, joint]) for arm in ARMS})
    cam = spaces.Dict({"rgb": spaces.Box(0, 255, (size, size, 3), np.uint8),
                       "depth": spaces.Box(0, inf, (size, size), np.float32),
                       "seg": spaces.Box(-1, 2**24, (size, size), np.int32),
                       "intrinsics": spaces.Box(-inf, inf, (3, 3), np.float64),
                       "extrinsics": spaces.Box(-inf, inf, (4, 4), np.float64)})
    arm = spaces.Dict({"joint_positions": spaces.Box(-inf, inf, (7,)), "joint_velocities": spaces.Box(-inf, inf, (7,)),
                       "gripper_open": spaces.Box(0, 1, ()), "gripper_pose": spaces.Box(-inf, inf, (7,)),
                       "finger_positions": spaces.Box(0, 0.04, (2,))})
    obs = spaces.Dict({"cameras": spaces.Dict({c: cam for c in cameras}), "arms": spaces.Dict({a: arm for a in ARMS}),
                       "timestep": spaces.Discrete(2**31 - 1)})
    return action, obs


def make(task: str, seed: int = 0, acting_arm: str | None = None, **variations) -> BimanualEnv:
    return BimanualEnv(task, seed=seed, acting_arm=acting_arm, **variations)


def run_expert(env: BimanualEnv, skip: str | None = None, on_step=None) -> str:
    """Runs the task's scripted expert on a reset env and returns ``"success"`` or the failure
    cause (a motion failure ends it, as in a rollout). ``skip="stabilizing"`` (or "acting") drops
    that arm's waypoints. ``on_step(scene, targets)`` is called after every control step. No
    step cap: the expert's phases are finite, and the official demo generator has none."""
    t = env.task
    if env.pending_replacement:
        raise RuntimeError(f"{env.task_name}: the re-placement after the roles is pending: call "
                           f"replace_after_roles() before running the expert")
    skip_arm = {"stabilizing": t.stabilizing_arm, "acting": t.acting_arm}.get(skip) if skip else None
    for phase in t.expert():
        actions = {a: phase.get(a) for a in ARMS}
        if skip_arm:
            actions[skip_arm] = None
        if all(x is None for x in actions.values()):
            continue
        rep = env.executor.execute_keyframe(actions, on_step=on_step)
        env.note_reached()
        if rep.failure:
            env.failure = rep.failure
            return rep.failure
    return t.unmet() or "success"
