"""``harness tune FILE --dry-run``: the study a tune file would run, its search space, per-trial
budget and a cost estimate from measured stage timings, without writing anything."""
from __future__ import annotations

from typing import TYPE_CHECKING

from harness.tune.space import dist_json, first_value, space_of
from harness.tune.spec import checked_trial_spec
from harness.tune.study import check_existing, storage_of

if TYPE_CHECKING:
    from harness.tune.spec import TuneSpec


def dry_run(tune: TuneSpec, run_dir: str, storage: str | None) -> dict:
    kind, where = storage_of(tune, run_dir, storage)
    finished = check_existing(tune, kind, where)
    space = space_of(tune)
    base = checked_trial_spec(tune, {k: first_value(d) for k, d in space.items()}, "search_space")
    from harness.sweep.plan import build_plan
    plan = build_plan(base)
    cells = plan.runnable
    c0 = cells[0]
    ck = c0.config.get("checkpoint_every")
    steps = c0.config.get("steps")
    n_ck = (steps // ck + (steps % ck != 0)) if isinstance(steps, int) and isinstance(ck, int) and ck > 0 else None
    from harness.sweep.cost import measured_rates, record_dirs, stage_seconds, trial_seconds
    rates = measured_rates(record_dirs(run_dir))
    per_trial_s, unmeasured = trial_seconds(cells, tune.evaluation.val_episodes, rates)
    # the learned detectors the trials' options name: one stage each, shared by every trial
    detectors = [st for st in stage_seconds(plan, set(), rates).values() if st.kind == "detector"]
    unmeasured = sorted(set(unmeasured) | {st.what for st in detectors if st.seconds is None})
    shared_s = None if any(st.seconds is None for st in detectors) else sum(st.seconds for st in detectors)
    left = max(tune.trials - finished, 0)
    cpus = tune.resources.train.cpus
    cost = {"per_trial_cpu_hours": None if per_trial_s is None else per_trial_s * cpus / 3600.0,
            "shared_stages": len(detectors), "shared_cpu_hours": None if shared_s is None else shared_s * cpus / 3600.0,
            "unmeasured": unmeasured}
    known = per_trial_s is not None and shared_s is not None
    cost["study_cpu_hours_at_most"] = (cost["per_trial_cpu_hours"] * left + cost["shared_cpu_hours"]) if known else None
    cost["study_wall_hours_at_most"] = ((per_trial_s * -(-left // tune.parallel) + shared_s) / 3600.0) if known else None
    return {"study": tune.study_name, "storage": f"{kind}:{where}", "run_dir": run_dir, "method": tune.method,
            "profile": tune.profile, "tasks": tune.tasks, "demos": tune.demos, "seeds": tune.seeds,
            "trials": tune.trials, "finished": finished, "parallel": tune.parallel,
            "sampler": tune.sampler.model_dump(), "pruner": tune.pruner.model_dump(),
            "objective": tune.objective.model_dump(), "val_episodes": tune.evaluation.val_episodes,
            "search_space": {k: dist_json(d) for k, d in space.items()},
            "budget": {k: c0.config.get(k) for k in ("steps", "checkpoint_every", "batch_size") if k in c0.config}
            | dict(tune.budget.options),
            "per_trial": {"cells": len(cells), "train_stages": sum(len(c.train_stages) for c in cells),
                          "checkpoints_per_train": n_ck,
                          "validation_evaluations_at_most": (n_ck * sum(len(c.tasks) for c in cells)) if n_ck else None,
                          "demo_stages_shared": sorted({d.id for c in cells for d in c.demo_stages})},
            "cost": cost}


def dry_run_text(d: dict) -> str:
    lines = [f"study {d['study']} ({d['method']}, profile {d['profile']}) -> {d['run_dir']}",
             f"storage: {d['storage']} ({d['finished']} of {d['trials']} trials finished)",
             f"tasks {d['tasks']}, {d['demos']} demos, seeds {d['seeds']}; {d['parallel']} trials at once; "
             f"sampler {d['sampler']['name']} (seed {d['sampler']['seed']}), pruner {d['pruner']['name']}",
             f"objective: mean validation success over {d['val_episodes']} episodes, "
             f"{d['objective']['checkpoint']} checkpoint",
             "budget: " + ", ".join(f"{k}={v}" for k, v in d["budget"].items()),
             "search space:"]
    for k, v in d["search_space"].items():
        a = v["attributes"]
        lines.append(f"  {k:<16} " + (f"one of {a['choices']}" if "choices" in a else
                                      f"[{a['low']}, {a['high']}]" + (" log" if a.get("log") else "")))
    p = d["per_trial"]
    lines.append(f"per trial: {p['train_stages']} train stages, {p['checkpoints_per_train'] or '?'} checkpoints each, "
                 f"at most {p['validation_evaluations_at_most'] or '?'} validation evaluations (fewer when pruned); "
                 f"demos shared: {', '.join(p['demo_stages_shared'])}")
    c = d["cost"]
    if c["study_cpu_hours_at_most"] is None:
        lines.append(f"cost: not estimated, no measured rate: {', '.join(c['unmeasured'])}")
    else:
        shared = (f" and {c['shared_stages']} learned detector stage{'s' if c['shared_stages'] != 1 else ''} "
                  f"shared by the trials ({c['shared_cpu_hours']:.2f} CPU-hours)" if c["shared_stages"] else "")
        lines.append(f"cost estimate from measured stage timings, without pruning: {c['per_trial_cpu_hours']:.2f} "
                     f"CPU-hours a trial; the {d['trials'] - d['finished']} trials left{shared} at most "
                     f"{c['study_cpu_hours_at_most']:.2f} CPU-hours, {c['study_wall_hours_at_most']:.2f} h wall "
                     f"at {d['parallel']} at once")
    return "\n".join(lines)
