"""Bimanual PerActs (the paper's baseline): two separate PerAct policies, one per physical arm,
on 100^3 voxels over the full 2 m scene, no crop. The model code is VoxAct-B's; the differences
are configuration, as VoxAct-B's repository runs its baseline #1 (``peract/conf/method/PERACT_BC.yaml``
with ``which_arm`` left / right, ``YARR/yarr/utils/rollout_generator.py``,
``peract/helpers/demo_loading_utils.py``):

- no arm-prediction loss (``arm_pred_loss: False``, the file's default; the paper network then has
  no arm head);
- each policy reads PerAct's single-arm proprioception: its own gripper's open state, its two
  finger positions and the timestep (4 inputs, ``low_dim_state_left_arm`` / ``_right_arm``);
- the rollout alternates left, right, left, ... whatever the roles (step 0 is the left arm's);
- each arm's keyframes come from PerAct's heuristic with that arm's "stopped" buffer: 12 frames for
  the left arm, 4 for the right (``keypoint_discovery`` with ``which_arm`` left / right; that branch
  reads no task override, so Hand Over Item too), recomputed from the demos, whose stored keyframes
  follow VoxAct-B's roles.

Its language goal is chosen by the same role rule from the stand-in detector (PerAct itself has no
detector)."""
from __future__ import annotations

from typing import ClassVar

from methods.runner import BenchRow, register
from methods.voxact_b.config import VoxActBConfig
from methods.voxact_b.runner import VoxActBRunner

#: PerAct's single-arm keyframe buffers (``demo_loading_utils.keypoint_discovery``)
KEYFRAME_BUFFERS = {"left": 12, "right": 4}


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
    PRESET: ClassVar[dict] = {"policy_mode": "left_right", "crop": False, "arm_id_loss": False,
                              "proprio": "own_arm", "arm_order": "left_first", "keyframe_buffers": KEYFRAME_BUFFERS}

    @classmethod
    def bench_rows(cls) -> list[BenchRow]:
        """The paper-size row only: the same-run reference of VoxAct-B's paper row (the paper:
        the same iterations take PerActs 5x as long)."""
        return [BenchRow("Bimanual PerActs paper (100^3) [reference]", kwargs={"profile": "paper", "iterations": 1},
                         paper_size=True, gpu=True)]
