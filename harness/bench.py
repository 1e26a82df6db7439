"""``python -m harness bench sim|perception|harness|train``: throughput figures, each beside a reference
measured in the same run (ManiSkill-style tables)."""
from __future__ import annotations

import os
import tempfile
import time

import numpy as np


def _rate(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - t)


def _sim_measures(sim: str, quick: bool) -> dict[str, float]:
    """Throughputs of one simulator backend on open_drawer: physics, 3-camera observations with the
    simplified and the detailed meshes (after one warm-up picture: SAPIEN's first compiles its
    pipelines), verified IK, and a recorded demo beside the same expert episode unrecorded."""
    from tasks.demos import DemoSpec, record_demos
    from tasks.env import BimanualEnv, run_expert
    from tasks.robot import GRASP_LINK, HOME, LOWER, UPPER

    n = 10 if quick else 30
    out: dict[str, float] = {}
    env = BimanualEnv("open_drawer", seed=0, acting_arm="left", sim=sim)
    env.reset()
    out["physics"] = _rate(lambda: env.scene.sim.step(1), n * 40)
    env.observe().rendered()
    out["obs"] = _rate(lambda: env.observe().rendered(), n)
    kin = env.scene.arms["left"].kin
    target = kin.fk(HOME)
    rng = np.random.default_rng(0)
    goals = [(target[0] + rng.uniform(-0.1, 0.1, 3), target[1]) for _ in range(n * 10)]
    it = iter(goals)
    out["ik"] = _rate(lambda: kin.ik(*next(it), HOME), len(goals))
    it2 = iter(goals)
    out["ik_raw"] = _rate(lambda: kin.model.solve(GRASP_LINK, *next(it2), HOME, HOME, LOWER, UPPER), len(goals))
    env.close()
    env_d = BimanualEnv("open_drawer", seed=0, acting_arm="left", detailed_visuals=True, sim=sim)
    env_d.reset()
    env_d.observe().rendered()
    out["obs_detailed"] = _rate(lambda: env_d.observe().rendered(), max(3, n // 3))
    env_d.close()
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        k = 1 if quick else 2
        record_demos(DemoSpec(task="open_drawer", num=k, sim=sim), d, progress=False)
        out["per_demo"] = (time.perf_counter() - t) / k
    t = time.perf_counter()
    env = BimanualEnv("open_drawer", seed=0, acting_arm="left", sim=sim)
    env.reset()
    run_expert(env)
    env.close()
    out["expert_only"] = time.perf_counter() - t
    return out


SIM_METRICS = (("physics", "physics steps/s (240 Hz, both arms + cabinet)"),
               ("obs", "3-camera 128x128 observations/s (simplified meshes)"),
               ("obs_detailed", "3-camera 128x128 observations/s (detailed meshes)"),
               ("ik", "IK solves/s (verified, <2 mm)"),
               ("per_demo", "seconds per recorded demo (open_drawer, 3 cameras)"))


def bench_sim(quick: bool = False, sim: str = "pybullet") -> dict:
    """PyBullet alone: each figure beside a reference of the same run (the detailed meshes, a raw
    IK solve, the expert episode unrecorded). Another backend: each of its figures beside
    PyBullet's, measured in the same run."""
    ours = _sim_measures(sim, quick)
    if sim == "pybullet":
        rows = [(SIM_METRICS[0][1], ours["physics"], None, None),
                ("3-camera 128x128 observations/s", ours["obs"], ours["obs_detailed"],
                 "pybullet_data's detailed visual meshes"),
                (SIM_METRICS[3][1], ours["ik"], ours["ik_raw"], "one raw IK solve of the model, unverified"),
                (SIM_METRICS[4][1], ours["per_demo"], ours["expert_only"], "the same expert episode without recording")]
        target = ">= 40 three-camera 128x128 observations/s on one core"
    else:
        ref = _sim_measures("pybullet", quick)
        rows = [(f"{label} [{sim}]", ours[k], ref[k], "pybullet, same run") for k, label in SIM_METRICS]
        target = (f"{sim}'s 3-camera rate >= pybullet's with the same meshes, and >= 20 observations/s with "
                  "the simplified meshes")
    return {"what": "sim", "sim": sim, "rows": [dict(metric=m, value=v, reference=r, reference_is=ri)
                                                for m, v, r, ri in rows], "target": target}


def bench_perception(quick: bool = False) -> dict:
    import torch

    from methods.perception.bench import bench_voxelize
    torch.set_num_threads(1)
    r = bench_voxelize(repeats=5 if quick else 20)
    rows = _perception_rows(r) + _detection_rows(3 if quick else 10)
    return {"what": "perception", "raw": r, "rows": rows,
            "target": "50^3 voxelization under 5 ms on one CPU core"}


def _detection_rows(repeats: int) -> list[dict]:
    """Latency of one detection on a rendered open_drawer scene per weight-free detector.
    owlvit_sam / owlvit need local weights (detector_config) and are timed only when given."""
    from methods.perception import make_detector
    from methods.perception.detection import TASK_QUERY
    from tasks.env import BimanualEnv
    env = BimanualEnv("open_drawer", seed=0, acting_arm="left")
    obs, _ = env.reset()
    rows = []
    try:
        for name in ("ground_truth", "sim_mask", "sim_box"):
            det = make_detector(name, stand_in=env.stand_in)
            det.detect(obs, TASK_QUERY["open_drawer"])
            t = time.perf_counter()
            for _ in range(repeats):
                det.detect(obs, TASK_QUERY["open_drawer"])
            rows.append(dict(metric=f"detect latency, {name} (ms)", value=(time.perf_counter() - t) / repeats * 1e3,
                             reference=None, reference_is="owlvit_sam needs local weights: not timed here"))
    finally:
        env.close()
    return rows


def _perception_rows(r: dict) -> list[dict]:
    ref = "plain numpy, same run"
    rows = [dict(metric="fuse 3 x 128 x 128 RGB-D into a world cloud (ms)", value=r["fuse_ms"]["torch"],
                 reference=r["fuse_ms"]["numpy"], reference_is=ref)]
    for v, d in r["sizes"].items():
        rows.append(dict(metric=f"voxelize into {v}^3 (ms)", value=d["voxelize_ms"]["torch"],
                         reference=d["voxelize_ms"]["numpy"], reference_is=ref))
        rows.append(dict(metric=f"fuse + voxelize {v}^3 (ms)", value=d["total_ms"]["torch"],
                         reference=d["total_ms"]["numpy"], reference_is=ref))
    return rows


def method_bench_rows(kind: str) -> list[tuple]:
    """(method, row) for every row of ``kind`` the registered methods declare (``Runner.bench_rows``)."""
    from methods.runner import get_runner, known_methods
    return [(name, row) for name in known_methods() for row in get_runner(name).bench_rows() if row.kind == kind]


def _row_in_subprocess(method: str, kwargs: dict) -> dict:
    """One training row in a fresh process, so its peak memory is its own."""
    import json
    import subprocess
    import sys
    code = ("import json; from methods.runner import get_runner; "
            f"print('@@' + json.dumps(get_runner({method!r}).bench_train(**{kwargs!r})))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800)
    for line in r.stdout.splitlines():
        if line.startswith("@@"):
            return json.loads(line[2:])
    return {"error": (r.stderr.strip().splitlines() or ["failed"])[-1]}


def bench_train(quick: bool = False) -> dict:
    """Training iterations/s and peak memory per method and model size (the rows each method
    declares), each row in its own process; a row naming a ``reference`` row gets that row's
    figure beside its own (VoxAct-B's 50^3 beside the 100^3 Bimanual PerActs)."""
    import torch
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    rows, ref_of = [], {}
    for dev in devices:
        for method, row in method_bench_rows("train"):
            if (quick and row.paper_size) or (dev == "cuda" and not row.gpu):
                continue
            metric = f"{row.label} [{dev}] iterations/s"
            if row.reference:
                ref_of[metric] = f"{row.reference} [{dev}] iterations/s"
            r = _row_in_subprocess(method, {**row.kwargs, **({"device": dev} if row.gpu else {})})
            if "error" in r:
                rows.append(dict(metric=metric, value=float("nan"), reference=None,
                                 reference_is=f"failed: {r['error']}"))
                continue
            rows.append(dict(metric=metric, value=r["iterations_per_s"], reference=None,
                             reference_is=f"batch {r.get('batch_size')}, {r.get('parameters', 0) / 1e6:.1f}M params, "
                                          f"peak RSS {r.get('peak_rss_mb', 0):.0f} MB"
                                          + (f", peak CUDA {r['peak_cuda_mb']:.0f} MB" if "peak_cuda_mb" in r else "")
                                          + (f", {r['chunk_latency_ms']:.0f} ms/chunk" if "chunk_latency_ms" in r else "")
                                          + (f", {r['predict_latency_ms']:.0f} ms/keyframe" if "predict_latency_ms" in r else ""),
                             raw=r))
    by_metric = {r["metric"]: r for r in rows}
    for metric, ref in ref_of.items():
        own, other = by_metric.get(metric), by_metric.get(ref)
        if own and other and own["value"] == own["value"] and other["value"] == other["value"]:
            own["reference"] = other["value"]
            own["reference_is"] += f"; reference: {ref.rsplit(' [', 1)[0]}, same run"
    return {"what": "train", "rows": rows,
            "target": "the paper implies ~5.7 it/s at batch 1 on an RTX 3080 for VoxAct-B and ~5x slower for PerActs"}


def run(what: str, quick: bool = False, sim: str = "pybullet", method: str | None = None) -> dict:
    if what == "sim":
        return bench_sim(quick, sim)
    if what == "profile":
        return bench_profile(quick, method)
    if what == "video":
        return bench_video(quick)
    return {"perception": bench_perception, "harness": bench_harness, "train": bench_train}[what](quick)


def format_table(res: dict) -> str:
    lines = [f"{'metric':<55} {'ours':>10} {'reference':>10}  reference is"]
    for r in res["rows"]:
        ref = "" if r["reference"] is None else f"{r['reference']:.3g}"
        lines.append(f"{r['metric']:<55} {r['value']:>10.3g} {ref:>10}  {r['reference_is'] or ''}")
    lines.append(f"target: {res['target']}")
    return "\n".join(lines)


def bench_harness(quick: bool = False) -> dict:
    """The harness's own cost per stage and the speed-up of 2 Ray workers over 1, in one run.

    One local Ray (2 CPUs). The same evaluation-bound sweep (the scripted expert's test episodes,
    sharded at the spec's default ``evaluation.shard_episodes``) runs into fresh run folders: with
    each stage asking for 2 CPUs (one worker at a time) and asking for 1 (two workers); then, as the
    same-run reference, unsharded on two workers. Two workers are warmed first and the 2-worker
    passes run right after (during a 1-worker pass Ray retires the idle second worker, and a
    2-worker pass after it paid ~2.5 s of a cold worker's start, measured). Overhead per stage =
    the driver's time from submit to record written, minus the workers' own compute time, in the
    1-worker pass (no queueing there)."""
    import os
    import shutil

    import ray

    from harness.sweep.cluster import start_ray
    from harness.sweep.execute import Sweep
    from harness.sweep.plan import build_plan
    from harness.sweep.spec import Evaluation
    from harness.sweep.load import validate_doc
    from harness.sweep.store import Store

    cells, episodes = (4, 4) if quick else (8, 6)
    per_shard = 2 if quick else Evaluation.model_fields["shard_episodes"].default
    root = tempfile.mkdtemp(prefix="hb", dir="/tmp")
    try:
        store0 = Store(os.path.join(root, "w"))
        start_ray(store0, None, 2)
        try:
            passes = {}
            # warm-up (two workers, other seeds); 2 workers; 2 workers, one stage per cell; 1 worker
            for name, cpus, shard in (("warm", 1, per_shard), ("two", 1, per_shard), ("two_unsharded", 1, 0),
                                      ("one", 2, per_shard)):
                doc = {"name": f"bench_{name}",
                       "grid": {"tasks": ["open_drawer"], "methods": [{"name": "expert"}], "demos": [1],
                                "seeds": list(range(100, 102)) if name == "warm" else list(range(cells)),
                                "variations": [{"cameras": ["front"]}]},
                       "evaluation": {"val_episodes": 0, "test_episodes": 2 if name == "warm" else episodes,
                                      "image_size": 32, "shard_episodes": shard},
                       "resources": {"test": {"cpus": cpus}}}
                plan = build_plan(validate_doc(doc))
                store = Store(os.path.join(root, name))
                t = time.perf_counter()
                Sweep(plan, store, progress=False).run()
                wall = time.perf_counter() - t
                recs = list(store.all_records().values())
                tests = [r for r in recs if r["stage"] == "test"]
                assert len(tests) == len(plan.cells), f"{len(tests)} of {len(plan.cells)} test stages finished"
                work = [r for r in recs if r["stage"] == "shard"] or tests    # what the workers ran
                passes[name] = {"wall_s": wall, "stages": len(work), "stage_s": [r["stage_s"] for r in work],
                                "compute_s": [r["wall_s"] for r in work]}
        finally:
            ray.shutdown()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    passes.pop("warm")
    one, two, ref = passes["one"], passes["two"], passes["two_unsharded"]
    work = {k: sum(p["compute_s"]) for k, p in passes.items()}
    over = one["wall_s"] - work["one"]
    frac = over / one["wall_s"]
    n = one["stages"]
    rows = [
        dict(metric="harness overhead per stage (ms)", value=1000 * over / n,
             reference=1000 * work["one"] / n, reference_is="a stage's own compute, same run"),
        dict(metric="harness overhead (% of stage time)", value=100 * frac, reference=2.0, reference_is="target"),
        dict(metric=f"sweep of {cells} eval-bound cells in {n} stages, 1 worker (s)", value=one["wall_s"],
             reference=work["one"], reference_is="its stages' compute, summed"),
        dict(metric="same sweep, 2 workers (s)", value=two["wall_s"], reference=work["two"] / 2,
             reference_is=f"ideal: its stages' compute ({work['two']:.2f} s) / 2"),
        dict(metric=f"same sweep unsharded ({ref['stages']} stages), 2 workers (s)", value=ref["wall_s"],
             reference=work["two_unsharded"] / 2,
             reference_is=f"ideal: its stages' compute ({work['two_unsharded']:.2f} s) / 2"),
        dict(metric="speed-up of 2 workers over 1", value=one["wall_s"] / two["wall_s"], reference=1.8,
             reference_is="target"),
        dict(metric="speed-up of 2 workers over 1, unsharded", value=one["wall_s"] / ref["wall_s"], reference=None,
             reference_is="same 1-worker pass (sharded)"),
        dict(metric="mean stage compute with 2 workers / with 1 (CPU contention)",
             value=(work["two"] / two["stages"]) / (work["one"] / n), reference=1.0, reference_is="no contention"),
    ]
    return {"what": "harness", "rows": rows, "raw": passes, "cells": cells, "episodes_per_cell": episodes,
            "shard_episodes": per_shard, "cpu_count": os.cpu_count(), "load_average": os.getloadavg(),
            "target": "overhead < 2% of stage time; speed-up >= 1.8x on 2 cores"}


# ------------------------------------------------------------------ where the time goes
# (bucket, how a profiled function is recognised: path fragment, function name)
TRAIN_BUCKETS = (("backward", ("", "run_backward")),
                 ("optimizer step", ("torch/optim/optimizer.py", "wrapper")),
                 ("batch building (incl. voxelization)", ("methods/", "batch")),
                 ("batch building (incl. voxelization)", ("methods/", "_batch")),
                 ("checkpoint saving", ("methods/checkpoint.py", "save_checkpoint")))
EVAL_BUCKETS = (("IK", ("tasks/robot.py", "ik_from")),
                ("rendering", ("tasks/sim/", "render")),
                ("physics steps", ("tasks/sim/", "step")),
                ("policy act (incl. perception)", ("methods/", "act")),      # Runner.act
                ("scene building (reset)", ("tasks/scene.py", "__init__")))


def _cumulative(stats, path: str, name: str) -> float:
    """Cumulative seconds of the functions matching (path, name) (cProfile counts a recursive
    function's time once, at its outermost call)."""
    total = 0.0
    for (file, _, fn), (_, _, _, ct, _) in stats.stats.items():
        builtin = not path and f"'{name}'" in fn        # a C function: "<method 'run_backward' of ...>"
        if builtin or (fn == name and path and path in file.replace("\\", "/")):
            total += ct
    return total


def _buckets(stats, buckets, total: float) -> list[tuple[str, float]]:
    got: dict[str, float] = {}
    for label, (path, name) in buckets:
        got[label] = got.get(label, 0.0) + _cumulative(stats, path, name)
    rest = total - sum(got.values())
    return [*got.items(), ("the rest (forward, loss, loop)" if buckets is TRAIN_BUCKETS else "the rest", rest)]


def bench_profile(quick: bool, method: str) -> dict:
    """A cpu-profile training run and evaluation episodes of one method under cProfile (one
    thread), with the time split into buckets: where a sweep's hours go."""
    import cProfile
    import pstats

    import torch

    from harness.evaluation.evaluate import evaluate
    from methods.runner import get_runner
    from tasks.demos import DemoSpec, record_demos
    torch.set_num_threads(1)
    cls = get_runner(method)
    steps, episodes = (30, 1) if quick else (200, 3)
    size = getattr(cls(profile="cpu").config, "image_size", 128)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        demos = record_demos(DemoSpec(task="open_drawer", num=2, image_size=size), d, progress=False)
        ckpts = {}
        for pol in cls.policies:
            runner = cls({"steps": steps, "checkpoint_every": steps}, profile="cpu")
            prof = cProfile.Profile()
            t = time.perf_counter()
            prof.enable()
            got = runner.train([demos], os.path.join(d, "ck"), policy=pol, progress=False)
            prof.disable()
            total = time.perf_counter() - t
            ckpts[pol] = got[pol][-1].path
            for label, s in _buckets(pstats.Stats(prof), TRAIN_BUCKETS, total):
                rows.append(dict(metric=f"train {pol}: {label} (% of {total / steps * 1000:.0f} ms a step)",
                                 value=100.0 * s / total, reference=s / steps * 1000, reference_is="ms a step"))
        runner = cls({}, profile="cpu")
        runner.load(ckpts)
        prof = cProfile.Profile()
        t = time.perf_counter()
        prof.enable()
        evaluate(runner, "open_drawer", episodes, image_size=size, progress=False)
        prof.disable()
        total = time.perf_counter() - t
        for label, s in _buckets(pstats.Stats(prof), EVAL_BUCKETS, total):
            rows.append(dict(metric=f"evaluation: {label} (% of {total / episodes:.1f} s an episode)",
                             value=100.0 * s / total, reference=s / episodes, reference_is="s an episode"))
    return {"what": "profile", "method": method, "rows": rows,
            "target": "the time of a cpu-profile training step and evaluation episode, by part "
                      f"({steps} steps on 2 demos, {episodes} episodes; buckets may nest: IK inside act)"}


# ------------------------------------------------------------------ videos
def bench_video(quick: bool = False) -> dict:
    """``harness bench video``: the wall time of an evaluation with videos beside the same
    evaluation without, in the same run (the same runner, episodes and seeds; the passes
    alternate and each keeps its fastest repetition). A video has a frame every
    ``evaluation.video_every`` control steps (2: three camera renders each) through every motion.
    Three kinds of episode: the scripted expert (keyframes through the executor), ACT (a joint
    action per control step) and VoxAct-B (keyframes, plus the crop grid of each prediction as
    orthographic views), the learned ones at their smoke profiles trained here on one demo. Videos
    of K=2 of the episodes (a sweep's ``evaluation.videos: 2``: the evaluation runs unrecorded,
    then replays its 2 kept episodes with the recorder, ``video_replay_s``) and of all of them
    (each recorded as it runs: the worst case). Per pass: the wall time, the replays' and the
    writing's (composing, H.264 encoding, PNGs) own times, and the frames written."""
    import tempfile
    import time

    from harness.evaluation.evaluate import evaluate
    from harness.sweep.stages import make_runner
    from tasks.demos import DemoSpec, record_demos

    episodes, reps, k = (3, 1, 2) if quick else (6, 2, 2)
    rows, raw = [], {}
    with tempfile.TemporaryDirectory(prefix="bench-video-") as root:
        runners = [("expert", make_runner("expert", "smoke", {}), 96, None)]
        for method, row in method_bench_rows("video"):
            size = row.kwargs["image_size"]
            demos = record_demos(DemoSpec(task="open_drawer", num=1, image_size=size),
                                 os.path.join(root, f"demos{size}"), progress=False)
            r = make_runner(method, "smoke", {})
            got = r.train([demos], os.path.join(root, method), progress=False)
            r.load({p: c[-1].path for p, c in got.items()})
            runners.append((method, r, size, row.kwargs.get("max_steps")))
        for method, runner, size, max_steps in runners:
            kinds = {"plain": (0, False), f"{k} videos": (k, False), "all videos": (episodes, False)}
            if runner.implements("voxel_grid"):
                kinds[f"{k} videos + crop-grid PNGs"] = (k, True)
            passes: dict[str, list[dict]] = {n: [] for n in kinds}
            order = list(kinds)
            for rep in range(reps):
                for name in (order if rep % 2 == 0 else order[::-1]):
                    n, vox = kinds[name]
                    vd = os.path.join(root, f"{method}-{len(passes[name])}-{name.replace(' ', '_')}") if n else None
                    t = time.perf_counter()
                    res = evaluate(runner, "open_drawer", episodes, "test", image_size=size, max_steps=max_steps,
                                   progress=False, video_dir=vd, video_episodes=n, video_voxels=vox)
                    passes[name].append({"wall_s": time.perf_counter() - t, "video_write_s": res.get("video_write_s", 0.0),
                                         "video_replay_s": res.get("video_replay_s", 0.0),
                                         "frames": sum(v["frames"] for v in res.get("videos", [])),
                                         "voxel_pngs": sum(len(v["voxels"]) for v in res.get("videos", []))})
            best = {n: min(p, key=lambda x: x["wall_s"]) for n, p in passes.items()}
            raw[method] = passes
            base = best["plain"]["wall_s"]
            rows.append(dict(metric=f"{method}: eval of {episodes} episodes, no video (s)", value=base, reference=None,
                             reference_is=None))
            for name in order[1:]:
                b = best[name]
                rows.append(dict(metric=f"{method}: overhead of {name} (%)", value=100 * (b["wall_s"] - base) / base,
                                 reference=None, reference_is=f"{b['wall_s']:.2f} s, {b['frames']} frames"
                                                              + (f", {b['voxel_pngs']} grids" if b["voxel_pngs"] else "")
                                                              + (f", replaying {b['video_replay_s']:.2f} s" if b["video_replay_s"] else "")
                                                              + f", writing {b['video_write_s']:.2f} s"))
                n_videos = kinds[name][0]
                rows.append(dict(metric=f"{method}: {name}: seconds a recorded episode adds", reference=None,
                                 value=(b["wall_s"] - base) / n_videos, reference_is=(
                                     f"{b['frames'] / n_videos:.0f} frames a video; an episode without video takes "
                                     f"{base / episodes:.2f} s")))
                rows.append(dict(metric=f"{method}: writing {name} (% of the eval without video)",
                                 value=100 * b["video_write_s"] / base, reference=10.0,
                                 reference_is="target (composing and encoding, measured inside the pass; the "
                                              "renders are in the episodes' and replays' time)"))
    return {"what": "video", "rows": rows, "raw": raw, "episodes": episodes, "repetitions": reps,
            "load_average": os.getloadavg(),
            "target": "video writing adds < 10% to an evaluation's wall time; recording costs only the K recorded episodes"}
