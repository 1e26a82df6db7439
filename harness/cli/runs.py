"""The commands over run folders: ``sweep``, ``tune``, ``status``."""
from __future__ import annotations

import json
import os
import sys

from harness.cli.errors import InputError
from harness.cli.inputs import writable_dir
from harness.cli.text import fmt_duration, parse_duration


# ------------------------------------------------------------------ sweep
def _load(args):
    from harness.sweep.plan import build_plan
    from harness.sweep.load import load_spec
    spec = load_spec(args.file, args.profile, args.overrides)
    run_dir = args.out or spec.out_dir(os.getcwd())
    return spec, build_plan(spec), run_dir


def wall_text(plan, done: set, run_dir: str, shape) -> tuple[str, dict]:
    """The dry run's line on the wall time on a cluster of ``shape`` (harness/sweep/wall.py), and
    the same as JSON."""
    from harness.sweep import cost
    from harness.sweep.wall import wall_seconds
    try:
        secs, missing = wall_seconds(plan, done, cost.measured_rates(cost.record_dirs(run_dir)), shape,
                                     cost.resumed_steps(plan, done, run_dir))
    except ValueError as e:
        raise InputError(f"--cluster: {e}") from None
    if secs is None:
        return (f"wall time on {shape}: not estimated, no measured rate: {', '.join(missing)}",
                {"cluster": str(shape), "wall_s": None, "unmeasured": missing})
    return (f"wall time on {shape}: {fmt_duration(secs)} (the stages replayed on that cluster at their measured rates, "
            f"each cell's in order)", {"cluster": str(shape), "wall_s": secs, "unmeasured": []})


def dry_run_text(plan, done: set, failed: set, run_dir: str, shape=None) -> str:
    from harness.sweep.plan import plan_json
    d = plan_json(plan, done, failed)
    cnt = d["counts"]
    lines = [f"sweep {plan.spec.name} (profile {plan.spec.profile}) -> {run_dir}",
             f"cells: {cnt['cells']} ({cnt['runnable']} runnable, {cnt['skipped']} skipped), {cnt['cells_done']} done"]
    st = ", ".join(f"{k} {v['done']}/{v['total']} done" for k, v in cnt["stages"].items())
    lines.append(f"stages: {st or 'none'} (select runs several validation evaluations)")
    lines += shards_text(plan)
    from harness.sweep import cost
    lines.append(cost.estimate(plan, done, cost.measured_rates(cost.record_dirs(run_dir)),
                               cost.resumed_steps(plan, done, run_dir)).text())
    if shape is not None:
        lines.append(wall_text(plan, done, run_dir, shape)[0])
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
    from harness.sweep.plan import shard_slices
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
    from harness.sweep.store import Store
    from harness.sweep.storage import Storage
    spec, plan, run_dir = _load(args)
    store = Store(run_dir)
    if not args.storage_sync > 0:
        raise InputError(f"--storage-sync: must be positive seconds, got {args.storage_sync:g}")
    # a URI no filesystem opens: one line, exit 2; none given: the one this run folder's stages used
    storage = Storage(args.storage or Storage.recorded(run_dir), run_dir)
    shape = None
    if args.cluster is not None:
        from harness.sweep.wall import parse_shape
        if not args.dry_run:
            raise InputError("--cluster: only with --dry-run")
        try:
            shape = parse_shape(args.cluster)
        except ValueError as e:
            raise InputError(f"--cluster: {e}") from None
    if args.dry_run:
        from harness.sweep.plan import plan_json
        from harness.sweep.store import stages_to_redo
        # a recorded stage whose files are gone and still needed runs again (harness/sweep/store.py)
        done = store.done_ids() - {sid for c in plan.runnable for sid in stages_to_redo(c, store, storage.exists)}
        failed = set(store.failed())
        if args.json:
            from harness.sweep import cost
            est = cost.estimate(plan, done, cost.measured_rates(cost.record_dirs(run_dir)),
                                cost.resumed_steps(plan, done, run_dir))
            extra = {"wall": wall_text(plan, done, run_dir, shape)[1]} if shape is not None else {}
            print(json.dumps({"run_dir": run_dir, **plan_json(plan, done, failed), "cost": est.as_dict(), **extra},
                             default=str))
        else:
            print(dry_run_text(plan, done, failed, run_dir, shape))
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
        from harness.sweep.collect import collect_sweep
        summary = collect_sweep(plan, run_dir, tuple(args.merge))
        print(json.dumps(summary, default=str) if args.json else collect_text(summary))
        return 0
    from harness.sweep.execute import run_sweep
    # stdout carries only the summary: what Ray prints there goes to stderr meanwhile
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        summary = run_sweep(plan, run_dir, address=args.address, num_cpus=args.num_cpus,
                            progress=not args.no_progress, time_limit_s=time_limit_s,
                            storage=storage.uri, storage_sync_s=args.storage_sync)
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
    """An Optuna study of a tune file (harness/tune/)."""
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
def cmd_reproduce(args) -> int:
    import re
    import tempfile

    from harness.reproduce import reproduce
    if not 0.0 < args.alpha < 1.0:
        raise InputError(f"--alpha: {args.alpha} is not between 0 and 1")
    out = args.out
    if out is None:
        base = os.path.join("runs", "reproduce")
        os.makedirs(base, exist_ok=True)
        out = tempfile.mkdtemp(prefix=re.sub(r"[^A-Za-z0-9_.-]+", "_", args.cell) + "-", dir=base)
    writable_dir(out, "out")
    sys.stdout.flush()
    return reproduce(args.run_dir, args.cell, out, num_cpus=args.num_cpus, address=args.address,
                     progress=not args.no_progress, judge=args.judge, alpha=args.alpha)


def cmd_status(args) -> int:
    from harness.sweep.store import Store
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
    from harness.sweep.plan import STAGE_KINDS as order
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

        from harness.sweep.plan import build_plan
        from harness.sweep.load import validate_doc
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
    from harness.sweep.provenance import stale_reason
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
