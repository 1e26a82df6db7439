"""The commands of ``python -m harness`` (the parser is harness/cli.py)."""
from __future__ import annotations

import json
import os
import sys

from harness.errors import InputError, method_class
from harness.inputs import check_common, comma_list, writable_dir
from harness.schema import episode_outcome, failure_counts, waypoint_miss_summary
from harness.text import fmt_duration, parse_duration


# ------------------------------------------------------------------ eval --checkpoint
def parse_checkpoints(items: list[str] | None, policies: tuple[str, ...], method: str) -> dict[str, str] | None:
    if not items:
        if policies:
            raise InputError(f"--checkpoint: method {method} needs a checkpoint for "
                             f"{', '.join(policies)} (--checkpoint POLICY=PATH)")
        return None
    if not policies:
        raise InputError(f"--checkpoint: method {method} loads no checkpoints")
    out: dict[str, str] = {}
    for it in items:
        pol, sep, path = it.partition("=")
        if not sep:
            if len(policies) != 1:
                raise InputError(f"--checkpoint: {method} has policies {', '.join(policies)}; "
                                 f"name each as POLICY=PATH")
            pol, path = policies[0], it
        if pol not in policies:
            raise InputError(f"--checkpoint: unknown policy {pol!r} for {method}; known: {', '.join(policies)}")
        if pol in out:
            raise InputError(f"--checkpoint: policy {pol!r} given twice")
        if not os.path.isfile(path):
            raise InputError(f"--checkpoint: {path!r} does not exist")
        out[pol] = path
    missing = [p for p in policies if p not in out]
    if missing:
        raise InputError(f"--checkpoint: no checkpoint for {', '.join(missing)} ({method} needs "
                         f"{', '.join(policies)})")
    return out


def load_checkpoints(runner, items: list[str] | None) -> None:
    from methods.checkpoint import CheckpointError
    ck = parse_checkpoints(items, tuple(runner.policies), runner.name)
    try:
        runner.load(ck)
    except CheckpointError as e:
        raise InputError(f"--checkpoint: {e}") from None


# ------------------------------------------------------------------ demos, eval, show, keyframe-error, bench
def cmd_demos(args) -> int:
    from tasks.demos import DemoSpec, record_demos
    cams = check_common(args)
    if args.num <= 0:
        raise InputError(f"--num must be positive, got {args.num}")
    writable_dir(args.out, "--out")
    spec = DemoSpec(task=args.task, split=args.split, num=args.num, seed=args.seed, fas=args.fas, nsv=args.nsv,
                    appearance=args.appearance, spawn=args.spawn, cameras=cams, image_size=args.image_size,
                    sim=args.sim, colours=args.colours)
    path = record_demos(spec, args.out)
    import h5py
    with h5py.File(path, "r") as f:
        print(f"wrote {path}: {f.attrs['episodes']} episodes, {f.attrs['retries']} expert retries")
    return 0


def cmd_eval(args) -> int:
    from harness.evaluate import evaluate
    cams = check_common(args)
    if args.episodes <= 0:
        raise InputError(f"--episodes must be positive, got {args.episodes}")
    cls = method_class(args.method)
    config = {"skip": args.expert_skip} if args.expert_skip else {}
    if args.expert_skip and cls.name != "expert":
        raise InputError("--expert-skip: only the expert method has waypoints to skip")
    from methods.config import ConfigError
    try:
        runner = cls(config, profile=args.profile)
    except ConfigError as e:
        raise InputError(f"--profile: {e}") from None
    k = args.episodes if args.video_episodes is None else args.video_episodes
    if args.video is not None:
        if k <= 0:
            raise InputError(f"--video-episodes must be positive, got {k}")
        writable_dir(args.video, "--video")
        if args.video_every is not None and args.video_every < 1:
            raise InputError(f"--video-every must be a positive number of control steps, got {args.video_every}")
    elif args.video_episodes is not None:
        raise InputError("--video-episodes: give --video DIR too")
    elif args.video_every is not None:
        raise InputError("--video-every: give --video DIR too")
    load_checkpoints(runner, args.checkpoint)
    res = evaluate(runner, args.task, args.episodes, args.split, args.seed, fas=args.fas, nsv=args.nsv,
                   appearance=args.appearance, spawn=args.spawn, cameras=cams, image_size=args.image_size,
                   progress=not args.json, sim=args.sim, video_dir=args.video, video_episodes=k if args.video else 0,
                   video_voxels=not args.video_no_voxels, video_every=args.video_every, colours=args.colours,
                   jar_replacement=args.jar_replacement)
    if args.expert_skip:
        res["method"] = f"{res['method']} (skip {args.expert_skip})"
    res["failures"] = failure_counts(res["per_episode"])
    res["tags"] = runner.tags()
    if args.json:
        print(json.dumps(res, default=str))
    else:
        print(f"{'episode':>7} {'seed':>10} {'acting':>6} {'success':>7} {'steps':>5} {'far miss A/S cm':>15}  outcome")
        for i, p in enumerate(res["per_episode"]):
            far = {r: 100 * max(d) for r, d in p["waypoint_miss"].items() if d}
            far_text = f"{far.get('acting', float('nan')):.1f}/{far.get('stabilizing', float('nan')):.1f}"
            print(f"{i:>7} {p['seed']:>10} {p['acting_arm']:>6} {str(p['success']):>7} {p['steps']:>5} {far_text:>15}  "
                  f"{episode_outcome(p)}")
        print(f"{res['method']} on {res['task']} ({res['split']}): {res['success_rate'] * 100:.1f}% "
              f"over {res['episodes']} episodes")
        print("outcomes: " + ", ".join(f"{k} {n}" for k, n in res["failures"].items()))
        print("waypoint miss (cm, the median per expert waypoint, in the expert's order): " + ", ".join(
            f"{role} " + "/".join(f"{100 * m:.1f}" for m in ms)
            for role, ms in waypoint_miss_summary(res["per_episode"]).items()))
        for v in res.get("videos", []):
            print(f"video: {v['video']} (episode {v['episode']}, {episode_outcome(v)}, {v['frames']} frames at "
                  f"{v['fps']:g} fps" + (f", {len(v['voxels'])} voxel grids" if v["voxels"] else "")
                  + (", replayed" + ("" if v["replay_matches"] else f": the evaluation's run ended "
                                     f"{v['evaluation_failure']}") if v.get("replayed") else "") + ")")
    return 0


def cmd_show(args) -> int:
    from methods.perception.detection import DETECTORS
    from methods.perception.show import show
    from tasks.registry import TASK_NAMES
    if args.task not in TASK_NAMES:
        raise InputError(f"--task: unknown task {args.task!r}; known: {', '.join(TASK_NAMES)}")
    if args.detector not in DETECTORS:
        raise InputError(f"--detector: unknown detector {args.detector!r}; known: {', '.join(DETECTORS)}")
    if args.alpha is not None and not 0 < args.alpha <= 1:
        raise InputError(f"--alpha must be in (0, 1], got {args.alpha}")
    if args.voxel_size <= 0:
        raise InputError(f"--voxel-size must be positive, got {args.voxel_size}")
    writable_dir(args.out, "--out")
    for p in show(args.task, args.seed, args.out, alpha=args.alpha, detector=args.detector, voxel_size=args.voxel_size,
                  sim=args.sim):
        print(p)
    return 0


def cmd_keyframe_error(args) -> int:
    from harness.spec import parse_override
    from methods.checkpoint import CheckpointError
    from methods.config import ConfigError
    cls = method_class(args.method)
    if not cls.implements("keyframe_errors"):
        raise InputError(f"--method: {cls.name} predicts no keyframes to compare")
    if args.policy not in cls.policies:
        raise InputError(f"--policy: unknown policy {args.policy!r} for {cls.name}; known: {', '.join(cls.policies)}")
    for d in args.demos:
        if not os.path.isfile(d):
            raise InputError(f"demos: no such file {d!r}")
    try:
        runner = cls(dict(parse_override(o) for o in args.option), profile=args.profile)
        runner.load_policy(args.policy, args.checkpoint)
    except ConfigError as e:
        raise InputError(f"--option: {e}") from None
    except CheckpointError as e:
        raise InputError(f"--checkpoint: {e}") from None
    try:
        s = runner.keyframe_errors(args.policy, args.demos, progress=not args.json)
    except (OSError, KeyError, ValueError) as e:
        raise InputError(f"demos: {e}") from None
    if args.json:
        print(json.dumps(s))
    else:
        print(f"{cls.name}/{args.policy} on {s['samples']} keyframe samples: next-best voxel "
              f"{s['translation_cm_mean']:.2f} cm mean, {s['translation_cm_median']:.2f} cm median from the expert's "
              f"({s['within_1cm'] * 100:.0f}% within 1 cm, {s['within_2cm'] * 100:.0f}% within 2 cm); rotation "
              f"{s['rotation_deg_median']:.1f} deg median; open {s['open_accuracy'] * 100:.0f}%, "
              f"collide {s['collide_accuracy'] * 100:.0f}% right")
        print("keyframe  samples  voxel error (cm)  within 2 cm  rotation (deg)  open  collide")
        for k in s["per_keyframe"]:
            print(f"{k['keyframe']:>8}  {k['samples']:>7}  {k['translation_cm_mean']:>16.2f}  {k['within_2cm']:>10.0%}"
                  f"  {k['rotation_deg_median']:>14.1f}  {k['open_accuracy']:>4.0%}  {k['collide_accuracy']:>7.0%}")
    return 0


def cmd_render(args) -> int:
    """The same episode on each simulator, its cameras side by side, and where each object's
    segmentation lands in the front camera."""
    from tasks.registry import TASK_NAMES
    from tasks.sim import BACKENDS
    from tasks.stats import render_side_by_side
    if args.task not in TASK_NAMES:
        raise InputError(f"--task: unknown task {args.task!r}; known: {', '.join(TASK_NAMES)}")
    sims = comma_list(args.sims, list(BACKENDS), "--sims", "simulator")
    if args.image_size <= 0:
        raise InputError(f"--image-size must be positive, got {args.image_size}")
    if not args.out.endswith(".png"):
        raise InputError(f"--out: a .png path, got {args.out!r}")
    writable_dir(os.path.dirname(os.path.abspath(args.out)), "--out")
    if args.seeds is not None:
        from tasks.stats import object_sheet
        try:
            seeds = [int(x) for x in args.seeds.split(",") if x]
        except ValueError:
            raise InputError(f"--seeds: comma-separated integers, got {args.seeds!r}") from None
        if not seeds or any(x < 0 for x in seeds):
            raise InputError(f"--seeds: one or more non-negative seeds, got {args.seeds!r}")
        res = object_sheet(args.task, seeds, sims, args.out, image_size=args.image_size)
        if args.json:
            print(json.dumps(res))
        else:
            print(f"wrote {args.out}: " + ", ".join(f"seed {p['seed']} {p['colour']}" for p in res["panels"]))
        return 0
    res = render_side_by_side(args.task, args.seed, sims, args.out, image_size=args.image_size)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"wrote {args.out}")
        for sim, cents in res["centroids_px"].items():
            print(f"{sim}: front-camera centroids (u, v) " + ", ".join(f"{k} {v}" for k, v in cents.items()))
        if "centroid_shift_px" in res:
            print("shift between them (px): " + ", ".join(f"{k} {v}" for k, v in res["centroid_shift_px"].items()))
    return 0


def cmd_bench(args) -> int:
    from harness import bench
    if args.what == "detection":
        return cmd_bench_detection(args)
    for flag, value in (("--task", args.task), ("--seeds", args.seeds), ("--detector", args.detector)):
        if value is not None:
            raise InputError(f"{flag}: only bench detection takes it")
    if args.sim != "pybullet" and args.what != "sim":
        raise InputError("--sim: only bench sim takes it")
    if args.method is not None and args.what != "profile":
        raise InputError("--method: only bench profile takes it")
    if args.what == "profile":
        if args.method is None:
            raise InputError("--method: bench profile needs the method to profile (a registered name that trains)")
        if not method_class(args.method).trains():
            raise InputError(f"--method: {args.method} trains nothing to profile")
    res = bench.run(args.what, quick=args.quick, sim=args.sim, method=args.method)
    print(json.dumps(res) if args.json else bench.format_table(res))
    return 0


def cmd_bench_detection(args) -> int:
    """The detector on the first observation of seeds 0..N-1: centroid error against the
    simulator's object position and arm-role agreement with the task's label."""
    from methods.perception.detection import DETECTORS
    from tasks.registry import TASK_NAMES
    if args.task is None:
        raise InputError("--task: bench detection needs a task (--task TASK)")
    if args.task not in TASK_NAMES:
        raise InputError(f"--task: unknown task {args.task!r}; known: {', '.join(TASK_NAMES)}")
    seeds = 40 if args.seeds is None else args.seeds
    if seeds <= 0:
        raise InputError(f"--seeds must be positive, got {seeds}")
    detector = args.detector or "sim_mask"
    if detector not in DETECTORS:
        raise InputError(f"--detector: unknown detector {detector!r}; known: {', '.join(DETECTORS)}")
    from methods.perception.detection import DetectorConfigError
    from methods.perception.roles import measure
    try:
        m = measure(args.task, range(seeds), detector=detector)
    except DetectorConfigError as e:
        raise InputError(f"--detector: {e}") from None
    import math

    import numpy as np
    yaw = [float(y) for y in m["yaw_errors"] if not math.isnan(float(y))]
    res = {"task": args.task, "detector": detector, "seeds": seeds,
           "centroid_error_cm_mean": m["mean_cm"], "centroid_error_cm_max": m["max_cm"],
           "roles_agree": int(m["agree"].sum()), "role_agreement": m["agreement"],
           "yaw_error_deg_mean": (sum(yaw) / len(yaw) * 180 / math.pi) if yaw else None,
           "auto_alpha": {"mean": float(np.nanmean(m["alphas"])), "min": float(np.nanmin(m["alphas"])),
                          "max": float(np.nanmax(m["alphas"])), "undetected": int(np.isnan(m["alphas"]).sum())},
           "command": f"python -m harness bench detection --task {args.task} --seeds {seeds} --detector {detector}"}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{detector} on {args.task}, first observation of seeds 0..{seeds - 1}: centroid error "
              f"{res['centroid_error_cm_mean']:.2f} cm mean / {res['centroid_error_cm_max']:.2f} cm max; "
              f"roles {res['roles_agree']}/{seeds}"
              + (f"; yaw {res['yaw_error_deg_mean']:.1f} deg mean" if res["yaw_error_deg_mean"] is not None else "")
              + f"; auto-alpha {res['auto_alpha']['mean']:.3f} mean ({res['auto_alpha']['min']:.3f}.."
                f"{res['auto_alpha']['max']:.3f})")
    return 0


# ------------------------------------------------------------------ layouts
def cmd_layouts(args) -> int:
    """What the spawn sampler drew for a split's episodes, beside the official ranges."""
    from tasks.registry import TASK_NAMES
    from tasks.stats import layout_stats
    if args.task not in TASK_NAMES:
        raise InputError(f"--task: unknown task {args.task!r}; known: {', '.join(TASK_NAMES)}")
    if args.episodes <= 0:
        raise InputError(f"--episodes must be positive, got {args.episodes}")
    if args.picture:
        writable_dir(os.path.dirname(os.path.abspath(args.picture)), "--picture")
    res = layout_stats(args.task, args.episodes, args.split, args.spawn, picture=args.picture,
                       jar_replacement=args.jar_replacement)
    res["command"] = (f"python -m harness layouts --task {args.task} --episodes {args.episodes} --split {args.split}"
                      + (f" --spawn {args.spawn}" if args.spawn != "official" else "")
                      + (f" --jar-replacement {args.jar_replacement}" if args.jar_replacement != "official" else ""))
    if args.json:
        print(json.dumps(res))
    else:
        ax, ay = res["area_sampled_m"]
        print(f"{args.task} ({args.split}, {args.episodes} episodes, spawn {args.spawn}): positions over "
              f"{ax:.3f} x {ay:.3f} m (x {res['position_min'][0]:+.3f}..{res['position_max'][0]:+.3f}, "
              f"y {res['position_min'][1]:+.3f}..{res['position_max'][1]:+.3f}); yaw {res['yaw_range'][0]:+.3f}.."
              f"{res['yaw_range'][1]:+.3f}; scale {res['scale_range'][0]:.3f}..{res['scale_range'][1]:.3f}; "
              f"{res['episodes_redrawn']:.0%} of episodes redrawn, {res['draws_rejected']:.0%} of draws rejected "
              f"({', '.join(f'{k} {v}' for k, v in sorted(res['redrawn_by'].items())) or 'none'})")
        print(f"object nearer the stabilizing arm at the start: {res['nearer_stabilizing']}/{args.episodes}"
              + (f" (jar re-placement {res['jar_replacement']})" if res["jar_replacement"] else ""))
        if res["colours"]:
            print("colours: " + ", ".join(f"{k} {n}" for k, n in res["colours"].items()))
        print(f"official: {res['official']}")
    return 0


# ------------------------------------------------------------------ oracle
def cmd_oracle(args) -> int:
    """Records (or reuses) N training demos, then replays each demo's own keyframes snapped as a
    perfect policy of ``--method`` would predict them (``Runner.keyframe_ceiling``)."""
    from tasks.demos import DemoSpec, record_demos
    cams = check_common(args)
    cls = method_class(args.method)
    if not cls.implements("keyframe_ceiling"):
        raise InputError(f"--method: {cls.name} has no keyframe action space to replay in")
    if args.demos <= 0:
        raise InputError(f"--demos must be positive, got {args.demos}")
    if args.alpha is not None and not 0 < args.alpha <= 1:
        raise InputError(f"--alpha must be in (0, 1], got {args.alpha}")
    writable_dir(args.out, "--out")
    spec = DemoSpec(task=args.task, split=args.split, num=args.demos, seed=args.seed, fas=args.fas, nsv=args.nsv,
                    appearance=args.appearance, spawn=args.spawn, cameras=cams, image_size=args.image_size,
                    sim=args.sim, colours=args.colours)
    path = record_demos(spec, args.out, progress=not args.json)
    got = cls.keyframe_ceiling(path, profile=args.profile, exact=args.exact, alpha=args.alpha,
                               merge_repeated_keyframes=args.merge_repeated_keyframes)
    per = got["per_episode"]
    ok = sum(bool(p["success"]) for p in per)
    res = {"task": args.task, "demos": args.demos, "split": args.split, "method": cls.name, "profile": args.profile,
           "exact": args.exact, "snapped_to": got["snapped_to"], "voxel_size": got["voxel_size"], "crop": got["crop"],
           "rotation_resolution": got["rotation_resolution"], "alpha": args.alpha,
           "merge_repeated_keyframes": args.merge_repeated_keyframes, "dataset": path,
           "successes": ok, "episodes": len(per), "success_rate": ok / len(per), "per_episode": per}
    if args.json:
        print(json.dumps(res, default=str))
    else:
        for p in per:
            print(f"{p['episode']}  acting {p['acting_arm']:<5}  keyframes {p['keyframes']}  success {p['success']}")
        print(f"keyframe-replay oracle of {cls.name} on {args.task}, {got['snapped_to']}: {ok}/{len(per)} demos succeed")
    return 0


# ------------------------------------------------------------------ train
def cmd_train(args) -> int:
    from harness.spec import parse_override
    from methods.checkpoint import CheckpointError
    from methods.config import ConfigError
    from tasks.demos import DemoSpec, record_demos
    from tasks.registry import TASK_NAMES

    tasks = [t for t in args.task.split(",") if t]
    for t in tasks:
        if t not in TASK_NAMES:
            raise InputError(f"--task: unknown task {t!r}; known: {', '.join(TASK_NAMES)}")
    args.task = tasks[0]
    if args.demos <= 0:
        raise InputError(f"--demos must be positive, got {args.demos}")
    cls = method_class(args.method)
    if not cls.policies:
        raise InputError(f"--method: {cls.name} has nothing to train")
    if args.policy is not None and args.policy not in cls.policies:
        raise InputError(f"--policy: unknown policy {args.policy!r} for {cls.name}; known: {', '.join(cls.policies)}")
    opts = dict(parse_override(o) for o in args.option)
    opts.setdefault("seed", args.seed)
    try:
        runner = cls(opts, profile=args.profile)
    except ConfigError as e:
        raise InputError(f"--option {e}" if not str(e).startswith("profile") else f"--profile: {e}") from None
    if args.resume and not cls.resumable_training:
        raise InputError(f"--resume: {cls.name} cannot resume a training (its runner's resumable_training is False)")
    args.image_size = args.image_size or getattr(runner.config, "image_size", None) or 128
    cams = check_common(args)
    out = args.out or os.path.join("runs", "train", f"{cls.name}_{'+'.join(tasks)}_d{args.demos}_s{args.seed}")
    writable_dir(out, "--out")
    datasets = []
    for t in tasks:
        spec = DemoSpec(task=t, split="train", num=args.demos, fas=args.fas, nsv=args.nsv, appearance=args.appearance,
                        spawn=args.spawn, cameras=cams, image_size=args.image_size, sim=args.sim,
                        colours=args.colours)
        datasets.append(record_demos(spec, os.path.join(out, "datasets"), progress=not args.json))
    extra = {"resume": True} if args.resume else {}
    try:
        got = runner.train(datasets, os.path.join(out, "checkpoints"), policy=args.policy, progress=not args.json, **extra)
    except CheckpointError as e:                   # a resume file of another configuration
        raise InputError(f"--resume: {e}") from None
    rows = [{"policy": c.policy, "step": c.step, "path": c.path} for lst in got.values() for c in lst]
    if args.json:
        print(json.dumps({"method": cls.name, "tasks": tasks, "demos": args.demos, "seed": args.seed,
                          "datasets": datasets, "checkpoints": rows}))
    else:
        for d in datasets:
            print(f"dataset {d}")
        for r in rows:
            print(f"{r['policy']:<12} step {r['step']:>8}  {r['path']}")
    return 0


# ------------------------------------------------------------------ sweep
def _load(args):
    from harness.plan import build_plan
    from harness.spec import load_spec
    spec = load_spec(args.file, args.profile, args.overrides)
    run_dir = args.out or spec.out_dir(os.getcwd())
    return spec, build_plan(spec), run_dir


def dry_run_text(plan, done: set, failed: set, run_dir: str) -> str:
    from harness.plan import plan_json
    d = plan_json(plan, done, failed)
    cnt = d["counts"]
    lines = [f"sweep {plan.spec.name} (profile {plan.spec.profile}) -> {run_dir}",
             f"cells: {cnt['cells']} ({cnt['runnable']} runnable, {cnt['skipped']} skipped), {cnt['cells_done']} done"]
    st = ", ".join(f"{k} {v['done']}/{v['total']} done" for k, v in cnt["stages"].items())
    lines.append(f"stages: {st or 'none'} (select runs several validation evaluations)")
    lines += shards_text(plan)
    from harness import cost
    lines.append(cost.estimate(plan, done, cost.measured_rates(cost.record_dirs(run_dir)),
                               cost.resumed_steps(plan, done, run_dir)).text())
    reasons: dict[str, int] = {}
    for c in plan.skipped:
        reasons[c.reason] = reasons.get(c.reason, 0) + 1
    for r, n in reasons.items():
        lines.append(f"skipped {n} cells: {r}")
    for c in d["cells"]:
        kinds = ",".join(dict.fromkeys(s["kind"] for s in c["stages"])) or "-"
        lines.append(f"  {c['id']:<58} {c['status']:<8} {kinds}")
    return "\n".join(lines)


def shards_text(plan) -> list[str]:
    """A line on how evaluations are sharded into Ray stages (none when nothing is)."""
    from harness.plan import shard_slices
    ev = plan.spec.evaluation
    splits = [("test", ev.test_episodes)] + ([("validation", ev.val_episodes)]
                                             if any(c.policies for c in plan.runnable) else [])
    counts = [(name, n, len(shard_slices(n, ev.shard_episodes))) for name, n in splits]
    parts = [f"each {name} evaluation ({n} episodes) runs as {k} shards" for name, n, k in counts if k > 1]
    if not parts:
        return []
    return [f"shards: at most {ev.shard_episodes} episodes a stage (evaluation.shard_episodes): "
            + "; ".join(parts) + ", merged into one record"]


def cmd_sweep(args) -> int:
    from harness.store import Store
    spec, plan, run_dir = _load(args)
    store = Store(run_dir)
    if args.dry_run:
        from harness.plan import plan_json
        from harness.store import stages_to_redo
        # a recorded stage whose files are gone and still needed runs again (harness/store.py)
        done = store.done_ids() - {sid for c in plan.runnable for sid in stages_to_redo(c, store)}
        failed = set(store.failed())
        if args.json:
            from harness import cost
            est = cost.estimate(plan, done, cost.measured_rates(cost.record_dirs(run_dir)),
                                cost.resumed_steps(plan, done, run_dir))
            print(json.dumps({"run_dir": run_dir, **plan_json(plan, done, failed), "cost": est.as_dict()}, default=str))
        else:
            print(dry_run_text(plan, done, failed, run_dir))
        return 0
    if args.merge and not args.collect:
        raise InputError("--merge: only with --collect")
    time_limit_s = None
    if args.time_limit is not None:
        if args.collect:
            raise InputError("--time-limit: not with --collect, which runs nothing")
        try:
            time_limit_s = parse_duration(args.time_limit)
        except ValueError as e:
            raise InputError(f"--time-limit: {e}") from None
        if time_limit_s <= 0:
            raise InputError(f"--time-limit: must be positive, got {args.time_limit!r}")
    for src in args.merge:
        if not os.path.isdir(os.path.join(src, "records")):
            raise InputError(f"--merge {src}: not a run folder (no records/)")
    writable_dir(run_dir, "output")
    if args.collect:
        from harness.collect import collect_sweep
        summary = collect_sweep(plan, run_dir, tuple(args.merge))
        print(json.dumps(summary, default=str) if args.json else collect_text(summary))
        return 0
    from harness.execute import run_sweep
    # stdout carries only the summary: what Ray prints there goes to stderr meanwhile
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        summary = run_sweep(plan, run_dir, address=args.address, num_cpus=args.num_cpus,
                            progress=not args.no_progress, time_limit_s=time_limit_s)
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print(summary_text(summary))
    if summary["stopped"]:
        return 130
    return 1 if summary["failed_cells"] else 0


def collect_text(s: dict) -> str:
    c, m = s["cells"], s["merged"]
    lines = [f"sweep {s['name']} collected: {c['done']} of {c['total'] - c['skipped']} cells done, {c['failed']} failed, "
             f"{c['stopped']} not finished, {c['skipped']} skipped; {s['stages_reused']} stages recorded"]
    if m["from"]:
        lines.append(f"merged from {m['from']} run folder(s): {m['copied']} records copied, "
                     f"{m['already_present']} already present")
    lines.append(f"results: {s['results']}")
    return "\n".join(lines)


def summary_text(s: dict) -> str:
    c = s["cells"]
    lines = [f"sweep {s['name']}: {c['done']} cells done, {c['failed']} failed, {c['stopped']} not finished, "
             f"{c['skipped']} skipped; {s['stages_run']} stages run, {s['stages_reused']} reused; {fmt_duration(s['elapsed_s'])}"]
    if s["stopped"]:
        lines.append(("stopped at the time limit" if s.get("time_limit_reached") else "stopped")
                     + ": rerun the same command to resume")
    for cid, err in s["failed_cells"].items():
        lines.append(f"FAILED {cid}: {err}")
    for reason, cells in s["skipped"].items():
        lines.append(f"skipped {len(cells)} cells: {reason}")
    for strat, k in s["selection_cost"].items():
        lines.append(f"selection {strat}: {k['evaluations']} validation evaluations over {k['cells']} cells")
    lines.append(f"results: {s['results']}")
    rel = os.path.relpath(s["run_dir"])
    lines.append(f"report: python -m harness report {s['run_dir'] if rel.startswith('..') else rel}")
    return "\n".join(lines)


# ------------------------------------------------------------------ tune
def cmd_tune(args) -> int:
    """An Optuna study of a tune file (harness/tune.py)."""
    from harness import tune
    if args.trials is not None and args.trials < 1:
        raise InputError(f"--trials must be positive, got {args.trials}")
    spec = tune.load_tune(args.file, args.profile, args.overrides, trials=args.trials)
    run_dir = args.out or spec.out_dir(os.getcwd())
    if args.dry_run:
        d = tune.dry_run(spec, run_dir, args.storage)
        print(json.dumps(d, default=str) if args.json else tune.dry_run_text(d))
        return 0
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)      # stdout carries only the summary: what Ray prints there goes to stderr meanwhile
    try:
        summary = tune.run_study(spec, run_dir, tune_file=os.path.relpath(args.file), storage=args.storage,
                                 address=args.address, num_cpus=args.num_cpus, progress=not args.no_progress)
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    print(json.dumps(summary, default=str) if args.json else tune.summary_text(summary))
    if summary["stopped"]:
        return 130
    return 0 if summary["complete"] or summary["pruned"] else 1


# ------------------------------------------------------------------ status
def cmd_status(args) -> int:
    from harness.store import Store
    store = Store(args.run_dir)
    pp = store.path("plan.json")
    if not os.path.isfile(pp) and os.path.isfile(store.path("tune.yaml")):     # a tune study's run folder
        from harness import tune
        s = tune.study_status(args.run_dir, args.storage)
        print(json.dumps(s, default=str) if args.json else tune.study_status_text(s))
        return 0
    if not os.path.isfile(pp):
        raise InputError(f"{args.run_dir}: not a sweep or tune run folder (no plan.json, no tune.yaml)")
    try:
        with open(pp) as f:
            planned = json.load(f)
    except (OSError, ValueError) as e:
        raise InputError(f"{pp}: unreadable ({e})") from None
    holder = store.lock_holder()
    live = None
    if holder and os.path.isfile(store.path("status.json")):
        try:
            live = json.load(open(store.path("status.json")))
        except (OSError, ValueError):
            live = None
    done, failures = store.done_ids(), store.failed()
    failed = {s for s in failures if s not in done}
    running = {r["id"] for r in live["running"]} if live else set()
    waiting = {r["id"] for r in live["running"] if r.get("on_worker") is False} if live else set()
    cells = {"done": 0, "running": 0, "failed": 0, "queued": 0, "skipped": 0}
    per = []
    kinds: dict[str, dict] = {}
    seen: set[str] = set()
    for c in planned["cells"]:
        ids = [s["id"] for s in c["stages"]]
        tests = [s["id"] for s in c["stages"] if s["kind"] == "test"]
        if not c["available"]:
            st = "skipped"
        elif tests and all(t in done for t in tests):
            st = "done"
        elif any(i in failed for i in ids):
            st = "failed"
        elif any(i in running for i in ids) or (live and any(r.get("cell") == c["id"] for r in live["running"])):
            st = "running"
        else:
            st = "queued"
        cells[st] += 1
        per.append((c["id"], st))
        for s in c["stages"]:
            if s["id"] in seen:
                continue
            seen.add(s["id"])
            k = kinds.setdefault(s["kind"], {"total": 0, "done": 0, "running": 0, "waiting": 0, "failed": 0})
            k["total"] += 1
            k["done"] += s["id"] in done
            k["running"] += s["id"] in running and s["id"] not in waiting
            k["waiting"] += s["id"] in waiting
            k["failed"] += s["id"] in failed
    order = ("demos", "train", "select", "shard", "test")
    kinds = dict(sorted(kinds.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
    out = {"name": planned["name"], "run_dir": store.root, "state": "running" if holder else "stopped",
           "pid": holder, "cells": cells, "stages": kinds,
           "evaluations_recorded": sum(1 for s in done if s.startswith("eval-")),
           "evaluation_shards_recorded": sum(1 for s in done if s.startswith("shard-eval-")),
           "eta_s": live.get("eta_s") if live else None, "running": live["running"] if live else [],
           "failed": {s: failures[s].get("error") for s in failed},
           "stale": stale_records(store),
           "cell_status": dict(per)}
    if args.rebuild:
        if holder:
            raise InputError(f"--rebuild: a sweep is running in {args.run_dir} (pid {holder}); it rebuilds when done")
        import yaml

        from harness.plan import build_plan
        from harness.spec import validate_doc
        with open(store.path("spec.yaml")) as f:
            out["rebuilt"] = store.rebuild(build_plan(validate_doc(yaml.safe_load(f))))
    if args.tensorboard:
        out["tensorboard"] = tensorboard_runs(store, planned)
    if args.json:
        print(json.dumps(out, default=str))
        return 0
    if args.tensorboard:
        tb = out["tensorboard"]
        if not tb["runs"]:
            print(f"no TensorBoard logs in {store.path('checkpoints')} yet (train stages write them)")
        else:
            print(tb["command"])
            for r in tb["runs"]:
                print(f"  {r['dir']}: {r['cell']} {r['policy']}")
        return 0
    print(f"sweep {out['name']} ({out['state']}{', pid ' + str(holder) if holder else ''}): " +
          ", ".join(f"{v} {k}" for k, v in cells.items()) + " cells")
    for k, v in kinds.items():
        print(f"  {k:<7} {v['done']}/{v['total']} done, {v['running']} running, "
              + (f"{v['waiting']} waiting for a CPU, " if v["waiting"] else "") + f"{v['failed']} failed")
    print(f"  validation evaluations recorded: {out['evaluations_recorded']}"
          + (f" (+ {out['evaluation_shards_recorded']} shards)" if out["evaluation_shards_recorded"] else "")
          + (f"; {live['eta']}" if live and live.get("eta") and not live.get("final") else ""))
    for r in out["running"]:
        step = f", step {r['step']}/{r['steps']}" if "step" in r else ""
        print(f"  {'waiting' if r.get('on_worker') is False else 'running'} {r['id']} ({r['kind']}, {r['cell']}, "
              f"attempt {r.get('attempt', 1)}{step})")
    for s, e in out["failed"].items():
        print(f"  failed {s}: {e}")
    if out["stale"]:
        print(f"  stale: {len(out['stale'])} records made by other code versions than the current "
              f"(a sweep redoes them under new ids):")
        for s, why in out["stale"].items():
            print(f"    stale {s}: {why}")
    return 0


def tensorboard_runs(store, planned: dict) -> dict:
    """The run's TensorBoard logs (``checkpoints/<train id>/tensorboard/<policy>/``, one run per
    policy, written by the methods' training loops) and the command that shows them all."""
    import shlex
    cells = {s["id"]: c["id"] for c in planned["cells"] for s in c["stages"] if s["kind"] == "train"}
    root = store.path("checkpoints")
    runs = []
    for tid in sorted(os.listdir(root)) if os.path.isdir(root) else []:
        tb = os.path.join(root, tid, "tensorboard")
        for pol in sorted(os.listdir(tb)) if os.path.isdir(tb) else []:
            if any(f.startswith("events.out.tfevents") for f in os.listdir(os.path.join(tb, pol))):
                runs.append({"dir": os.path.join(tid, "tensorboard", pol), "train": tid, "policy": pol,
                             "cell": cells.get(tid, "(not in the plan)")})
    return {"logdir": root, "runs": runs, "command": f"tensorboard --logdir {shlex.quote(root)}"}


def stale_records(store) -> dict[str, str]:
    """Record id -> why the current code would not reuse it (its recorded code versions differ
    from the current ones, or it has none)."""
    from harness.provenance import stale_reason
    out = {}
    cache: dict[str, str | None] = {}
    for sid, r in store.all_records().items():
        v = r.get("code_versions")
        k = json.dumps([v, r.get("stage")], sort_keys=True)
        if k not in cache:
            cache[k] = stale_reason(v, r.get("stage"))
        if cache[k]:
            out[sid] = cache[k]
    return out


COMMANDS = {"demos": cmd_demos, "eval": cmd_eval, "train": cmd_train, "sweep": cmd_sweep, "status": cmd_status,
            "show": cmd_show, "keyframe-error": cmd_keyframe_error, "bench": cmd_bench, "render": cmd_render, "oracle": cmd_oracle,
            "layouts": cmd_layouts, "tune": cmd_tune}
