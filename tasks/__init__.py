"""Simulation: the bimanual scene, the four tasks of VoxAct-B, scripted experts and demos.

``tasks`` knows nothing of learning. Entry points::

    import tasks
    env = tasks.make("open_drawer", seed=0, acting_arm="left")
    obs, info = env.reset()
"""
from tasks.sim import _quiet  # noqa: F401  (first: pybullet's banner goes to stderr)
from tasks.registry import TASK_NAMES, get_task, task_classes


def make(task: str, seed: int = 0, acting_arm: str | None = None, **variations):
    from tasks.env import make as _make
    return _make(task, seed=seed, acting_arm=acting_arm, **variations)


__all__ = ["make", "TASK_NAMES", "get_task", "task_classes"]
