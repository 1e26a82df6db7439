"""Test-only runners for the harness tests, named in sweeps as ``tests.harness_helpers:ClassName``
(the ``package.module:ClassName`` form: they are not registered, and live only in tests/)."""
from __future__ import annotations

import os
import signal
import time

import torch
from pydantic.dataclasses import dataclass

from methods.checkpoint import read_header, save_checkpoint
from methods.config import MethodConfig
from methods.runner import EpisodeResult, Runner


@dataclass
class CrashConfig(MethodConfig):
    how: str = "sigkill"          # "sigkill" (os.kill), "exit" (os._exit) or "raise" (a Python error)


class CrashRunner(Runner):
    """Kills its own worker process in the first episode, or raises (``how: raise``)."""
    name = "crash"
    config_cls = CrashConfig

    def run_episode(self, env, seed, acting_arm=None, max_steps=None) -> EpisodeResult:
        if self.config.how == "exit":
            os._exit(3)
        if self.config.how == "raise":
            raise RuntimeError(f"crash runner raised in episode seed {seed}")
        os.kill(os.getpid(), signal.SIGKILL)
        raise AssertionError("unreachable")


# The toy two-policy method's validation/test success is a known function of the checkpoint pair:
# an episode succeeds when (seed % 10) < QUALITY[acting step][stabilizing step].
QUALITY = {1: {1: 2, 2: 1, 3: 3}, 2: {1: 6, 2: 9, 3: 5}, 3: {1: 4, 2: 3, 3: 4}}


@dataclass
class ToyConfig(MethodConfig):
    steps: int = 3                # checkpoints at steps 1..steps
    episode_sleep: float = 0.0    # seconds per episode (to make runs long enough to interrupt)


class ToyTwoPolicyRunner(Runner):
    """Trains nothing real: writes one tiny checkpoint per step; acting quality is QUALITY."""
    name = "toy2"
    config_cls = ToyConfig
    policies = ("acting", "stabilizing")

    def train(self, datasets, out_dir, policy=None, progress=True):
        assert datasets and all(os.path.isfile(d) for d in datasets), datasets
        out = {}
        for pol in ([policy] if policy else self.policies):
            out[pol] = [save_checkpoint(os.path.join(out_dir, f"{pol}_{s}.safetensors"),
                                        {"w": torch.full((2,), float(s + self.config.seed))}, method=self.name,
                                        policy=pol, step=s, config=self.config.to_dict())
                        for s in range(1, self.config.steps + 1)]
        return out

    def load(self, checkpoints):
        self.steps = {p: read_header(checkpoints[p])["step"] for p in self.policies}

    def run_episode(self, env, seed, acting_arm=None, max_steps=None) -> EpisodeResult:
        env.reset(seed=seed, options={"acting_arm": acting_arm} if acting_arm else None)
        time.sleep(self.config.episode_sleep)
        q = QUALITY[self.steps["acting"]][self.steps["stabilizing"]]
        ok = (seed % 10) < q
        return EpisodeResult(seed=seed, acting_arm=env.task.acting_arm, success=ok,
                             failure="success" if ok else env.task.unmet(), steps=0)


@dataclass
class SlowNoopConfig(MethodConfig):
    episode_sleep: float = 0.5


class SlowNoopRunner(Runner):
    """Resets and waits: a predictable, interruptible evaluation."""
    name = "slow_noop"
    config_cls = SlowNoopConfig
    seeded = True      # one cell per seed: the sweep tests need several cells to stop between

    def run_episode(self, env, seed, acting_arm=None, max_steps=None) -> EpisodeResult:
        env.reset(seed=seed, options={"acting_arm": acting_arm} if acting_arm else None)
        time.sleep(self.config.episode_sleep)
        failure = env.task.unmet() or "success"
        return EpisodeResult(seed=seed, acting_arm=env.task.acting_arm, success=failure == "success",
                             failure=failure, steps=int(env.scene.timestep))
