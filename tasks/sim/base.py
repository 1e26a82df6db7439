"""The small interface every simulator backend implements (tasks never import a backend)."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass
class RenderResult:
    rgb: np.ndarray    # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres along the optical axis
    seg: np.ndarray    # (H, W) int32 body id, -1 background


class Sim(ABC):
    physics_hz: int = 240

    @abstractmethod
    def load_urdf(self, path: str, position, orientation=(0, 0, 0, 1), fixed: bool = False,
                  scale: float = 1.0) -> int: ...

    @abstractmethod
    def remove(self, body: int) -> None: ...

    @abstractmethod
    def step(self, n: int = 1) -> None: ...

    @abstractmethod
    def get_pose(self, body: int, link: int = -1) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def set_pose(self, body: int, position, orientation) -> None: ...

    @abstractmethod
    def joint_states(self, body: int, joints) -> tuple[np.ndarray, np.ndarray]: ...

    @abstractmethod
    def reset_joints(self, body: int, joints, positions) -> None: ...

    @abstractmethod
    def position_control(self, body: int, joints, targets, forces, gains=None) -> None: ...

    @abstractmethod
    def contacts(self, body_a: int, body_b: int | None = None, link_a: int | None = None) -> list: ...

    @abstractmethod
    def attach(self, parent: int, parent_link: int, child: int, child_link: int = -1,
               max_force: float = 500.0) -> int: ...

    @abstractmethod
    def detach(self, constraint: int) -> None: ...

    @abstractmethod
    def render(self, width: int, height: int, view: np.ndarray, projection: np.ndarray,
               near: float, far: float) -> RenderResult: ...
