"""What every task shares: variations, episode seeds and arm roles, the language goals, the expert
loop and the success predicate's interface."""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from tasks.scene import BimanualScene
from tasks.types import ARMS, Arm, PoseAction, other_arm

SPLIT_SEEDS = {"train": 0, "val": 43, "test": 88}
SCALE_RANGE = (0.9, 1.0)


@dataclass
class Variation:
    """Everything random about one episode, sampled from its seed."""
    seed: int
    acting_arm: Arm
    scale: float = 1.0
    position: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0            # task-specific meaning (cabinet rotation, block yaw)
    appearance: str = ""
    fas: bool = False           # fixed roles: right acting, left stabilizing
    nsv: bool = False           # no size variation (scale 1)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def episode_arm(index: int, count: int, fas: bool = False) -> Arm:
    """The paper's protocol: the first half of the episodes left-acting, the second half right;
    FAS fixes right acting."""
    if fas:
        return "right"
    return "left" if index < (count + 1) // 2 else "right"


def episode_seed(split: str, index: int, base_seed: int | None = None) -> int:
    base = SPLIT_SEEDS[split] if base_seed is None else int(base_seed)
    return base * 100_000 + index


def gripper_quat(approach, closing) -> np.ndarray:
    """Quaternion (xyzw) of a grasp frame whose z axis points along ``approach`` and whose y
    axis (the fingers' closing direction) is ``closing`` made orthogonal to it."""
    z = np.asarray(approach, float)
    z /= np.linalg.norm(z)
    y = np.asarray(closing, float)
    y = y - z * np.dot(y, z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return Rotation.from_matrix(np.stack([x, y, z], axis=1)).as_quat()


def yaw_quat(yaw: float) -> np.ndarray:
    return Rotation.from_euler("z", yaw).as_quat()


def down_quat(closing_yaw: float) -> np.ndarray:
    """Top-down gripper whose fingers close along the horizontal direction ``closing_yaw``."""
    return gripper_quat((0, 0, -1), (np.cos(closing_yaw), np.sin(closing_yaw), 0))


Phase = dict  # arm -> PoseAction | None


class Task(ABC):
    name: ClassVar[str]
    query: ClassVar[str]                  # the VLM text query for the object of interest
    l_as: ClassVar[str]                   # language goal: left acting, right stabilizing
    l_sa: ClassVar[str]                   # language goal: right acting, left stabilizing
    appearances: ClassVar[tuple[str, ...]]
    max_keyframes: ClassVar[int] = 25     # episode length for keyframe policies (official code: 25)
    max_control_steps: ClassVar[int] = 600

    def __init__(self, scene: BimanualScene, variation: Variation):
        self.scene = scene
        self.v = variation
        self.sim = scene.sim

    # ---------------------------------------------------------------- variations
    @classmethod
    def sample_variation(cls, seed: int, acting_arm: Arm | None = None, *, fas: bool = False, nsv: bool = False,
                         appearance: str | None = None) -> Variation:
        rng = np.random.default_rng(seed)
        # every draw happens whatever the arguments, so one seed gives one layout
        u_arm, u_scale, i_app = rng.random(), float(rng.uniform(*SCALE_RANGE)), int(rng.integers(len(cls.appearances)))
        arm: Arm = "right" if fas else (acting_arm or ("left" if u_arm < 0.5 else "right"))
        scale = 1.0 if nsv else u_scale
        app = appearance or cls.appearances[0]
        if app == "random":
            app = cls.appearances[i_app]
        if app not in cls.appearances:
            raise ValueError(f"unknown appearance {app!r} for {cls.name}; known: {', '.join(cls.appearances)}, random")
        v = Variation(seed=seed, acting_arm=arm, scale=scale, appearance=app, fas=fas, nsv=nsv)
        cls._sample_layout(v, rng)
        return v

    @classmethod
    @abstractmethod
    def _sample_layout(cls, v: Variation, rng: np.random.Generator) -> None:
        """Set position / yaw so that the layout favours ``v.acting_arm`` (paper appendix)."""

    # ---------------------------------------------------------------- episode
    @property
    def acting_arm(self) -> Arm:
        return self.v.acting_arm

    @property
    def stabilizing_arm(self) -> Arm:
        return other_arm(self.v.acting_arm)

    @property
    def goal(self) -> str:
        return self.l_as if self.acting_arm == "left" else self.l_sa

    @classmethod
    def goal_for(cls, acting_arm: Arm) -> str:
        return cls.l_as if acting_arm == "left" else cls.l_sa

    @abstractmethod
    def build(self) -> None:
        """Load the task's objects into the scene and register what can be grasped."""

    @abstractmethod
    def object_position(self) -> np.ndarray:
        """World position of the object of interest (what the VLM should find)."""

    @abstractmethod
    def object_ids(self) -> dict[str, int]: ...

    @abstractmethod
    def expert(self) -> Iterator[Phase]:
        """Scripted waypoints: yields phases, each a dict arm -> PoseAction (None holds still).
        A generator, so later waypoints can be computed from the state the earlier ones made."""

    @abstractmethod
    def success(self) -> bool:
        """Checks the physical state (never the expert's progress)."""

    def object_extent_points(self) -> np.ndarray:
        """Corner points of the object of interest's bounding box (checks for the alpha crop)."""
        import pybullet as pb
        pts = []
        for b in self.object_ids().values():
            lo, hi = pb.getAABB(b, -1, physicsClientId=self.sim.client)
            pts += [lo, hi]
            for j in range(pb.getNumJoints(b, physicsClientId=self.sim.client)):
                lo, hi = pb.getAABB(b, j, physicsClientId=self.sim.client)
                pts += [lo, hi]
        return np.asarray(pts)

    # helpers -------------------------------------------------------------
    def arm_base(self, arm: str) -> np.ndarray:
        from tasks.scene import BASES
        return np.asarray(BASES[arm], float)

    @staticmethod
    def pose(p, q, open_: bool, collide: bool = False) -> PoseAction:
        return PoseAction(position=np.asarray(p, float), quaternion=np.asarray(q, float), gripper_open=open_,
                          collide=collide)

    def best_quat(self, arm: str, position, quats, tol_pos: float = 3e-3, tol_rot: float = 3e-2) -> np.ndarray:
        """Of several equivalent grasp orientations, the first the arm's IK reaches from HOME (so the
        demos keep one grasp wherever they can: fewer multi-modal rotation targets for the
        policies), else the one it reaches best."""
        from tasks.robot import HOME
        kin = self.scene.arms[arm].kin
        scores = []
        for q in quats:
            _, ep, er = kin.ik(position, q, HOME)
            if ep < tol_pos and er < tol_rot:
                return np.asarray(q)
            scores.append(ep + 0.1 * er)
        return np.asarray(quats[int(np.argmin(scores))])

    def current(self, arm: str, open_: bool | None = None) -> PoseAction:
        p, q = self.scene.grasp_pose(arm)
        o = self.scene.arms[arm].gripper_cmd >= 0.5 if open_ is None else open_
        return self.pose(p, q, o)


__all__ = ["Task", "Variation", "Phase", "episode_arm", "episode_seed", "gripper_quat", "down_quat", "yaw_quat",
           "SPLIT_SEEDS", "ARMS"]
