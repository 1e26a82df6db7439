"""Evaluation of a runner on a task's episodes (the same protocol for every method)."""
from __future__ import annotations

import sys
import time

from tasks.base import episode_arm, episode_seed


def evaluate(runner, task: str, episodes: int, split: str = "test", seed: int | None = None, *,
             fas: bool = False, nsv: bool = False, appearance: str | None = None, spawn: str = "official",
             cameras=None, image_size: int = 128, max_steps: int | None = None, progress: bool = True,
             episode_range: tuple[int, int] | None = None, sim: str = "pybullet",
             video_dir: str | None = None, video_episodes: int = 0, video_voxels: bool = True) -> dict:
    """Runs ``episodes`` episodes: the first half favour the left arm, the second half the right
    (FAS: all right); each episode's record has the env's ``waypoint_miss()`` (its distances to the
    expert's waypoints, a diagnostic read after the episode). Episode i's seed is
    ``split_seed * 100000 + i``. ``episode_range`` (start, stop) runs just those of the ``episodes`` (a shard); seeds and arms are the same as in a full run.
    ``video_dir`` with ``video_episodes`` K > 0: MP4s of K of the episodes run, failures first
    (harness/video.py; keyframe voxel methods also their crop grids unless ``video_voxels`` is
    False); the result's ``videos`` lists them."""
    from tqdm import tqdm

    from methods.runner import EpisodeResult
    from tasks.env import BimanualEnv
    from tasks.scene import CAMERA_NAMES

    env = BimanualEnv(task, fas=fas, nsv=nsv, appearance=appearance, spawn=spawn, cameras=cameras or CAMERA_NAMES,
                      image_size=image_size, sim=sim)
    keeper = None
    if video_dir and video_episodes > 0:
        from harness.video import RecordingEnv, VideoKeeper
        keeper, run_env = VideoKeeper(video_episodes), RecordingEnv(env, runner)
    else:
        run_env = env
    per = []
    start, stop = episode_range or (0, episodes)
    if not 0 <= start <= stop <= episodes:
        raise ValueError(f"episode_range: {episode_range} is not within the {episodes} episodes")
    bar = tqdm(range(start, stop), desc=f"eval {runner.name} {task}", unit="ep", disable=not progress, file=sys.stderr)
    try:
        for i in bar:
            arm = episode_arm(i, episodes, fas)
            r = runner.run_episode(run_env, episode_seed(split, i, seed), acting_arm=arm, max_steps=max_steps)
            if not isinstance(r, EpisodeResult):
                raise TypeError(f"{type(runner).__name__}.run_episode returned {type(r).__name__}, "
                                f"not methods.runner.EpisodeResult")
            if keeper is not None:
                keeper.offer(run_env.finish(i, r))
            per.append({**r.as_record(), "waypoint_miss": env.waypoint_miss()})
            bar.set_postfix(success=f"{sum(p['success'] for p in per)}/{len(per)}")
    finally:
        env.close()
    videos = []
    if keeper is not None:
        from harness.video import write_videos
        t_video = time.perf_counter()
        videos = write_videos(keeper, video_dir, task=task, method=runner.name, runner=runner, voxels=video_voxels)
        video_s = time.perf_counter() - t_video
    out = {"task": task, "method": runner.name, "split": split, "episodes": episodes, "sim": sim,
           "success_rate": (sum(p["success"] for p in per) / len(per)) if per else 0.0,
           "per_episode": [{k: p[k] for k in ("seed", "acting_arm", "success", "failure", "steps", "keyframes", "waypoint_miss")
                            if k in p}
                           for p in per]}
    if keeper is not None:
        out.update(videos=videos, video_write_s=video_s)
    return out
