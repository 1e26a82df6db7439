"""The commands that look at the scene and the methods' speed: ``show``, ``render``, ``layouts``,
``bench``."""
from __future__ import annotations

import json
import os

from harness.cli.errors import InputError, method_class
from harness.cli.inputs import comma_list, writable_dir


# ------------------------------------------------------------------ show, render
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


# ------------------------------------------------------------------ bench
def cmd_bench(args) -> int:
    from harness import bench
    if args.what == "detection":
        return cmd_bench_detection(args)
    for flag, value in (("--task", args.task), ("--seeds", args.seeds), ("--detector", args.detector),
                        ("--split", args.split), ("--detector-path", args.detector_path),
                        ("--appearance", args.appearance)):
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
    from tasks.base import episode_seed
    split = args.split or "train"
    config = {}
    if args.detector_path is not None:
        from methods.perception.detection import LEARNED_NAMES
        if detector not in LEARNED_NAMES:
            raise InputError("--detector-path: only --detector learned takes it")
        config["learned_path"] = args.detector_path
    if args.appearance is not None:
        from tasks.registry import get_task
        known = get_task(args.task).appearances
        if args.appearance not in (*known, "random"):
            raise InputError(f"--appearance: unknown appearance {args.appearance!r} for {args.task}; known: "
                             f"{', '.join(known)}, random")
    try:
        m = measure(args.task, [episode_seed(split, i) for i in range(seeds)], detector=detector,
                    appearance=args.appearance, **config)
    except DetectorConfigError as e:
        raise InputError(f"--detector: {e}") from None
    except ValueError as e:
        raise InputError(f"--appearance: {e}") from None
    import math

    import numpy as np
    yaw = [float(y) for y in m["yaw_errors"] if not math.isnan(float(y))]
    res = {"task": args.task, "detector": detector, "seeds": seeds, "split": split, "appearance": args.appearance,
           "appearances": m["appearances"],
           "centroid_error_cm_mean": m["mean_cm"], "centroid_error_cm_max": m["max_cm"], "undetected": m["undetected"],
           "roles_agree": int(m["agree"].sum()), "role_agreement": m["agreement"],
           "yaw_error_deg_mean": (sum(yaw) / len(yaw) * 180 / math.pi) if yaw else None,
           "auto_alpha": {"mean": float(np.nanmean(m["alphas"])), "min": float(np.nanmin(m["alphas"])),
                          "max": float(np.nanmax(m["alphas"])), "undetected": int(np.isnan(m["alphas"]).sum())},
           "mask_iou_mean": float(np.nanmean(m["ious"])), "mask_iou_min": float(np.nanmin(m["ious"])),
           "command": f"python -m harness bench detection --task {args.task} --seeds {seeds} --detector {detector}"
                      + (f" --split {split}" if args.split else "")
                      + (f" --appearance {args.appearance}" if args.appearance else "")
                      + (f" --detector-path {args.detector_path}" if args.detector_path else "")}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{detector} on {args.task}, first observation of {split} episodes 0..{seeds - 1}"
              + (f" ({args.appearance} appearance)" if args.appearance else "") + ": centroid error "
              f"{res['centroid_error_cm_mean']:.2f} cm mean / {res['centroid_error_cm_max']:.2f} cm max"
              + (f" ({res['undetected']} undetected)" if res["undetected"] else "") + "; "
              f"roles {res['roles_agree']}/{seeds}"
              + (f"; yaw {res['yaw_error_deg_mean']:.1f} deg mean" if res["yaw_error_deg_mean"] is not None else "")
              + f"; mask IoU {res['mask_iou_mean']:.3f} mean ({res['mask_iou_min']:.3f} min)"
              + f"; auto-alpha {res['auto_alpha']['mean']:.3f} mean ({res['auto_alpha']['min']:.3f}.."
                f"{res['auto_alpha']['max']:.3f})")
    return 0


def cmd_detector(args) -> int:
    """``detector train``: render the training split's scenes and train the learned detector."""
    import sys

    from methods.perception.detection import DetectorConfigError
    from methods.perception.learned import TrainSpec, train_detector
    for flag, v in (("--episodes", args.episodes), ("--every", args.every), ("--steps", args.steps)):
        if v <= 0:
            raise InputError(f"{flag}: must be positive, got {v}")
    try:
        spec = TrainSpec(task=args.task, episodes=args.episodes, every=args.every, steps=args.steps,
                         image_size=args.image_size, seed=args.seed, factor=args.factor, appearance=args.appearance)
    except DetectorConfigError as e:
        raise InputError(f"--{str(e).split(':')[0].replace('_', '-')}: {str(e).split(': ', 1)[-1]}") from None
    writable_dir(args.out, "--out")
    out = args.out
    from methods.checkpoint import CheckpointError
    try:
        rec = train_detector(spec, out, progress=lambda m: print(m, file=sys.stderr, flush=True), resume=args.resume)
    except CheckpointError as e:
        raise InputError(f"--resume: {e}") from None
    if args.json:
        print(json.dumps(rec))
    else:
        print(f"learned detector for {args.task}: {rec['images']} images ({rec['episodes']} episodes, {rec['frames']} "
              f"frames x {len(rec['cameras'])} cameras), {rec['parameters']} parameters, loss {rec['final_loss']:.4f}, "
              f"training-set IoU " + ", ".join(f"{k} {v:.3f}" for k, v in rec["train_iou"].items())
              + f"; rendered in {rec['render_s']:.0f} s, trained in {rec['train_s']:.0f} s -> {out}/detector.pt")
    return 0
