"""Role assignment at evaluation time (paper appendix, "During policy evaluation..."):

- Open Drawer / Put Item in Drawer: the drawer's pose relative to the front camera says which arm
  the cabinet front faces (outward normal with a +y component: the left arm). In Open Drawer that
  arm acts; in Put Item in Drawer it opens the top drawer, i.e. stabilizes, and the other acts
  (official ``determine_dominant_hand``).
- Open Jar: the arm nearer the jar acts. Hand Over Item: the arm nearer the cube stabilizes (it
  picks the cube up), the other acts (official).

``measure(task, seeds)`` runs a detector over seeds and returns centroid errors and role agreement
with the task's own label (for the lead's 40-seed measurement).
"""
from __future__ import annotations

import numpy as np

from tasks.layout import BASES as _BASES
from tasks.layout import nearer_arm

from .detection import TASK_QUERY, Detection, make_detector

__all__ = ["DRAWER_TASKS", "OBJECT_TASKS", "assign_roles", "found_roles", "goal_for", "measure", "BASES"]

DRAWER_TASKS = ("open_drawer", "put_item_in_drawer")
OBJECT_TASKS = ("open_jar", "hand_over_item")
#: arm base positions (``tasks.layout``: plain numbers, no simulator import)
BASES = {arm: np.asarray(p, float) for arm, p in _BASES.items()}


def assign_roles(task_name: str, detection: Detection) -> str:
    """The acting arm ("left" | "right") for ``task_name`` given the detection of its object."""
    if task_name in DRAWER_TASKS:
        if detection.orientation_yaw is None:
            raise ValueError(f"{task_name}: the detection ({detection.detector}) has no orientation estimate")
        faces = "left" if np.sin(detection.orientation_yaw) > 0 else "right"
        return faces if task_name == "open_drawer" else _other(faces)
    if task_name in OBJECT_TASKS:
        near = nearer_arm(detection.centroid)
        return near if task_name == "open_jar" else _other(near)
    raise KeyError(f"no role rule for task {task_name!r}")


def found_roles(task_name: str, detection: Detection) -> str | None:
    """:func:`assign_roles`, or None where the detection found nothing (no points, no centroid)
    or gives no pose to choose the roles from: the runners end such an episode as ``not_detected``."""
    if detection.n_points == 0 or not np.all(np.isfinite(detection.centroid)):
        return None
    try:
        return assign_roles(task_name, detection)
    except ValueError:
        return None


def _other(arm: str) -> str:
    return "right" if arm == "left" else "left"


def goal_for(task_cls, arm: str) -> str:
    """The language goal of the episode in which ``arm`` acts (the paper's l_as for the left arm,
    l_sa for the right)."""
    if arm not in ("left", "right"):
        raise ValueError(f"arm must be 'left' or 'right', got {arm!r}")
    return task_cls.goal_for(arm)


def measure(task: str, seeds, detector: str = "sim_mask", image_size: int = 128, query: str | None = None,
            appearance: str | None = None, **config) -> dict:
    """Detect the task's object on each seed's first observation.

    Returns ``{"errors": (n,) centroid errors in metres, "agree": (n,) bool role agreement with
    env.task.acting_arm, "yaw_errors": (n,) rad (drawer tasks, nan otherwise), "alphas": (n,) the
    auto-alpha of the detected object's points (nan where nothing was detected), "ious": (n,) the
    front camera's mask IoU against the renderer's instance mask of the object, "mean_cm", "max_cm"
    (over the episodes where something was detected), "undetected", "agreement", "appearances": the
    scenes' appearances, by count}``. ``appearance``: the scenes' (a task's appearance name, or
    ``random``: each episode's own; None: the training scenes' default).
    """
    import tasks as _tasks

    from .detection import front_points, target_body_ids
    from .voxel import auto_alpha
    q = query or TASK_QUERY[task]
    errs, agree, yaw_err, alphas, ious, apps = [], [], [], [], [], {}
    for s in seeds:
        env = _tasks.make(task, seed=int(s), image_size=image_size, **({"appearance": appearance} if appearance else {}))
        try:
            obs, _ = env.reset()
            app = env.task.v.appearance
            apps[app] = apps.get(app, 0) + 1
            d = make_detector(detector, stand_in=env.stand_in, **config).detect(obs, q)
            errs.append(float(np.linalg.norm(d.centroid - env.privileged().object_position)))
            pts, valid = front_points(obs.cameras["front"])
            obj = pts[d.mask & valid]
            alphas.append(auto_alpha(obj) if len(obj) else float("nan"))
            truth = np.isin(np.asarray(obs.cameras["front"].seg), target_body_ids(env.stand_in.object_ids, q)) & valid
            union = int((truth | (d.mask & valid)).sum())
            ious.append(int((truth & d.mask & valid).sum()) / union if union else float("nan"))
            agree.append(found_roles(task, d) == env.task.acting_arm)   # nothing found: no roles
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
            "mean_cm": float(np.nanmean(e) * 100) if np.isfinite(e).any() else float("nan"),
            "max_cm": float(np.nanmax(e) * 100) if np.isfinite(e).any() else float("nan"),
            "undetected": int((~np.isfinite(e)).sum()),
            "agreement": float(np.mean(agree)), "alphas": np.asarray(alphas), "ious": np.asarray(ious),
            "appearances": dict(sorted(apps.items()))}
