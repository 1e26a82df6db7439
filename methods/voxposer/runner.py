"""VoxPoser as a Runner: ``voxposer`` (training-free; its 10- and 100-demo results are one run).

At an episode's start (``reset``) the perception stage detects the task's entities
(:class:`methods.voxposer.perceive.PerceivedScene`, the configured detector on every selected
camera), the role rule (:func:`methods.perception.roles.assign_roles`) picks the acting arm from
the detection, and the language-model program (:mod:`methods.voxposer.lmp`) turns the task into
phases of per-arm sub-goals. Each phase is planned when the previous one has been carried out,
from the grippers' poses then: a sub-goal that plans composes VoxPoser's four value maps on a
``map_size``^3 grid (:func:`methods.voxposer.valuemap.compose_value_maps`: affordance at the
target, avoidance from the named entities' points) and descends them greedily from the gripper
(:func:`methods.voxposer.valuemap.plan_waypoints`); others are one straight move. ``act`` hands
out the waypoints one keyframe step at a time, both arms concurrently, as ``PoseAction``s.
"""
from __future__ import annotations

import time
from typing import ClassVar

import numpy as np

from methods.runner import Runner, register
from methods.voxposer.config import VoxPoserConfig
from methods.voxposer.lmp import SubGoal, make_lmp
from methods.voxposer.valuemap import Waypoint, compose_value_maps, plan_waypoints

__all__ = ["VoxPoserRunner", "ENTITY_QUERIES"]

#: entity name in a sub-goal's ``avoid`` -> (text query, body name for the sim stand-ins)
ENTITY_QUERIES = {"cabinet": ("drawer frame", "cabinet"), "jar": ("jar", "jar"), "lid": ("lid", "lid"),
                  "cube": ("cube", "block"), "item": ("item", "item")}


@register
class VoxPoserRunner(Runner):
    """VoxPoser with scripted language-model programs over perceived value maps."""
    name = "voxposer"
    config_cls = VoxPoserConfig
    policies: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config=None, profile: str = "smoke"):
        super().__init__(config, profile)
        self.lmp = make_lmp(self.config.lmp, self.config.lmp_path)
        self.trace: list[dict] = []

    def tags(self) -> dict:
        c = self.config
        return {"detector": c.detector, "lmp": self.lmp.name, "lmp_source": self.lmp.source, "map_size": c.map_size}

    # ------------------------------------------------------------------ episode
    def reset(self, env, obs, info) -> None:
        import torch

        from methods.perception import assign_roles, bounds_for, make_detector
        from methods.perception.detection import TASK_QUERY
        from methods.voxposer.perceive import PerceivedScene
        torch.set_num_threads(1)
        cfg = self.config
        self.task = env.task_name
        det = make_detector(cfg.detector, **cfg.detector_config).detect(obs, TASK_QUERY[self.task])
        self.acting = assign_roles(self.task, det)
        self.scene = PerceivedScene(obs, cfg.detector, cfg.detector_config, cfg.cameras)
        self.bounds = bounds_for(1.0, centre=cfg.map_centre, x=cfg.map_extent)
        t0 = time.perf_counter()
        self.phases: list[list[SubGoal]] = list(self.lmp.program(self.task, self.acting, self.scene))
        self.pending: dict[str, list[Waypoint]] = {"left": [], "right": []}
        self.steps = 0
        self.trace = [{"event": "program", "acting": self.acting, "phases": len(self.phases),
                       "s": time.perf_counter() - t0}]
        env.max_keyframes = cfg.max_keyframes

    def _obstacle_points(self, names) -> np.ndarray:
        pts = [self.scene.detect(*ENTITY_QUERIES[n]).points for n in names]
        pts = [p for p in pts if len(p)]
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def plan_subgoal(self, sg: SubGoal, obs) -> list[Waypoint]:
        """The waypoints of one sub-goal from the arm's current pose (see the module docstring)."""
        cfg = self.config
        arm = obs.arms[sg.arm]
        p0, q0 = np.asarray(arm.gripper_pose[:3], float), np.asarray(arm.gripper_pose[3:], float)
        open0 = float(arm.gripper_open) >= 0.5
        target = np.asarray(sg.target, float) if sg.target is not None else p0 + np.asarray(sg.offset, float)
        rot = np.asarray(sg.rotation, float) if sg.rotation is not None else q0
        grip = open0 if sg.gripper_open is None else bool(sg.gripper_open)
        t0 = time.perf_counter()
        if sg.plan:
            maps = compose_value_maps(self.bounds, cfg.map_size, target, self._obstacle_points(sg.avoid),
                                      start_rotation=q0, target_rotation=rot, start_open=open0, target_open=grip,
                                      clear_radius=cfg.clear_radius, obstacle_dilation=cfg.obstacle_dilation,
                                      avoidance_dilation=cfg.avoidance_dilation, avoidance_sigma=cfg.avoidance_sigma)
            wps, path = plan_waypoints(maps, p0, exact_target=target, avoid_weight=cfg.avoid_weight,
                                       simplify_tol=cfg.simplify_tol, max_segment=cfg.max_segment,
                                       max_waypoints=cfg.max_waypoints)
            wps[-1].gripper_open = grip   # the exact target lies in the target's voxel
        else:
            wps, path = [Waypoint(target, rot, grip)], []
        self.trace.append({"event": "subgoal", "arm": sg.arm, "instruction": sg.instruction,
                           "waypoints": len(wps), "path_voxels": len(path), "s": time.perf_counter() - t0})
        return wps

    def act(self, obs):
        from tasks.types import PoseAction
        if self.steps >= self.config.max_keyframes:
            return None
        while not any(self.pending.values()):
            if not self.phases:
                return None
            for sg in self.phases.pop(0):
                self.pending[sg.arm] = self.plan_subgoal(sg, obs)
        action: dict = {}
        for a in ("left", "right"):
            if self.pending[a]:
                w = self.pending[a].pop(0)
                action[a] = PoseAction(position=np.asarray(w.position, float), quaternion=np.asarray(w.quaternion, float),
                                       gripper_open=bool(w.gripper_open), collide=False)
            else:
                action[a] = None
        self.steps += 1
        return action
