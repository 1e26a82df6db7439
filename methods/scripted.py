"""Reference runners: the scripted ``expert`` (an upper bound, and the demonstrator) and ``noop``
(a lower bound: both arms hold still)."""
from __future__ import annotations

import time

from pydantic.dataclasses import dataclass

from methods.config import MethodConfig
from methods.runner import EpisodeResult, Runner, register


@dataclass
class ExpertConfig(MethodConfig):
    skip: str | None = None     # "stabilizing" or "acting": drop that arm's waypoints


@dataclass
class NoopConfig(MethodConfig):
    steps: int = 40             # control steps to hold still


@register
class ExpertRunner(Runner):
    """Runs the task's scripted expert. ``config["skip"] = "stabilizing"`` drops that arm's
    waypoints (the check that the success predicates need both arms)."""
    name = "expert"
    label = "Scripted expert"
    version = 2          # sequential arms, official task definitions
    config_cls = ExpertConfig

    def run_episode(self, env, seed, acting_arm=None, max_steps=None) -> EpisodeResult:
        from tasks.env import run_expert
        t0 = time.perf_counter()
        env.reset(seed=seed, options={"acting_arm": acting_arm} if acting_arm else None)
        if env.pending_replacement:      # the task's roles are the expert's: nothing to choose first
            env.replace_after_roles()
        outcome = run_expert(env, skip=self.config.skip)
        return EpisodeResult(seed=seed, acting_arm=env.task.acting_arm, success=outcome == "success", failure=outcome,
                             steps=int(env.scene.timestep), keyframes=int(env.keyframe_steps),
                             wall_s=time.perf_counter() - t0)


@register
class NoopRunner(Runner):
    """Holds both arms still for ``config["steps"]`` control steps (default 40)."""
    name = "noop"
    label = "No-op"
    config_cls = NoopConfig

    def run_episode(self, env, seed, acting_arm=None, max_steps=None) -> EpisodeResult:
        t0 = time.perf_counter()
        env.reset(seed=seed, options={"acting_arm": acting_arm} if acting_arm else None)
        if env.pending_replacement:
            env.replace_after_roles()
        for _ in range(self.config.steps):
            env.scene.step_control()
        outcome = env.task.unmet() or "success"
        return EpisodeResult(seed=seed, acting_arm=env.task.acting_arm, success=outcome == "success", failure=outcome,
                             steps=int(env.scene.timestep), wall_s=time.perf_counter() - t0)
