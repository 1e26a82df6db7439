"""Role assignment at evaluation time (paper appendix, "During policy evaluation..."):

- Open Drawer / Put Item in Drawer: the drawer's pose relative to the front camera says which arm
  the cabinet front faces; facing the left arm (outward normal with +y component) -> left acts (l_as).
- Open Jar / Hand Over Item: the jar / block nearer the left arm's base -> left acts (l_as).

``measure(task, seeds)`` runs a detector over seeds and returns centroid errors and role agreement
with the task's own label (for the lead's 40-seed measurement).
"""
from __future__ import annotations

import numpy as np

from .detection import TASK_QUERY, Detection, make_detector

__all__ = ["DRAWER_TASKS", "OBJECT_TASKS", "assign_roles", "goal_for", "measure", "BASES"]

DRAWER_TASKS = ("open_drawer", "put_item_in_drawer")
OBJECT_TASKS = ("open_jar", "hand_over_item")
#: arm base positions (tasks.scene.BASES; copied so that methods need not import the simulator).
BASES = {"left": np.array([-0.5, 0.32, 0.0]), "right": np.array([-0.5, -0.32, 0.0])}


def assign_roles(task_name: str, detection: Detection) -> str:
    """The acting arm ("left" | "right") for ``task_name`` given the detection of its object."""
    if task_name in DRAWER_TASKS:
        if detection.orientation_yaw is None:
            raise ValueError(f"{task_name}: the detection ({detection.detector}) has no orientation estimate")
        return "left" if np.sin(detection.orientation_yaw) > 0 else "right"
    if task_name in OBJECT_TASKS:
        c = np.asarray(detection.centroid, float)
        dl = np.linalg.norm(c[:2] - BASES["left"][:2])
        dr = np.linalg.norm(c[:2] - BASES["right"][:2])
        return "left" if dl < dr else "right"
    raise KeyError(f"no role rule for task {task_name!r}")


def goal_for(task_cls, arm: str) -> str:
    """The language goal: ``task_cls.l_as`` when the left arm acts, ``l_sa`` when the right does."""
    if arm not in ("left", "right"):
        raise ValueError(f"arm must be 'left' or 'right', got {arm!r}")
    return task_cls.l_as if arm == "left" else task_cls.l_sa


def measure(task: str, seeds, detector: str = "sim_mask", image_size: int = 128, query: str | None = None,
            **config) -> dict:
    """Detect the task's object on each seed's first observation.

    Returns ``{"errors": (n,) centroid errors in metres, "agree": (n,) bool role agreement with
    env.task.acting_arm, "yaw_errors": (n,) rad (drawer tasks, nan otherwise), "mean_cm", "max_cm",
    "agreement"}``.
    """
    import tasks as _tasks

    det = make_detector(detector, **config)
    q = query or TASK_QUERY[task]
    errs, agree, yaw_err = [], [], []
    for s in seeds:
        env = _tasks.make(task, seed=int(s), image_size=image_size)
        try:
            obs, _ = env.reset()
            d = det.detect(obs, q)
            errs.append(float(np.linalg.norm(d.centroid - obs.object_position)))
            try:
                agree.append(assign_roles(task, d) == env.task.acting_arm)
            except ValueError:
                agree.append(False)
            if task in DRAWER_TASKS and d.orientation_yaw is not None:
                n = env.task.cab.front_normal
                true = np.arctan2(n[1], n[0])
                yaw_err.append(float(abs((d.orientation_yaw - true + np.pi) % (2 * np.pi) - np.pi)))
            else:
                yaw_err.append(float("nan"))
        finally:
            env.close()
    e = np.asarray(errs)
    return {"errors": e, "agree": np.asarray(agree, bool), "yaw_errors": np.asarray(yaw_err),
            "mean_cm": float(e.mean() * 100), "max_cm": float(e.max() * 100),
            "agreement": float(np.mean(agree))}
