"""VoxPoser (Huang et al., CoRL 2023) as a training-free baseline: perceived entities -> 3-D value
maps (affordance, avoidance, rotation, gripper) -> a greedy voxel path -> keyframe waypoints per
arm, with the language-model programs written out as Python (``methods.voxposer.lmp``)."""
from methods.voxposer.config import VoxPoserConfig
from methods.voxposer.lmp import LanguageModelProgram, LMPError, ScriptedLMP, SubGoal, make_lmp
from methods.voxposer.runner import VoxPoserRunner

__all__ = ["VoxPoserConfig", "VoxPoserRunner", "LanguageModelProgram", "ScriptedLMP", "SubGoal", "LMPError",
           "make_lmp"]
