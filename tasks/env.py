"""Gymnasium environment over one task, and the scripted expert's episode loop.

``tasks.make("open_drawer", seed=3, acting_arm="left", nsv=True)`` returns a ``BimanualEnv``.
An action is a dict ``{"left": PoseAction | JointAction | None, "right": ...}``: pose actions run
a whole keyframe motion (then the gripper), joint actions one control step.
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from tasks.base import Task, Variation
from tasks.executor import Executor
from tasks.registry import get_task
from tasks.scene import CAMERA_NAMES, BimanualScene
from tasks.types import ARMS, JointAction, Observation, PoseAction


class BimanualEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, task: str, seed: int = 0, acting_arm: str | None = None, *, fas: bool = False,
                 nsv: bool = False, appearance: str | None = None, cameras=CAMERA_NAMES, image_size: int = 128,
                 detailed_visuals: bool = False):
        self.task_cls: type[Task] = get_task(task)
        self.task_name = task
        self.cfg = dict(acting_arm=acting_arm, fas=fas, nsv=nsv, appearance=appearance)
        self.cameras = tuple(cameras)
        self.image_size = image_size
        self.detailed_visuals = detailed_visuals
        self._seed = seed
        self.action_space, self.observation_space = _spaces(self.cameras, image_size)
        self.scene: BimanualScene | None = None
        self.task: Task | None = None
        self.executor: Executor | None = None
        self.keyframe_steps = 0
        self.max_keyframes: int | None = None   # keyframe steps before truncation (default: the task's)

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
        v: Variation = self.task_cls.sample_variation(self._seed, cfg["acting_arm"], fas=cfg["fas"], nsv=cfg["nsv"],
                                                      appearance=cfg["appearance"])
        self.scene = BimanualScene(self.cameras, self.image_size, self.detailed_visuals)
        self.task = self.task_cls(self.scene, v)
        self.task.build()
        self.executor = Executor(self.scene, seed=self._seed)
        for _ in range(3):   # let objects settle
            self.scene.step_control()
        self.scene.timestep = 0
        self.keyframe_steps = 0
        return self.observe(), {"variation": v.to_dict(), "goal": self.task.goal}

    def observe(self, cameras=None) -> Observation:
        t = self.task
        return self.scene.observe(t.object_position(), t.object_ids(), t.goal, t.acting_arm, cameras)

    def step(self, action: dict[str, Any]) -> tuple[Observation, float, bool, bool, dict]:
        assert self.task is not None, "call reset() first"
        pose = {a: x for a, x in action.items() if isinstance(x, PoseAction)}
        joint = {a: x for a, x in action.items() if isinstance(x, JointAction)}
        if pose:
            self.executor.execute_keyframe({a: pose.get(a) for a in ARMS})
            self.keyframe_steps += 1
        if joint:
            self.executor.execute_joint(joint)
        success = self.task.success()
        truncated = (self.scene.timestep >= self.task.max_control_steps or
                     (bool(pose) and self.keyframe_steps >= (self.max_keyframes or self.task.max_keyframes)))
        return self.observe(), float(success), success, truncated, {"success": success}

    def close(self) -> None:
        if self.scene is not None:
            self.scene.close()
        self.scene = self.task = self.executor = None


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
                       "object_position": spaces.Box(-inf, inf, (3,))})
    return action, obs


def make(task: str, seed: int = 0, acting_arm: str | None = None, **variations) -> BimanualEnv:
    return BimanualEnv(task, seed=seed, acting_arm=acting_arm, **variations)


def run_expert(env: BimanualEnv, skip: str | None = None, on_step=None) -> bool:
    """Runs the task's scripted expert on a reset env. ``skip="stabilizing"`` (or "acting")
    drops that arm's waypoints. ``on_step(scene, targets)`` is called after every control step."""
    t = env.task
    skip_arm = {"stabilizing": t.stabilizing_arm, "acting": t.acting_arm}.get(skip) if skip else None
    for phase in t.expert():
        actions = {a: phase.get(a) for a in ARMS}
        if skip_arm:
            actions[skip_arm] = None
        env.executor.execute_keyframe(actions, on_step=on_step)
        if env.scene.timestep >= t.max_control_steps:
            break
    return t.success()
