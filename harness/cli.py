"""``python -m harness <command>``: demos, eval, train, sweep, status, keyframe-error, bench, report."""
from __future__ import annotations

import json
import os
import sys

from harness.errors import InputError, Parser, fail, method_class


def _parser() -> Parser:
    p = Parser(prog="python -m harness", description="Rerun the VoxAct-B paper's bimanual experiments.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    d = sub.add_parser("demos", help="record scripted-expert demonstrations into one HDF5 file")
    d.add_argument("--task", required=True)
    d.add_argument("--split", default="train", choices=["train", "val", "test"])
    d.add_argument("--num", type=int, required=True)
    d.add_argument("--seed", type=int, default=None, help="base of the split's seed stream (train 0, val 43, test 88)")
    d.add_argument("--out", default="runs/demos")
    _variation_args(d)

    e = sub.add_parser("eval", help="evaluate a method on a task's episodes")
    e.add_argument("--task", required=True)
    e.add_argument("--method", required=True)
    e.add_argument("--episodes", type=int, default=25)
    e.add_argument("--split", default="test", choices=["train", "val", "test"])
    e.add_argument("--seed", type=int, default=None, help="base of the split's seed stream")
    e.add_argument("--checkpoint", action="append", default=None, metavar="[POLICY=]PATH",
                   help="a checkpoint to load; repeat as policy=path for two-policy methods")
    e.add_argument("--profile", default="smoke", help="the method's config profile (smoke, cpu, paper)")
    e.add_argument("--expert-skip", choices=["stabilizing", "acting"], default=None,
                   help="run the expert without one arm's waypoints")
    e.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    _variation_args(e)

    t = sub.add_parser("train", help="record (or reuse) demos and train a method; prints the checkpoints")
    t.add_argument("--task", required=True, help="a task, or several comma-separated (one multi-task policy)")
    t.add_argument("--method", required=True)
    t.add_argument("--demos", type=int, required=True, help="training demonstrations per task")
    t.add_argument("--profile", default="smoke")
    t.add_argument("--seed", type=int, default=0, help="training seed")
    t.add_argument("--out", default=None, help="output folder (default runs/train/<method>_<task>_d<demos>_s<seed>)")
    t.add_argument("--policy", default=None, help="train just this policy")
    t.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a method config field")
    t.add_argument("--json", action="store_true")
    _variation_args(t)
    t.set_defaults(image_size=None)     # default: the method config's image_size, else 128

    s = sub.add_parser("sweep", help="run a sweep file's grid on Ray (resumes what a previous run left)")
    s.add_argument("file")
    s.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="dotted-path overrides, e.g. evaluation.test_episodes=5")
    s.add_argument("--profile", default=None, choices=["smoke", "cpu", "paper"])
    s.add_argument("--dry-run", action="store_true", help="print the cells and stages, run nothing")
    s.add_argument("--json", action="store_true", help="with --dry-run: one JSON object; else the summary as JSON")
    s.add_argument("--address", default=None, help="join this Ray cluster instead of starting a local one")
    s.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    s.add_argument("--out", default=None, help="run folder (default: the spec's output, else runs/<name>)")
    s.add_argument("--no-progress", action="store_true")

    st = sub.add_parser("status", help="progress of a sweep that is running or stopped")
    st.add_argument("run_dir")
    st.add_argument("--json", action="store_true")
    st.add_argument("--rebuild", action="store_true", help="also rebuild results/*.parquet from the records")

    sh = sub.add_parser("show", help="PNGs of what a voxel policy sees: detection, full and cropped grids")
    sh.add_argument("--task", required=True)
    sh.add_argument("--seed", type=int, default=0)
    sh.add_argument("--alpha", type=float, default=None, help="crop fraction (default: the paper's for the task)")
    sh.add_argument("--detector", default="sim_mask")
    sh.add_argument("--voxel-size", type=int, default=50)
    sh.add_argument("--out", default="runs/show")

    k = sub.add_parser("keyframe-error", help="a voxel policy's errors on the keyframes of demos (no rollout)")
    k.add_argument("demos", nargs="+", help="HDF5 demo files (e.g. a validation split)")
    k.add_argument("--method", required=True)
    k.add_argument("--policy", required=True, help="acting, stabilizing, left or right")
    k.add_argument("--checkpoint", required=True, help="the policy's checkpoint")
    k.add_argument("--profile", default="cpu")
    k.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a method config field")
    k.add_argument("--json", action="store_true")

    b = sub.add_parser("bench", help="throughput benchmarks beside same-run references")
    b.add_argument("what", choices=["sim", "perception", "harness", "train"])
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")

    r = sub.add_parser("report", help="rebuild the paper's tables and figures (see reports/)", add_help=False)
    r.add_argument("rest", nargs="*")
    return p


def _variation_args(p) -> None:
    p.add_argument("--fas", action="store_true", help="fixed roles: right acting, left stabilizing")
    p.add_argument("--nsv", action="store_true", help="no size variation")
    p.add_argument("--appearance", default=None)
    p.add_argument("--cameras", default="front,left_wrist,right_wrist", help="comma-separated camera set")
    p.add_argument("--image-size", type=int, default=128)


def _check_common(args) -> tuple[str, ...]:
    from tasks.registry import TASK_NAMES
    from tasks.scene import CAMERA_NAMES
    if args.task not in TASK_NAMES:
        raise InputError(f"--task: unknown task {args.task!r}; known: {', '.join(TASK_NAMES)}")
    cams = tuple(c for c in args.cameras.split(",") if c)
    bad = [c for c in cams if c not in CAMERA_NAMES]
    if bad or not cams:
        raise InputError(f"--cameras: unknown camera {bad[0] if bad else '(none)'!r}; known: {', '.join(CAMERA_NAMES)}")
    if args.image_size <= 0:
        raise InputError(f"--image-size must be positive, got {args.image_size}")
    if args.appearance is not None:
        from tasks.registry import get_task
        apps = get_task(args.task).appearances
        if args.appearance not in (*apps, "random"):
            raise InputError(f"--appearance: unknown appearance {args.appearance!r} for {args.task}; "
                             f"known: {', '.join(apps)}, random")
    return cams


def _writable_dir(path: str, flag: str) -> None:
    """Creates ``path`` if needed and proves a file can be written there."""
    import tempfile
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe_"):
            pass
    except OSError as e:
        raise InputError(f"{flag}: {path!r} is not a writable directory ({e.strerror})") from None


def cmd_demos(args) -> int:
    from tasks.demos import DemoSpec, record_demos
    cams = _check_common(args)
    if args.num <= 0:
        raise InputError(f"--num must be positive, got {args.num}")
    _writable_dir(args.out, "--out")
    spec = DemoSpec(task=args.task, split=args.split, num=args.num, seed=args.seed, fas=args.fas, nsv=args.nsv,
                    appearance=args.appearance, cameras=cams, image_size=args.image_size)
    path = record_demos(spec, args.out)
    import h5py
    with h5py.File(path, "r") as f:
        print(f"wrote {path}: {f.attrs['episodes']} episodes, {f.attrs['retries']} expert retries")
    return 0


def cmd_eval(args) -> int:
    from harness.evaluate import evaluate
    cams = _check_common(args)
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
    from harness.commands import load_checkpoints
    load_checkpoints(runner, args.checkpoint)
    res = evaluate(runner, args.task, args.episodes, args.split, args.seed, fas=args.fas, nsv=args.nsv,
                   appearance=args.appearance, cameras=cams, image_size=args.image_size, progress=not args.json)
    if args.expert_skip:
        res["method"] = f"{res['method']} (skip {args.expert_skip})"
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{'episode':>7} {'seed':>10} {'acting':>6} {'success':>7} {'steps':>5}")
        for i, p in enumerate(res["per_episode"]):
            print(f"{i:>7} {p['seed']:>10} {p['acting_arm']:>6} {str(p['success']):>7} {p['steps']:>5}")
        print(f"{res['method']} on {res['task']} ({res['split']}): {res['success_rate'] * 100:.1f}% "
              f"over {res['episodes']} episodes")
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
    _writable_dir(args.out, "--out")
    for p in show(args.task, args.seed, args.out, alpha=args.alpha, detector=args.detector, voxel_size=args.voxel_size):
        print(p)
    return 0


def cmd_keyframe_error(args) -> int:
    from harness.spec import parse_override
    from methods.checkpoint import CheckpointError
    from methods.config import ConfigError
    cls = method_class(args.method)
    if not hasattr(cls, "load_policy"):
        raise InputError(f"--method: {cls.name} is not a voxel keyframe policy")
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
    from methods.voxact_b.diagnose import keyframe_errors
    try:
        s = keyframe_errors(runner, args.policy, args.demos, progress=not args.json).summary()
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
    return 0


def cmd_bench(args) -> int:
    from harness import bench
    res = bench.run(args.what, quick=args.quick)
    print(json.dumps(res) if args.json else bench.format_table(res))
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "report":
        from harness.hparams import paper_hyperparameters
        from reports.cli import main as report_main
        return report_main(argv[1:], hparams=paper_hyperparameters())
    p = _parser()
    try:
        args = p.parse_args(argv)
        if args.command is None:
            p.print_help()
            return 0
        from harness.commands import cmd_status, cmd_sweep, cmd_train
        return {"demos": cmd_demos, "eval": cmd_eval, "bench": cmd_bench, "show": cmd_show, "train": cmd_train, "sweep": cmd_sweep,
                "status": cmd_status, "keyframe-error": cmd_keyframe_error}[args.command](args)
    except InputError as e:
        return fail(str(e))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
