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
        # cpu: VoxAct-B's training time a policy, not its step count. At 100^3 voxels a cpu-profile
        # step costs ~1.2 s against VoxAct-B's ~0.2 s at 50^3 (one thread, batch 2, open_drawer, a
        # loaded machine: forward 0.34 s, backward 0.79 s, the 3-D convolutions' backward 38% of
        # it; written as matrix products those layers were no faster), so VoxAct-B's 10,000 steps
        # would be ~3.5 h a policy and 7 h a cell. 2,000 steps (~40 min) match VoxAct-B's measured 1,700-2,800 s; the checkpoints
        # every 400 give the coordinate search the same 5 x 5 candidates. The paper profile keeps
        # VoxAct-B's steps (the paper: the same iterations take PerActs 5x as long).
        "cpu": {**VoxActBConfig.PROFILES["cpu"], "voxel_size": 100, "steps": 2000, "checkpoint_every": 400},
        "smoke": {**VoxActBConfig.PROFILES["smoke"], "voxel_size": 20},
    }


@register
class BimanualPerActsRunner(VoxActBRunner):
    name = "bimanual_peracts"
    label = "Bimanual PerActs"
    config_cls = PerActsConfig
    policies: ClassVar[tuple[str, ...]] = ("left", "right")
    PRESET: ClassVar[dict] = {"policy_mode": "left_right", "crop": False, "arm_id_loss": True}
