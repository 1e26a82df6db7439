"""VoxAct-B: VLM-cropped voxel grids -> acting and stabilizing Perceiver policies."""
from methods.voxact_b.config import VoxActBConfig
from methods.voxact_b.runner import VoxActBRunner, VoxelPolicy

__all__ = ["VoxActBConfig", "VoxActBRunner", "VoxelPolicy"]
