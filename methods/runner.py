"""The Runner API: the only thing the harness calls on a method.

A method subclasses ``Runner``, registers a name with ``@register``, and implements what it needs:

- ``train(datasets, out_dir, seed)`` -> checkpoint paths saved at the method's interval
  (methods without training return ``[]``);
- ``load(checkpoint)`` -> ready to act;
- ``reset(env, obs, info)`` at an episode's start and ``act(obs)`` -> an action dict
  ``{"left": PoseAction | JointAction | None, "right": ...}`` or ``None`` to end the episode.

``run_episode(env, seed)`` is the evaluation loop (Diffusion Policy's env-runner idea); a runner
may override it (the scripted expert does). An external method is named in a sweep as
``package.module:ClassName``.
"""
from __future__ import annotations

import importlib
import time
from abc import ABC
from typing import Any, ClassVar

REGISTRY: dict[str, type["Runner"]] = {}


def register(cls: type["Runner"]) -> type["Runner"]:
    REGISTRY[cls.name] = cls
    return cls


def known_methods() -> list[str]:
    _import_builtin()
    return sorted(REGISTRY)


def _import_builtin() -> None:
    import methods.scripted  # noqa: F401  (registers expert, noop)


def get_runner(name: str) -> type["Runner"]:
    """A registered name, or ``package.module:ClassName`` for a method outside this project."""
    _import_builtin()
    if ":" in name:
        mod, _, attr = name.partition(":")
        try:
            cls = getattr(importlib.import_module(mod), attr)
        except (ImportError, AttributeError) as e:
            raise KeyError(f"cannot import method {name!r}: {e}") from None
        if not (isinstance(cls, type) and issubclass(cls, Runner)):
            raise KeyError(f"{name!r} is not a Runner subclass")
        return cls
    if name not in REGISTRY:
        raise KeyError(f"unknown method {name!r}; known: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name]


class Runner(ABC):
    name: ClassVar[str] = "runner"
    trains: ClassVar[bool] = False

    def __init__(self, config: dict[str, Any] | None = None):
        self.config = dict(config or {})

    # ---------------------------------------------------------------- training
    def train(self, datasets: list[str], out_dir: str, seed: int = 0, progress: bool = True) -> list[str]:
        return []

    def load(self, checkpoint: str | None) -> None:
        return None

    # ---------------------------------------------------------------- acting
    def reset(self, env, obs, info) -> None:
        return None

    def act(self, obs) -> dict | None:
        return None

    def run_episode(self, env, seed: int, acting_arm: str | None = None, max_steps: int | None = None) -> dict:
        t0 = time.perf_counter()
        obs, info = env.reset(seed=seed, options={"acting_arm": acting_arm} if acting_arm else None)
        self.reset(env, obs, info)
        success, steps = False, 0
        limit = max_steps or env.task.max_keyframes * 40
        while steps < limit:
            action = self.act(obs)
            if action is None:
                break
            obs, _, terminated, truncated, step_info = env.step(action)
            steps += 1
            success = bool(step_info["success"])
            if terminated or truncated:
                break
        success = success or env.task.success()
        return {"seed": seed, "acting_arm": env.task.acting_arm, "success": bool(success),
                "steps": int(env.scene.timestep), "wall_s": time.perf_counter() - t0}
