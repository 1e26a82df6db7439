"""VoxPoser's configuration: one (pydantic) dataclass, three profiles. Nothing is trained, so the profiles
differ only in the value-map resolution and the image size; ``paper`` is VoxPoser's 100^3 map."""
from __future__ import annotations

from dataclasses import field
from typing import ClassVar, Literal

from pydantic import field_validator
from pydantic.dataclasses import dataclass

from methods.config import ConfigError, ListOrTuple, MethodConfig, Number

_PAPER = dict(map_size=100, image_size=128)
_CPU = dict(map_size=100, image_size=128)
_SMOKE = dict(map_size=50, image_size=96)


@dataclass
class VoxPoserConfig(MethodConfig):
    PROFILES: ClassVar[dict] = {"smoke": _SMOKE, "cpu": _CPU, "paper": _PAPER}
    #: the endpoint fields came after recorded results (at these values they are left out of stage ids)
    ADDED_FIELDS: ClassVar[dict] = {"lmp_base_url": None, "lmp_model": None, "lmp_api_key_env": "OPENAI_API_KEY",
                                    "lmp_cache": None, "lmp_time_limit_s": 20.0, "lmp_memory_mb": 1024.0}

    # --- perception
    detector: str = "sim_mask"            # the paper's is owlvit_sam (needs local weights)
    detector_config: dict = field(default_factory=dict)
    cameras: ListOrTuple[tuple[str, ...]] = ("front", "left_wrist", "right_wrist")
    image_size: int = 128
    # --- the value maps: map_size^3 voxels over a cube of side map_extent (m) on map_centre
    map_size: int = 100
    map_extent: Number = 1.0
    map_centre: ListOrTuple[tuple[float, ...]] = (-0.05, 0.0, 0.45)   # three numbers, held as floats
    obstacle_dilation: Number = 0.02      # hard obstacles: occupied voxels grown by this (m)
    avoidance_dilation: Number = 0.06     # the avoidance map: obstacles grown by this, then blurred
    avoidance_sigma: Number = 0.02
    avoid_weight: Number = 2.0            # cost = normalised distance + avoid_weight * avoidance
    clear_radius: Number = 0.05           # obstacles this close to the target are cleared
    # --- waypoints
    simplify_tol: Number = 0.015          # RDP tolerance of the voxel path (m)
    max_segment: Number = 0.25            # longest straight move between waypoints (m)
    max_waypoints: int = 6                # per planned sub-goal
    max_keyframes: int = 25               # keyframe actions per episode, both arms together (official: 25)
    # --- the language-model programs
    lmp: Literal["scripted", "openai"] = "scripted"   # the programs' source; see methods.voxposer.lmp
    lmp_path: str | None = None           # a local language model (no backend is built: an error)
    # lmp: openai (methods.voxposer.chat_lmp): an OpenAI-compatible chat-completions endpoint; the
    # key only from the environment variable lmp_api_key_env (a config is recorded, a key must not be)
    lmp_base_url: str | None = None       # e.g. http://127.0.0.1:8000/v1 (else $OPENAI_BASE_URL)
    lmp_model: str | None = None          # the served model's name (else $VOXPOSER_LMP_MODEL); paper: gpt-4
    lmp_api_key_env: str = "OPENAI_API_KEY"
    lmp_cache: str | None = None          # response cache folder (else $HARNESS_LMP_CACHE, else .cache/voxposer_lmp)
    lmp_time_limit_s: Number = 20.0       # one program's running time in the sandbox (model calls not counted)
    lmp_memory_mb: Number = 1024.0        # one program's memory in the sandbox

    @field_validator("map_size")
    @classmethod
    def _map_size(cls, v):
        if v < 8:
            raise ConfigError(f"map_size: at least 8 voxels per side, got {v}")
        return v

    @field_validator("map_extent")
    @classmethod
    def _map_extent(cls, v):
        if not v > 0:
            raise ConfigError(f"map_extent: must be > 0, got {v}")
        return v

    @field_validator("map_centre")
    @classmethod
    def _map_centre(cls, v):
        if len(v) != 3:
            raise ConfigError(f"map_centre: three numbers, got {v!r}")
        return v
