"""VoxPoser's configuration: one dataclass, three profiles. Nothing is trained, so the profiles
differ only in the value-map resolution and the image size; ``paper`` is VoxPoser's 100^3 map."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from methods.config import ConfigError, MethodConfig

_PAPER = dict(map_size=100, image_size=128)
_CPU = dict(map_size=100, image_size=128)
_SMOKE = dict(map_size=50, image_size=96)


@dataclass
class VoxPoserConfig(MethodConfig):
    PROFILES: ClassVar[dict] = {"smoke": _SMOKE, "cpu": _CPU, "paper": _PAPER}

    # --- perception
    detector: str = "sim_mask"            # the paper's is owlvit_sam (needs local weights)
    detector_config: dict = field(default_factory=dict)
    cameras: tuple = ("front", "left_wrist", "right_wrist")
    image_size: int = 128
    # --- the value maps: map_size^3 voxels over a cube of side map_extent (m) on map_centre
    map_size: int = 100
    map_extent: float = 1.0
    map_centre: tuple = (-0.05, 0.0, 0.45)
    obstacle_dilation: float = 0.02       # hard obstacles: occupied voxels grown by this (m)
    avoidance_dilation: float = 0.06      # the avoidance map: obstacles grown by this, then blurred
    avoidance_sigma: float = 0.02
    avoid_weight: float = 2.0             # cost = normalised distance + avoid_weight * avoidance
    clear_radius: float = 0.05            # obstacles this close to the target are cleared
    # --- waypoints
    simplify_tol: float = 0.015           # RDP tolerance of the voxel path (m)
    max_segment: float = 0.25             # longest straight move between waypoints (m)
    max_waypoints: int = 6                # per planned sub-goal
    max_keyframes: int = 25               # keyframe actions per episode, both arms together (official: 25)
    # --- the language-model programs
    lmp: str = "scripted"                 # the programs' source; see methods.voxposer.lmp
    lmp_path: str | None = None           # a local language model (no backend is built: an error)

    def __post_init__(self):
        if self.map_size < 8:
            raise ConfigError(f"map_size: at least 8 voxels per side, got {self.map_size}")
        if not self.map_extent > 0:
            raise ConfigError(f"map_extent: must be > 0, got {self.map_extent}")
        if len(tuple(self.map_centre)) != 3:
            raise ConfigError(f"map_centre: three numbers, got {self.map_centre!r}")
        if self.lmp != "scripted":
            raise ConfigError(f"lmp: unknown program source {self.lmp!r}; known: scripted")
        self.cameras = tuple(self.cameras)
        self.map_centre = tuple(float(x) for x in self.map_centre)
