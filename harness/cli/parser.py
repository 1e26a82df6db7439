"""``python -m harness <command>``: the parser, and which function runs each command
(harness/cli/episodes.py, scene.py, runs.py)."""
from __future__ import annotations

import sys

from harness.cli import episodes, runs, scene
from harness.cli.errors import InputError, Parser, fail
from harness.cli.inputs import variation_args
from tasks.sim import RendererUnavailable


def _parser() -> Parser:
    from tasks.sim import BACKENDS
    sims = list(BACKENDS)
    p = Parser(prog="python -m harness", description="Rerun the VoxAct-B paper's bimanual experiments.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)

    d = sub.add_parser("demos", help="record scripted-expert demonstrations into one HDF5 file")
    d.add_argument("--task", default=None, help="the task (required unless --from-lerobot)")
    d.add_argument("--split", default="train", choices=["train", "val", "test"])
    d.add_argument("--num", type=int, default=None, help="demonstrations to record (required unless --from-lerobot)")
    d.add_argument("--seed", type=int, default=None, help="base of the split's seed stream (train 0, val 43, test 88)")
    d.add_argument("--out", default="runs/demos")
    d.add_argument("--from-lerobot", default=None, metavar="DIR",
                   help="instead: turn a LeRobot dataset in this project's features (harness export --format lerobot) "
                        "into demo files in --out, one per task and split")
    d.add_argument("--json", action="store_true", help="with --from-lerobot: print one JSON object")
    variation_args(d)

    x = sub.add_parser("export", help="demo files, or a sweep's recorded demos, as a LeRobot dataset (parquet, MP4, "
                                      "meta/info.json)")
    x.add_argument("inputs", nargs="+", metavar="DEMOS.h5|RUN_DIR",
                   help="demo files (one dataset at --out), or one sweep run folder (a dataset per demo file it "
                        "recorded, at --out/<file name>)")
    x.add_argument("--format", required=True, choices=["lerobot"], help="the dataset format")
    x.add_argument("--out", required=True, help="the dataset folder to write (absent or empty)")
    x.add_argument("--json", action="store_true", help="print one JSON object")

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
    e.add_argument("--video", default=None, metavar="DIR",
                   help="write MP4s of episodes (front camera with keyframe targets, wrist cameras; through each motion) into DIR")
    e.add_argument("--video-episodes", type=int, default=None, metavar="K",
                   help="with --video: K episodes, failures first (default: all)")
    e.add_argument("--video-no-voxels", action="store_true",
                   help="with --video: skip the voxel methods' crop-grid pictures (slow at 50^3)")
    e.add_argument("--video-every", type=int, default=None, metavar="N",
                   help="with --video: a frame every N control steps (default 2: 10 frames a second of "
                        "the 20 Hz control, played in simulated time)")
    e.add_argument("--jar-replacement", default="official", choices=["official", "fixed"],
                   help="Open Jar: re-place the jar after the roles are chosen, as the official evaluation does, "
                        "or leave it where the demos' sampler puts it (fixed)")
    e.add_argument("--export-lerobot", default=None, metavar="DIR",
                   help="also write the episodes (every camera at every control step, states, actions, outcomes) "
                        "as a LeRobot dataset in DIR (absent or empty; not with --video)")
    variation_args(e)

    t = sub.add_parser("train", help="record (or reuse) demos and train a method; prints the checkpoints")
    t.add_argument("--task", required=True, help="a task, or several comma-separated (one multi-task policy)")
    t.add_argument("--method", required=True)
    t.add_argument("--demos", type=int, default=None, help="training demonstrations per task (required unless --dataset)")
    t.add_argument("--dataset", action="append", default=None, metavar="DEMOS.h5",
                   help="train on these demo files instead of recording --demos (e.g. harness demos --from-lerobot's); "
                        "repeatable")
    t.add_argument("--profile", default="smoke")
    t.add_argument("--seed", type=int, default=0, help="training seed")
    t.add_argument("--out", default=None, help="output folder (default runs/train/<method>_<task>_d<demos>_s<seed>)")
    t.add_argument("--policy", default=None, help="train just this policy")
    t.add_argument("--resume", action="store_true",
                   help="go on from where a stopped training in --out left off (its resume file), to the same weights")
    t.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a method config field")
    t.add_argument("--json", action="store_true")
    variation_args(t)
    t.set_defaults(image_size=None)     # default: the method config's image_size, else 128

    s = sub.add_parser("sweep", help="run a sweep file's grid on Ray (resumes what a previous run left)")
    s.add_argument("file")
    s.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="dotted-path overrides, e.g. evaluation.test_episodes=5")
    s.add_argument("--profile", default=None, choices=["smoke", "cpu", "paper"])
    s.add_argument("--dry-run", action="store_true", help="print the cells and stages, run nothing")
    s.add_argument("--cluster", default=None, metavar="NODESxCPUS[xGPUS]",
                   help="with --dry-run: also the wall time on a cluster of this shape (e.g. 8x16x1), from measured rates")
    s.add_argument("--json", action="store_true", help="with --dry-run: one JSON object; else the summary as JSON")
    s.add_argument("--address", default=None, help="join this Ray cluster instead of starting a local one")
    s.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    s.add_argument("--out", default=None, help="run folder (default: the spec's output, else runs/<name>)")
    s.add_argument("--storage", default=None, metavar="URI",
                   help="where demos, checkpoints and videos live between stages (a folder, s3://, gs://, any pyarrow "
                        "or fsspec filesystem): each worker copies through a node-local cache, so nodes share nothing "
                        "else (default: the run folder, opened by path)")
    s.add_argument("--storage-sync", type=float, default=60.0, metavar="SECONDS",
                   help="with --storage: how often a running training copies its checkpoints and resume file back")
    s.add_argument("--no-progress", action="store_true")
    s.add_argument("--time-limit", default=None, metavar="DURATION",
                   help="stop as Ctrl-C does once the sweep has run this long (e.g. 2h30m): before a job's or a "
                        "session's wall limit, so the same command resumes it (trainings from their resume files)")
    s.add_argument("--collect", action="store_true",
                   help="run nothing: write the spec, plan, results tables and summary from the records in the run folder")
    s.add_argument("--merge", action="append", default=[], metavar="RUN_DIR",
                   help="with --collect: first copy in the records of the plan's cells that this run folder holds and the run folder lacks (repeatable)")

    tu = sub.add_parser("tune", help="an Optuna study of a method's hyperparameters, trials as Ray stages (resumes)")
    tu.add_argument("file", help="a tune file (sweeps/tune_*.yaml)")
    tu.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="dotted-path overrides, e.g. evaluation.val_episodes=5")
    tu.add_argument("--trials", type=int, default=None, help="finished trials the study ends with (default: the file's)")
    tu.add_argument("--storage", default=None, help="an Optuna storage URL (sqlite:///...) or a journal file "
                                                    "(default: RUN/optuna_journal.log)")
    tu.add_argument("--profile", default=None, choices=["smoke", "cpu", "paper"])
    tu.add_argument("--dry-run", action="store_true", help="print the study, its search space and budget; run nothing")
    tu.add_argument("--json", action="store_true", help="print one JSON object (the dry run, or the summary)")
    tu.add_argument("--address", default=None, help="join this Ray cluster instead of starting a local one")
    tu.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    tu.add_argument("--out", default=None, help="run folder (default: the file's output, else runs/<name>)")
    tu.add_argument("--no-progress", action="store_true")

    rp = sub.add_parser("reproduce", help="rerun one recorded cell from nothing in a scratch folder and compare its records")
    rp.add_argument("run_dir", help="a run folder with spec.yaml and records/ (e.g. results/table1_v4-cpu)")
    rp.add_argument("--cell", required=True, help="the cell's id, e.g. noop/open_drawer/d10/s0")
    rp.add_argument("--out", default=None, help="the scratch folder (default: a new one under runs/reproduce/)")
    rp.add_argument("--address", default=None, help="join this Ray cluster instead of starting a local one")
    rp.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    rp.add_argument("--judge", choices=("records", "statistics"), default="records",
                    help="records: every record the same (the default); statistics: where records differ, "
                         "the test outcomes paired by episode and compared with McNemar's exact test")
    rp.add_argument("--alpha", type=float, default=0.05,
                    help="with --judge statistics: the p-value below which a test stage is not consistent")
    rp.add_argument("--no-progress", action="store_true")

    st = sub.add_parser("status", help="progress of a sweep or a tune study that is running or stopped")
    st.add_argument("run_dir")
    st.add_argument("--json", action="store_true")
    st.add_argument("--storage", default=None,
                    help="a tune study's storage when it is not the one its run folder records")
    st.add_argument("--rebuild", action="store_true", help="also rebuild results/*.parquet from the records")
    st.add_argument("--tensorboard", action="store_true",
                    help="print the `tensorboard --logdir` line for the run's training curves")

    sh = sub.add_parser("show", help="PNGs of what a voxel policy sees: detection, full and cropped grids")
    sh.add_argument("--task", required=True)
    sh.add_argument("--seed", type=int, default=0)
    sh.add_argument("--alpha", type=float, default=None, help="crop fraction (default: the paper's for the task)")
    sh.add_argument("--detector", default="sim_mask")
    sh.add_argument("--voxel-size", type=int, default=50)
    sh.add_argument("--out", default="runs/show")
    sh.add_argument("--sim", default="pybullet", choices=sims, help="the simulator backend")

    k = sub.add_parser("keyframe-error", help="a voxel policy's errors on the keyframes of demos (no rollout)")
    k.add_argument("demos", nargs="+", help="HDF5 demo files (e.g. a validation split)")
    k.add_argument("--method", required=True)
    k.add_argument("--policy", required=True, help="acting, stabilizing, left or right")
    k.add_argument("--checkpoint", required=True, help="the policy's checkpoint")
    k.add_argument("--profile", default="cpu")
    k.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a method config field")
    k.add_argument("--json", action="store_true")

    o = sub.add_parser("oracle", help="replay demos' own keyframes snapped to the action space (its ceiling)")
    o.add_argument("--task", required=True)
    o.add_argument("--demos", type=int, required=True, help="demonstrations to record (or reuse) and replay")
    o.add_argument("--method", required=True,
                   help="whose action space: its voxel size, crop and rotation bins in --profile (e.g. voxact_b: "
                        "50^3 over the alpha crop; voxact_b_wo_vlm: 50^3 over the 2 m scene; bimanual_peracts: 100^3)")
    o.add_argument("--profile", default="paper", choices=["smoke", "cpu", "paper"])
    o.add_argument("--exact", action="store_true", help="replay the exact keyframes (no snapping)")
    o.add_argument("--alpha", type=float, default=None, help="crop fraction (default: the paper's for the task)")
    o.add_argument("--merge-repeated-keyframes", action="store_true",
                   help="replay the keyframes a policy trained with merge_repeated_keyframes learns")
    o.add_argument("--split", default="train", choices=["train", "val", "test"])
    o.add_argument("--seed", type=int, default=None, help="base of the split's seed stream")
    o.add_argument("--out", default="runs/oracle", help="where the demos are recorded")
    o.add_argument("--json", action="store_true")
    variation_args(o)
    o.set_defaults(cameras="front", image_size=32)   # the replay reads poses only: small demos

    lay = sub.add_parser("layouts", help="what the spawn sampler drew for a split's episodes, beside the official ranges")
    lay.add_argument("--task", required=True)
    lay.add_argument("--episodes", type=int, default=40)
    lay.add_argument("--split", default="test", choices=["train", "val", "test"])
    lay.add_argument("--spawn", default="official", choices=["official", "reduced"])
    lay.add_argument("--jar-replacement", default="official", choices=["official", "fixed"],
                     help="Open Jar: the evaluation's re-placement after the roles (official) or none (fixed)")
    lay.add_argument("--picture", default=None, help="write the front camera's view of episode 0 to this PNG")
    lay.add_argument("--json", action="store_true")

    rn = sub.add_parser("render", help="one episode's cameras on several simulators, side by side (PNG)")
    rn.add_argument("--task", required=True)
    rn.add_argument("--seed", type=int, default=0)
    rn.add_argument("--sims", default="pybullet,sapien", help="comma-separated simulator backends")
    rn.add_argument("--image-size", type=int, default=128)
    rn.add_argument("--out", required=True, help="the PNG to write")
    rn.add_argument("--seeds", default=None, metavar="S1,S2,...",
                    help="instead: the front camera's view of each seed's start cropped to the object, titled "
                         "with its colour (one panel per seed and simulator)")
    rn.add_argument("--json", action="store_true")

    b = sub.add_parser("bench", help="throughput benchmarks beside same-run references; detection accuracy")
    b.add_argument("what", choices=["sim", "perception", "harness", "train", "detection", "profile", "video"])
    b.add_argument("--method", default=None, help="profile: the method to profile (a registered name that trains)")
    b.add_argument("--json", action="store_true")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.add_argument("--sim", default="pybullet", choices=sims, help="sim: this backend beside PyBullet")
    b.add_argument("--task", default=None, help="detection: the task")
    b.add_argument("--seeds", type=int, default=None, help="detection: episodes 0..N-1 of the split (default 40)")
    b.add_argument("--split", default=None, choices=["train", "val", "test"],
                   help="detection: the split whose episodes are measured (default train: seeds 0..N-1)")
    b.add_argument("--detector", default=None, help="detection: sim_mask (default), sim_box, learned, ...")
    b.add_argument("--detector-path", default=None, help="detection: the learned detector's trained folder or file")
    b.add_argument("--appearance", default=None,
                   help="detection: the scenes' appearance (a task's appearance name, or random: the new appearances)")

    dt = sub.add_parser("detector", help="train the learned detector on renders of the training split's scenes")
    dt.add_argument("action", choices=["train"])
    dt.add_argument("--task", required=True)
    dt.add_argument("--out", required=True, help="folder for detector.pt and record.json")
    dt.add_argument("--episodes", type=int, default=20, help="training-split episodes rendered (default 20)")
    dt.add_argument("--every", type=int, default=60, help="a frame every N control steps of the expert (default 60)")
    dt.add_argument("--steps", type=int, default=1000, help="training steps (default 1000)")
    dt.add_argument("--image-size", type=int, default=128)
    dt.add_argument("--seed", type=int, default=0)
    dt.add_argument("--factor", type=int, default=2,
                    help="the network sees the image average-pooled by this (default 2; 1: full resolution)")
    dt.add_argument("--appearance", default=None,
                    help="the scenes' appearance (default: the task's own; random: every appearance, drawn per episode)")
    dt.add_argument("--resume", action="store_true",
                    help="go on from a stopped training of the same spec in --out (its resume file is written "
                         "every 5 min)")
    dt.add_argument("--json", action="store_true")

    r = sub.add_parser("report", help="rebuild the paper's tables and figures (see reports/)", add_help=False)
    r.add_argument("rest", nargs="*")
    return p


COMMANDS = {"demos": episodes.cmd_demos, "export": episodes.cmd_export, "eval": episodes.cmd_eval, "train": episodes.cmd_train,
            "keyframe-error": episodes.cmd_keyframe_error, "oracle": episodes.cmd_oracle,
            "show": scene.cmd_show, "render": scene.cmd_render, "layouts": scene.cmd_layouts, "bench": scene.cmd_bench,
            "detector": scene.cmd_detector,
            "sweep": runs.cmd_sweep, "tune": runs.cmd_tune, "status": runs.cmd_status,
            "reproduce": runs.cmd_reproduce}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "report":
        from harness.hparams import hyperparameter_fields, method_labels, paper_hyperparameters, paper_profiles
        from reports.cli import main as report_main
        # a run's report reads the values its results ran with (tuned ones included) from its records
        return report_main(argv[1:], hparams=paper_hyperparameters(), labels=method_labels(),
                           hparam_fields=hyperparameter_fields(), paper_configs=paper_profiles())
    p = _parser()
    try:
        args = p.parse_args(argv)
        if args.command is None:
            p.print_help()
            return 0
        return COMMANDS[args.command](args)
    except (InputError, RendererUnavailable) as e:
        return fail(str(e))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
