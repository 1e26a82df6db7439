"""Simulation: the bimanual scene, the four tasks of VoxAct-B, scripted experts and demos.

``tasks`` knows nothing of learning. Entry points::

    import tasks
    env = tasks.make("open_drawer", seed=0, acting_arm="left")
    obs, info = env.reset()

``import tasks`` loads nothing but the registry's names (no simulator, no numpy): a simulator is
imported where one is made (``tasks.sim.make_sim``), so any room may use ``tasks.atomic``, the
project's file writes, without starting PyBullet.
"""
from tasks.registry import TASK_NAMES, get_task, task_classes


def make(task: str, seed: int = 0, acting_arm: str | None = None, **variations):
    from tasks.env import make as _make
    return _make(task, seed=seed, acting_arm=acting_arm, **variations)


__all__ = ["make", "TASK_NAMES", "get_task", "task_classes"]
