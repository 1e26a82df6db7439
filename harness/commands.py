"""The sweep, status and train commands (and eval's checkpoint loading)."""
from __future__ import annotations

import json
import os
import sys

from harness.errors import InputError, method_class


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


# ------------------------------------------------------------------ train
def cmd_train(args) -> int:
    from harness.cli import _check_common
    from harness.spec import parse_override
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
    args.image_size = args.image_size or getattr(runner.config, "image_size", None) or 128
    cams = _check_common(args)
    out = args.out or os.path.join("runs", "train", f"{cls.name}_{'+'.join(tasks)}_d{args.demos}_s{args.seed}")
    from harness.cli import _writable_dir
    _writable_dir(out, "--out")
    datasets = []
    for t in tasks:
        spec = DemoSpec(task=t, split="train", num=args.demos, fas=args.fas, nsv=args.nsv, appearance=args.appearance,
                        cameras=cams, image_size=args.image_size)
        datasets.append(record_demos(spec, os.path.join(out, "datasets"), progress=not args.json))
    got = runner.train(datasets, os.path.join(out, "checkpoints"), policy=args.policy, progress=not args.json)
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
        done, failed = store.done_ids(), set(store.failed())
        if args.json:
            print(json.dumps({"run_dir": run_dir, **plan_json(plan, done, failed)}, default=str))
        else:
            print(dry_run_text(plan, done, failed, run_dir))
        return 0
    from harness.cli import _writable_dir
    _writable_dir(run_dir, "output")
    from harness.execute import run_sweep
    # stdout carries only the summary: what Ray prints there goes to stderr meanwhile
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        summary = run_sweep(plan, run_dir, address=args.address, num_cpus=args.num_cpus,
                            progress=not args.no_progress)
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


def summary_text(s: dict) -> str:
    from harness.execute import _dur
    c = s["cells"]
    lines = [f"sweep {s['name']}: {c['done']} cells done, {c['failed']} failed, {c['stopped']} not finished, "
             f"{c['skipped']} skipped; {s['stages_run']} stages run, {s['stages_reused']} reused; {_dur(s['elapsed_s'])}"]
    if s["stopped"]:
        lines.append("stopped: rerun the same command to resume")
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


# ------------------------------------------------------------------ status
def cmd_status(args) -> int:
    from harness.execute import _dur
    from harness.store import Store
    store = Store(args.run_dir)
    pp = store.path("plan.json")
    if not os.path.isfile(pp):
        raise InputError(f"{args.run_dir}: not a sweep run folder (no plan.json)")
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
            k = kinds.setdefault(s["kind"], {"total": 0, "done": 0, "running": 0, "failed": 0})
            k["total"] += 1
            k["done"] += s["id"] in done
            k["running"] += s["id"] in running
            k["failed"] += s["id"] in failed
    order = ("demos", "train", "select", "shard", "test")
    kinds = dict(sorted(kinds.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))
    out = {"name": planned["name"], "run_dir": store.root, "state": "running" if holder else "stopped",
           "pid": holder, "cells": cells, "stages": kinds,
           "evaluations_recorded": sum(1 for s in done if s.startswith("eval-")),
           "evaluation_shards_recorded": sum(1 for s in done if s.startswith("shard-eval-")),
           "eta_s": live.get("eta_s") if live else None, "running": live["running"] if live else [],
           "failed": {s: failures[s].get("error") for s in failed},
           "cell_status": dict(per)}
    if args.rebuild:
        if holder:
            raise InputError(f"--rebuild: a sweep is running in {args.run_dir} (pid {holder}); it rebuilds when done")
        import yaml

        from harness.plan import build_plan
        from harness.spec import validate_doc
        with open(store.path("spec.yaml")) as f:
            out["rebuilt"] = store.rebuild(build_plan(validate_doc(yaml.safe_load(f))))
    if args.json:
        print(json.dumps(out, default=str))
        return 0
    print(f"sweep {out['name']} ({out['state']}{', pid ' + str(holder) if holder else ''}): " +
          ", ".join(f"{v} {k}" for k, v in cells.items()) + " cells")
    for k, v in kinds.items():
        print(f"  {k:<7} {v['done']}/{v['total']} done, {v['running']} running, {v['failed']} failed")
    print(f"  validation evaluations recorded: {out['evaluations_recorded']}"
          + (f" (+ {out['evaluation_shards_recorded']} shards)" if out["evaluation_shards_recorded"] else "")
          + (f"; ETA {_dur(out['eta_s'])}" if out["eta_s"] else ""))
    for r in out["running"]:
        print(f"  running {r['id']} ({r['kind']}, {r['cell']}, attempt {r.get('attempt', 1)})")
    for s, e in out["failed"].items():
        print(f"  failed {s}: {e}")
    return 0
