"""What a worker runs for one stage: plain functions (no Ray), called through the Runner API.

Each returns a small JSON-able dict; the driver writes the record. Paths in and out are absolute.
A training returns each checkpoint's SHA-256 (of the file's bytes) and the last row of the
runner's CSV training log (``methods.runner.train_log``: every column, as the runner wrote it);
an evaluation given the digests its checkpoints were trained with checks the files against them
before loading, so its record names the weights it ran.
"""
from __future__ import annotations

import csv
import hashlib
import math
import os
import time


def _threads(cpus: float) -> None:
    n = max(1, int(cpus))
    try:
        import torch
        torch.set_num_threads(n)
    except Exception:   # torch absent or already configured
        pass


def make_runner(method: str, profile: str, config: dict):
    from methods.runner import get_runner
    cls = get_runner(method)
    runner = cls({k: v for k, v in config.items() if k != "profile"}, profile=profile)
    check_device(runner)
    return runner


def check_device(runner) -> None:
    """A runner configured for CUDA runs on a GPU or not at all: a RuntimeError (one line) where
    Ray assigned the stage no GPU or torch sees no CUDA device, never a silent run on the CPU."""
    device = str(getattr(runner.config, "device", "cpu"))
    if not device.startswith("cuda"):
        return
    try:
        import ray
        ids = ray.get_gpu_ids() if ray.is_initialized() else None
    except Exception:   # noqa: BLE001 - Ray absent: not a sweep's worker
        ids = None
    if ids is not None and not ids:
        raise RuntimeError(f"device {device}: Ray assigned this stage no GPU (ask resources.<stage>.gpus >= 1, "
                           "or set the method's device to cpu)")
    import torch
    if not torch.cuda.is_available():
        given = "none" if ids is None else ", ".join(map(str, ids))
        raise RuntimeError(f"device {device}: torch sees no CUDA device here (GPUs Ray assigned: {given})")


def file_sha256(path: str) -> str:
    """The SHA-256 of a file's bytes, as 64 hex digits."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _logged_value(text: str):
    """A CSV cell as the number it spells (int, else finite float), else the text as written."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        x = float(text)
    except ValueError:
        return text
    return x if math.isfinite(x) else text


def last_logged(out_dir: str, policy: str) -> tuple[str | None, dict | None]:
    """(the training log's path, its last row: column -> value) for ``policy`` trained in
    ``out_dir``; (None, None) for a runner that writes no CSV log there, (path, None) for a log
    with no row yet."""
    from methods.runner import train_log
    path = train_log(out_dir, policy)
    if path is None:
        return None, None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return path, ({k: _logged_value(v) for k, v in rows[-1].items()} if rows else None)


def run_demos(spec: dict, out_dir: str, cpus: float = 1) -> dict:
    _threads(cpus)
    import h5py

    from tasks.demos import DemoSpec, arrays_sha256, record_demos
    t0 = time.perf_counter()
    path = record_demos(DemoSpec(**{**spec, "cameras": tuple(spec["cameras"])}), out_dir, progress=False)
    with h5py.File(path, "r") as f:
        info = {"episodes": int(f.attrs["episodes"]), "retries": int(f.attrs["retries"])}
    wall = time.perf_counter() - t0
    return {"path": path, **info, "arrays_sha256": arrays_sha256(path), "wall_s": wall}


def run_train(method: str, profile: str, config: dict, datasets: list[str], out_dir: str, policy: str,
              cpus: float = 1) -> dict:
    _threads(cpus)
    t0 = time.perf_counter()
    runner = make_runner(method, profile, config)
    os.makedirs(out_dir, exist_ok=True)
    # a stopped training of this stage (the same folder: the same stage id) goes on where it stopped
    extra = {"resume": True} if type(runner).resumable_training else {}
    from methods.resume import elapsed
    before = elapsed(out_dir, policy) if extra else 0.0     # the earlier segments of a stopped training
    got = runner.train(list(datasets), out_dir, policy=policy, progress=False, **extra)
    ckpts = [c for c in got.get(policy, [])]
    if not ckpts:
        raise RuntimeError(f"{method}.train(policy={policy!r}) saved no checkpoints")
    from methods.checkpoint import read_header
    log, last = last_logged(out_dir, policy)
    return {"checkpoints": [{"policy": c.policy, "step": int(c.step), "path": os.path.abspath(c.path),
                             "sha256": file_sha256(c.path)} for c in ckpts],
            "training": read_header(ckpts[-1].path)["training"], "train_log": log, "last_losses": last,
            "wall_s": time.perf_counter() - t0, **({"resumed_wall_s": before} if before else {})}


def run_eval(method: str, profile: str, config: dict, checkpoints: dict[str, str] | None, task: str,
             variation: dict, split: str, episodes: int, seed: int | None, image_size: int,
             cpus: float = 1, max_steps: int | None = None, episode_range: list[int] | None = None,
             videos: int = 0, video_dir: str | None = None, video_root: str | None = None,
             video_every: int | None = None, checkpoint_sha256: dict[str, str] | None = None,
             episode_timeout_s: float | None = None) -> dict:
    """``videos`` K > 0: MP4s of K of the episodes run (failures first) in ``video_dir``, a frame
    every ``video_every`` control steps; the result lists them with paths relative to
    ``video_root`` (the run folder). ``checkpoint_sha256`` (policy -> digest, from the training's
    record): a checkpoint file with other bytes is an error, not an evaluation. The result names the
    digests of the files loaded (``checkpoint_sha256``)."""
    _threads(cpus)
    from harness.evaluation.evaluate import evaluate
    t0 = time.perf_counter()
    digests = {p: file_sha256(path) for p, path in (checkpoints or {}).items()}
    for policy, want in (checkpoint_sha256 or {}).items():
        if digests[policy] != want:
            raise RuntimeError(f"checkpoint {checkpoints[policy]} ({policy}) is not the file its training recorded: "
                               f"sha256 {digests[policy]} where the train record has {want}")
    runner = make_runner(method, profile, config)
    runner.load(checkpoints or None)
    sim = variation["test_sim"] if split == "test" else variation["sim"]
    res = evaluate(runner, task, episodes, split, seed, fas=variation["fas"], nsv=variation["nsv"],
                   appearance=variation["appearance"], cameras=tuple(variation["cameras"]), image_size=image_size,
                   sim=sim,
                   max_steps=max_steps, progress=False, episode_range=tuple(episode_range) if episode_range else None,
                   video_dir=video_dir, video_episodes=videos if video_dir else 0, video_every=video_every,
                   episode_timeout_s=episode_timeout_s)
    out = {"episodes": res["per_episode"], "success_rate": res["success_rate"], "tags": runner.tags(), "sim": sim,
           "wall_s": time.perf_counter() - t0}
    if digests:
        out["checkpoint_sha256"] = digests
    if "videos" in res:
        from harness.evaluation.video import relative
        out.update(videos=[relative(v, video_root or video_dir) for v in res["videos"]],
                   video_write_s=res["video_write_s"], video_replay_s=res["video_replay_s"])
    return out


def run_detector(spec: dict, out_dir: str, cpus: float = 1) -> dict:
    """The learned detector of ``spec`` (a TrainSpec dict) trained in ``out_dir``; a stopped one
    of the same spec goes on from its resume file. Trains on one thread whatever ``cpus`` says (the
    same weights on every machine of a kind: methods/perception/learned.py)."""
    from harness.heartbeat import tick
    from methods.perception.learned import TrainSpec, train_detector
    t0 = time.perf_counter()
    # each rendered episode and every 100 steps: a sign of life for the sweep's stall check
    rec = train_detector(TrainSpec(**spec), out_dir, progress=lambda _msg: tick(), resume=True)
    path = os.path.join(out_dir, "detector.pt")
    return {"path": os.path.abspath(path), "sha256": file_sha256(path), "training": rec, "wall_s": time.perf_counter() - t0}


FUNCTIONS = {"demos": run_demos, "detector": run_detector, "train": run_train, "eval": run_eval}
