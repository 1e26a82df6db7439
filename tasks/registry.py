"""Task registry: names -> Task classes (the task modules are imported when a class is asked for)."""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tasks.base import Task


def task_classes() -> dict[str, type[Task]]:
    import importlib

    from tasks.base import Task
    out = {}
    for name in TASK_NAMES:
        mod = importlib.import_module(f"tasks.{name}")
        for obj in vars(mod).values():
            if isinstance(obj, type) and issubclass(obj, Task) and getattr(obj, "name", None) == name:
                out[name] = obj
    return out


TASK_NAMES = ("open_jar", "open_drawer", "put_item_in_drawer", "hand_over_item")


def get_task(name: str) -> type[Task]:
    classes = task_classes()
    if name not in classes:
        raise KeyError(f"unknown task {name!r}; known: {', '.join(TASK_NAMES)}")
    return classes[name]
