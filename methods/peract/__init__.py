"""Bimanual PerActs (the paper's baseline): two separate PerAct policies, one per physical arm,
on 100^3 voxels over the full 2 m scene, no crop. The model code is VoxAct-B's; the differences
are configuration. Its language goal is chosen by the same role rule from the stand-in detector
(PerAct itself has no detector)."""
from __future__ import annotations

from typing import ClassVar

from methods.runner import register
from methods.voxact_b.config import VoxActBConfig
from methods.voxact_b.runner import VoxActBRunner


class PerActsConfig(VoxActBConfig):
    PROFILES: ClassVar[dict] = {
        "paper": {**VoxActBConfig.PROFILES["paper"], "voxel_size": 100},
        "cpu": {**VoxActBConfig.PROFILES["cpu"], "voxel_size": 100},
        "smoke": {**VoxActBConfig.PROFILES["smoke"], "voxel_size": 20},
    }


@register
class BimanualPerActsRunner(VoxActBRunner):
    name = "bimanual_peracts"
    label = "Bimanual PerActs"
    config_cls = PerActsConfig
    policies: ClassVar[tuple[str, ...]] = ("left", "right")
    PRESET: ClassVar[dict] = {"policy_mode": "left_right", "crop": False, "arm_id_loss": True}
