"""``harness eval --export-lerobot DIR``: an evaluation's episodes as a LeRobot dataset.

``EvalExport`` wraps the evaluation's env (runners need no change): at each reset (and the Open
Jar re-placement) it starts a ``tasks.demos.Recorder``, which the env's observer hook
(``BimanualEnv.watch``, every control step) feeds, so an episode is recorded as a demo is: every
camera at every control step, the arms' state, the commanded joint targets. Each finished episode
is stored in a temporary demo file beside ``DIR``; ``close`` exports them with
``harness.lerobot.write_dataset`` (each episode's method, success and failure in the episodes
table) and removes the temporary file, so ``DIR`` is complete or absent. The video recorder uses
the same hook, so an evaluation does one or the other."""
from __future__ import annotations

import json
import os
import shutil
import tempfile

from harness.evaluation.video import EnvProxy
from tasks.atomic import TMP_PREFIX


class _ExportEnv(EnvProxy):
    """The env as the runner sees it, recording each episode (everything else is the env's)."""

    def __init__(self, env):
        super().__init__(env)
        self._rec = None
        env.watch(self._on_control_step, 1)

    def _on_control_step(self, scene) -> None:
        if self._rec is not None:
            self._rec(scene)

    def _start(self) -> None:
        from tasks.demos import Recorder
        self._rec = Recorder(self._env)
        self._rec.first()

    def reset(self, *, seed=None, options=None):
        out = self._env.reset(seed=seed, options=options)
        self._start()
        return out

    def replace_after_roles(self):
        """The episode starts again after the re-placement (as the video's does)."""
        out = self._env.replace_after_roles()
        self._start()
        return out


class EvalExport:
    def __init__(self, env, out_dir: str, *, task: str, split: str, seed, method: str, cameras, image_size: int,
                 sim: str, variations: dict):
        import h5py

        from tasks.demos import SCHEMA_VERSION
        from tasks.scene import CONTROL_HZ
        self.out_dir, self.method = os.path.abspath(out_dir), method
        parent = os.path.dirname(self.out_dir)
        os.makedirs(parent, exist_ok=True)
        self._tmp = tempfile.mkdtemp(prefix=TMP_PREFIX + "eval-export-", dir=parent)
        self._path = os.path.join(self._tmp, f"{task}_{split}_eval.h5")
        self._f = h5py.File(self._path, "w", track_order=True)
        self._f.attrs.update(schema_version=SCHEMA_VERSION, task=task, split=split, num=0,
                             seed=-1 if seed is None else int(seed), variations=json.dumps(variations), sim=sim,
                             cameras=json.dumps(list(cameras)), control_hz=CONTROL_HZ, image_size=int(image_size),
                             retries=0, episodes=0)
        self.env = _ExportEnv(env)
        self._episodes = []

    def finish(self, index: int, result) -> None:
        """Stores the episode just run (``result``: its ``EpisodeResult``)."""
        from harness.lerobot import SourceEpisode
        from tasks.demos import write_episode
        rec = self.env._rec
        if rec is None:                   # the runner never reset the env: nothing to store
            return
        rec.finish()
        self.env._rec = None
        name = f"episode_{index:03d}"
        write_episode(self._f.create_group(name), rec, self.env._env, int(result.seed))
        self._episodes.append(SourceEpisode(self._path, name, {
            "method": self.method, "success": bool(result.success), "failure": str(result.failure),
            "eval_episode": int(index)}))

    def close(self, write: bool = True) -> dict | None:
        """Writes the dataset (``write``) and removes the temporary demo file."""
        from harness.lerobot import write_dataset
        self.env._env.watch(None)
        try:
            self._f.attrs.update(num=len(self._episodes), episodes=len(self._episodes))
            self._f.close()
            if not write or not self._episodes:
                return None
            return write_dataset(self._episodes, self.out_dir, source="eval",
                                 card_note=f"Method: `{self.method}`.")
        finally:
            if self._f.id.valid:
                self._f.close()
            shutil.rmtree(self._tmp, ignore_errors=True)
