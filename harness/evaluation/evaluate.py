"""Evaluation of a runner on a task's episodes (the same protocol for every method)."""
from __future__ import annotations

import signal
import sys
import threading
import time
from contextlib import contextmanager

from harness.heartbeat import tick
from tasks.base import REPLACEMENT_MODES, episode_arm, episode_seed


class EpisodeTimeout(Exception):
    """An evaluation episode ran past its time limit."""


@contextmanager
def time_limit(seconds: float | None):
    """Raises EpisodeTimeout in the block once ``seconds`` have passed (None: no limit). A timer
    needs the main thread (a Ray task's, a command's); elsewhere the limit is not kept, and says so."""
    if not seconds:
        yield
        return
    if threading.current_thread() is not threading.main_thread():
        print(f"warning: an episode time limit ({seconds:g} s) needs the main thread; not kept here", file=sys.stderr)
        yield
        return

    def on_alarm(*_):
        raise EpisodeTimeout()
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def evaluate(runner, task: str, episodes: int, split: str = "test", seed: int | None = None, *,
             fas: bool = False, nsv: bool = False, appearance: str | None = None, spawn: str = "official",
             cameras=None, image_size: int = 128, max_steps: int | None = None, progress: bool = True,
             episode_range: tuple[int, int] | None = None, sim: str = "pybullet",
             video_dir: str | None = None, video_episodes: int = 0, video_voxels: bool = True,
             video_every: int | None = None, colours: str = "official", jar_replacement: str = "official",
             episode_timeout_s: float | None = None, export_dir: str | None = None) -> dict:
    """Runs ``episodes`` episodes: the first half favour the left arm, the second half the right
    (FAS: all right); each episode's record has the env's ``waypoint_miss()`` (its distances to the
    expert's waypoints, a diagnostic read after the episode). Episode i's seed is
    ``split_seed * 100000 + i``. ``episode_range`` (start, stop) runs just those of the ``episodes`` (a shard); seeds and arms are the same as in a full run.
    ``video_dir`` with ``video_episodes`` K > 0: MP4s of K of the episodes run, failures first, a
    frame every ``video_every`` control steps (harness/evaluation/video.py: K covering every episode run
    records them as they run, fewer are replayed after the evaluation, so only the K render; keyframe
    voxel methods also write their crop grids unless ``video_voxels`` is False); the result's
    ``videos`` lists them, ``video_replay_s`` and ``video_write_s`` what they cost.
    ``colours``: the objects' colours (``tasks.colours``). ``jar_replacement``: "official" re-places
    Open Jar's jar after the roles are chosen, as the official evaluation does (``tasks.env``);
    "fixed" leaves it where the demos' sampler put it (this project's earlier protocol).
    ``episode_timeout_s``: an episode still running after that many seconds ends as ``timeout``
    (a SIGALRM in the main thread: it interrupts Python, not a call into a simulator that never
    returns, which the sweep's stall limit covers).
    ``export_dir``: the episodes run, every camera at every control step, as a LeRobot dataset
    there (harness/evaluation/export.py; not with videos); the result's ``lerobot`` summarises it."""
    from tqdm import tqdm

    from methods.runner import EpisodeResult
    from tasks.env import BimanualEnv
    from tasks.scene import CAMERA_NAMES

    if jar_replacement not in REPLACEMENT_MODES:
        raise ValueError(f"jar_replacement: unknown mode {jar_replacement!r}; known: {', '.join(REPLACEMENT_MODES)}")
    env = BimanualEnv(task, fas=fas, nsv=nsv, appearance=appearance, spawn=spawn, cameras=cameras or CAMERA_NAMES,
                      image_size=image_size, sim=sim, colours=colours,
                      replace_after_roles=jar_replacement == "official")
    per = []
    start, stop = episode_range or (0, episodes)
    if not 0 <= start <= stop <= episodes:
        raise ValueError(f"episode_range: {episode_range} is not within the {episodes} episodes")
    record = bool(video_dir) and video_episodes > 0
    if record and export_dir:
        raise ValueError("export_dir: not with videos (both record through the env's one observer hook)")
    exporter = None
    if export_dir:
        from harness.evaluation.export import EvalExport
        exporter = EvalExport(env, export_dir, task=task, split=split, seed=seed, method=runner.name,
                              cameras=env.cameras, image_size=image_size, sim=sim,
                              variations=dict(fas=fas, nsv=nsv, appearance=appearance, spawn=spawn, colours=colours,
                                              jar_replacement=jar_replacement))
    if record:
        from harness.evaluation.video import VIDEO_EVERY, RecordingEnv, select_videos, write_episode
        every = VIDEO_EVERY if video_every is None else int(video_every)
    live = record and video_episodes >= stop - start        # every episode run is kept: record as they run
    videos, video_write_s, video_replay_s = [], 0.0, 0.0

    def run(i: int, on_env):
        ep_seed, arm = episode_seed(split, i, seed), episode_arm(i, episodes, fas)
        t = time.perf_counter()
        try:
            with time_limit(episode_timeout_s):
                r = runner.run_episode(on_env, ep_seed, acting_arm=arm, max_steps=max_steps)
        except EpisodeTimeout:
            return EpisodeResult(seed=ep_seed, acting_arm=arm or env.task.acting_arm, success=False, failure="timeout",
                                 steps=int(env.scene.timestep), wall_s=time.perf_counter() - t)
        if not isinstance(r, EpisodeResult):
            raise TypeError(f"{type(runner).__name__}.run_episode returned {type(r).__name__}, "
                            f"not methods.runner.EpisodeResult")
        return r

    def write(ep) -> None:
        nonlocal video_write_s
        t = time.perf_counter()
        videos.append(write_episode(ep, video_dir, task=task, method=runner.name, runner=runner, voxels=video_voxels))
        video_write_s += time.perf_counter() - t

    bar = tqdm(range(start, stop), desc=f"eval {runner.name} {task}", unit="ep", disable=not progress, file=sys.stderr)
    try:
        rec = RecordingEnv(env, runner, every) if live else None
        for i in bar:
            r = run(i, rec or (exporter.env if exporter else env))
            per.append({**r.as_record(), "waypoint_miss": env.waypoint_miss()})
            if exporter is not None:
                exporter.finish(i, r)
            tick()                               # a finished episode: the stage's sign of life
            if rec is not None:
                write(rec.finish(i, r))
            bar.set_postfix(success=f"{sum(p['success'] for p in per)}/{len(per)}")
        if rec is not None:
            rec.stop()
        if record and not live:     # the K to keep, failures first, run again with the recorder
            kept, _ = select_videos([{"episode": start + j, "success": p["success"]} for j, p in enumerate(per)],
                                    video_episodes)
            for k in kept:
                i, first = k["episode"], per[k["episode"] - start]
                t = time.perf_counter()
                rec = RecordingEnv(env, runner, every)
                try:
                    r = run(i, rec)
                    again = {**r.as_record(), "waypoint_miss": env.waypoint_miss()}
                finally:
                    rec.stop()
                ep = rec.finish(i, r)
                video_replay_s += time.perf_counter() - t
                same = all(again[f] == first[f] for f in ("seed", "acting_arm", "success", "failure", "steps",
                                                           "keyframes", "waypoint_miss"))
                ep.replay = {"matches": same, "evaluation_failure": first["failure"]}
                if not same:
                    print(f"warning: the video of {runner.name} episode {i} (seed {first['seed']}) is of a replay that "
                          f"ended otherwise ({r.failure}, {r.steps} steps) than the evaluation's run ({first['failure']}, "
                          f"{first['steps']} steps): the runner is not deterministic for an episode seed", file=sys.stderr)
                write(ep)
        lerobot = exporter.close() if exporter is not None else None
        exporter = None
    finally:
        if exporter is not None:            # an exception: no dataset, no temporary file left
            exporter.close(write=False)
        env.close()
    out = {"task": task, "method": runner.name, "split": split, "episodes": episodes, "sim": sim,
           "colours": colours, "jar_replacement": jar_replacement,
           "success_rate": (sum(p["success"] for p in per) / len(per)) if per else 0.0,
           "per_episode": [{k: p[k] for k in ("seed", "acting_arm", "success", "failure", "steps", "keyframes", "waypoint_miss")
                            if k in p}
                           for p in per]}
    if export_dir:
        out["lerobot"] = lerobot
    if record:
        out.update(videos=sorted(videos, key=lambda v: v["episode"]), video_write_s=video_write_s,
                   video_replay_s=video_replay_s)
    return out
