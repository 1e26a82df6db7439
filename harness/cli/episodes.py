"""The commands that run one task's episodes or one training outside a sweep: ``demos``,
``eval``, ``train``, and the keyframe diagnostics ``keyframe-error`` and ``oracle``."""
from __future__ import annotations

import json
import os

from harness.cli.errors import InputError, method_class
from harness.cli.inputs import check_common, writable_dir
from harness.sweep.schema import episode_outcome, failure_counts, waypoint_miss_summary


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


# ------------------------------------------------------------------ demos, eval
def cmd_demos(args) -> int:
    from tasks.demos import DemoSpec, record_demos
    if args.from_lerobot is not None:
        return _demos_from_lerobot(args)
    if args.task is None:
        raise InputError("--task is required (or --from-lerobot DIR)")
    if args.num is None:
        raise InputError("--num is required (or --from-lerobot DIR)")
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


def _demos_from_lerobot(args) -> int:
    """``demos --from-lerobot DIR``: a LeRobot dataset of our features -> demo files in --out."""
    from harness.lerobot import LeRobotFormatError, import_dataset
    given = [f for f, v in (("--task", args.task), ("--num", args.num), ("--seed", args.seed)) if v is not None]
    if given:
        raise InputError(f"{given[0]}: not with --from-lerobot (the dataset's episodes are what is imported)")
    if not os.path.isdir(args.from_lerobot):
        raise InputError(f"--from-lerobot: {args.from_lerobot!r} is not a folder")
    writable_dir(args.out, "--out")
    try:
        got = import_dataset(args.from_lerobot, args.out)
    except LeRobotFormatError as e:
        raise InputError(f"--from-lerobot: {e}") from None
    if args.json:
        print(json.dumps({"dataset": args.from_lerobot, "files": got}))
    else:
        for g in got:
            print(f"wrote {g['path']}: {g['episodes']} episodes of {g['task']} ({g['split']})")
        if got and got[0]["skipped"]:
            print(f"left out {got[0]['skipped']} failed evaluation episodes")
    return 0


# ------------------------------------------------------------------ export
def cmd_export(args) -> int:
    """``export --format lerobot DEMOS.h5 ... --out DIR`` (one dataset), or ``RUN_DIR --out DIR``
    (a dataset per recorded demo file, at DIR/<file name>); each written whole or not at all."""
    import shutil
    import tempfile
    import time

    from harness.lerobot import LeRobotFormatError, export_demo_files, run_demo_files
    from tasks.atomic import TMP_PREFIX
    dirs = [p for p in args.inputs if os.path.isdir(p)]
    for p in args.inputs:
        if not os.path.exists(p):
            raise InputError(f"inputs: no such file or folder {p!r}")
    if dirs and len(args.inputs) > 1:
        raise InputError(f"inputs: a run folder ({dirs[0]!r}) is exported alone; give demo files or one run folder")
    out = os.path.abspath(args.out)
    if os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)):
        raise InputError(f"--out: {args.out!r} exists and is not an empty folder (a dataset is written whole)")
    writable_dir(os.path.dirname(out), "--out")
    t0 = time.perf_counter()
    try:
        if not dirs:
            results = [export_demo_files(list(args.inputs), out)]
        else:
            files = run_demo_files(dirs[0])
            if not files:
                raise InputError(f"inputs: {dirs[0]!r} holds no recorded demos (datasets/<task>-v<N>/*.h5)")
            tmp = tempfile.mkdtemp(prefix=TMP_PREFIX + "export-", dir=os.path.dirname(out))
            try:
                results = [export_demo_files([f], os.path.join(tmp, os.path.splitext(os.path.basename(f))[0]))
                           for f in files]
                if os.path.isdir(out):
                    os.rmdir(out)
                os.replace(tmp, out)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            for r in results:
                r["dataset"] = os.path.join(out, os.path.basename(r["dataset"]))
    except LeRobotFormatError as e:
        raise InputError(f"inputs: {e}") from None
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"format": args.format, "datasets": results, "wall_s": wall}))
    else:
        for r in results:
            print(f"wrote {r['dataset']}: {r['episodes']} episodes, {r['frames']} frames, cameras "
                  f"{', '.join(r['cameras'])}, {r['bytes'] / 1e6:.1f} MB")
        print(f"exported in {wall:.1f} s")
    return 0


def cmd_eval(args) -> int:
    from harness.evaluation.evaluate import evaluate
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
    if args.export_lerobot is not None and args.video is not None:
        raise InputError("--export-lerobot: not with --video (the dataset holds every camera's video already)")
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
    if args.export_lerobot is not None:
        ex = os.path.abspath(args.export_lerobot)
        if os.path.exists(ex) and (not os.path.isdir(ex) or os.listdir(ex)):
            raise InputError(f"--export-lerobot: {args.export_lerobot!r} exists and is not an empty folder")
        if args.image_size % 2:
            raise InputError(f"--image-size: {args.image_size} is odd; the dataset's H.264 videos need an even size")
        writable_dir(os.path.dirname(ex), "--export-lerobot")
    load_checkpoints(runner, args.checkpoint)
    res = evaluate(runner, args.task, args.episodes, args.split, args.seed, fas=args.fas, nsv=args.nsv,
                   appearance=args.appearance, spawn=args.spawn, cameras=cams, image_size=args.image_size,
                   progress=not args.json, sim=args.sim, video_dir=args.video, video_episodes=k if args.video else 0,
                   video_voxels=not args.video_no_voxels, video_every=args.video_every, colours=args.colours,
                   jar_replacement=args.jar_replacement, export_dir=args.export_lerobot)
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
        if res.get("lerobot"):
            x = res["lerobot"]
            print(f"lerobot: {x['dataset']} ({x['episodes']} episodes, {x['frames']} frames, {x['bytes'] / 1e6:.1f} MB)")
    return 0


# ------------------------------------------------------------------ train
def cmd_train(args) -> int:
    from harness.sweep.load import parse_override
    from methods.checkpoint import CheckpointError
    from methods.config import ConfigError
    from tasks.demos import DemoContentError, DemoSpec, record_demos
    from tasks.registry import TASK_NAMES

    tasks = [t for t in args.task.split(",") if t]
    for t in tasks:
        if t not in TASK_NAMES:
            raise InputError(f"--task: unknown task {t!r}; known: {', '.join(TASK_NAMES)}")
    args.task = tasks[0]
    if args.dataset:
        if args.demos is not None:
            raise InputError("--demos: not with --dataset (the files' demos are what is trained on)")
        _check_datasets(args.dataset, tasks)
    elif args.demos is None:
        raise InputError("--demos is required (or --dataset DEMOS.h5)")
    elif args.demos <= 0:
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
    size = f"d{args.demos}" if not args.dataset else "files"
    out = args.out or os.path.join("runs", "train", f"{cls.name}_{'+'.join(tasks)}_{size}_s{args.seed}")
    writable_dir(out, "--out")
    datasets = list(args.dataset or [])
    for t in tasks if not args.dataset else ():
        spec = DemoSpec(task=t, split="train", num=args.demos, fas=args.fas, nsv=args.nsv, appearance=args.appearance,
                        spawn=args.spawn, cameras=cams, image_size=args.image_size, sim=args.sim,
                        colours=args.colours)
        datasets.append(record_demos(spec, os.path.join(out, "datasets"), progress=not args.json))
    extra = {"resume": True} if args.resume else {}
    try:
        got = runner.train(datasets, os.path.join(out, "checkpoints"), policy=args.policy, progress=not args.json, **extra)
    except CheckpointError as e:                   # a resume file of another configuration
        raise InputError(f"--resume: {e}") from None
    except DemoContentError as e:                  # e.g. imported demos without what a voxel method reads
        raise InputError(f"--dataset: {e}") from None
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



def _check_datasets(paths: list[str], tasks: list[str]) -> None:
    """``train --dataset``: each a demo file of this schema, of one of ``tasks``."""
    import h5py

    from tasks.demos import SchemaError, check_schema
    for p in paths:
        if not os.path.isfile(p):
            raise InputError(f"--dataset: no such file {p!r}")
        try:
            with h5py.File(p, "r") as f:
                check_schema(f, p)
                task = str(f.attrs["task"])
        except SchemaError as e:
            raise InputError(f"--dataset: {e}") from None
        except (OSError, KeyError) as e:
            raise InputError(f"--dataset: {p!r} is not a demo file ({e})") from None
        if task not in tasks:
            raise InputError(f"--dataset: {p!r} holds {task} demos, not {', '.join(tasks)} (--task)")


# ------------------------------------------------------------------ keyframe-error
def cmd_keyframe_error(args) -> int:
    from harness.sweep.load import parse_override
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
