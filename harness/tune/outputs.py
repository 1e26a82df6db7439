"""What a study shows and writes: the live status (``RUN/tune_status.json`` and the progress line),
what ``harness status`` says of a tune run folder, and the files.

After each trial: ``RUN/trials.parquet``, ``RUN/best.yaml`` (the best trial's options; a sweep
takes them with ``{name: act, options_from: RUN/best.yaml}``; ties go to the lower slot),
``RUN/tune_status.json``; at the end ``RUN/figures/optimization_history.png`` and
``param_importances.png`` (Optuna's matplotlib plots; PED-ANOVA importances, which need no
scikit-learn) and ``RUN/summary.json``.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import time

import yaml
from pydantic import ValidationError

from harness.cli.errors import InputError
from harness.cli.text import fmt_duration
from harness.tune.spec import TuneSpec
from harness.tune.study import JOURNAL, STORAGE_FILE, best_trial, open_storage, repair_journal, storage_of, \
    study_counts
from tasks.atomic import atomic_path, atomic_write


def progress_status(tune: TuneSpec, study, inflight: dict, sweep, t0: float, walls: list[float]) -> dict:
    c = study_counts(study)
    best = best_trial(study)
    kinds: dict[str, int] = {}
    for r in sweep.snapshot().running.values():
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    left = tune.trials - c["finished"]
    eta = left * sum(walls) / len(walls) / tune.parallel if walls and left > 0 else None
    return {"study": tune.study_name, "trials": tune.trials, **c, "running": sorted(inflight),
            "best_value": best.value if best else None, "best_slot": best.user_attrs["slot"] if best else None,
            "best_params": best.params if best else None, "stages_running": kinds,
            "elapsed_s": time.time() - t0, "eta_s": eta, "updated": time.time(), "pid": os.getpid()}


def print_progress(s: dict, last: dict) -> None:
    best = f"best {s['best_value']:.3f} (slot {s['best_slot']})" if s["best_value"] is not None else "best -"
    stages = ", ".join(f"{k} {v}" for k, v in sorted(s["stages_running"].items())) or "none"
    line = (f"[{s['study']}] trials {s['finished']}/{s['trials']} done ({s['complete']} complete, "
            f"{s['pruned']} pruned, "
            f"{s['failed']} failed), {len(s['running'])} running | {best} | stages running: {stages} | "
            f"{fmt_duration(s['elapsed_s'])} elapsed" + (f", ETA {fmt_duration(s['eta_s'])}" if s["eta_s"] else ""))
    now = time.time()
    head = line.split(" | ")[:2]
    if head != last["line"].split(" | ")[:2] or now - last["t"] > 30:
        print(line, file=sys.stderr, flush=True)
        last["t"], last["line"] = now, line


def study_status(run_dir: str, storage: str | None = None) -> dict:
    """What ``harness status`` says of a tune run folder: the study's trials by outcome, the best
    so far, and what a live driver is running (read from the storage; nothing is written)."""
    import optuna

    from harness.sweep.store import Store
    store = Store(run_dir)
    try:
        with open(store.path("tune.yaml")) as f:
            tune = TuneSpec.model_validate(yaml.safe_load(f))
    except (OSError, yaml.YAMLError, ValidationError) as e:
        raise InputError(f"{run_dir}: unreadable tune.yaml ({' '.join(str(e).split())[:200]})") from None
    if storage is None and os.path.isfile(store.path(STORAGE_FILE)):
        recorded = open(store.path(STORAGE_FILE)).read().strip()
        k, _, w = recorded.partition(":")
        storage = (w if os.path.isabs(w) else store.path(w)) if k == "journal" else w
    kind, where = storage_of(tune, run_dir, storage)
    if kind == "journal" and not os.path.isfile(where):
        raise InputError(f"{run_dir}: no study journal at {where} (pass --storage URL for a study kept elsewhere)")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    holder = store.lock_holder()
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        read_from = where
        if kind == "journal":             # a copy: a live or killed driver's journal is never touched
            read_from = os.path.join(tmp, JOURNAL)
            shutil.copyfile(where, read_from)
            repair_journal(read_from)
        try:
            study = optuna.load_study(study_name=tune.study_name, storage=open_storage(kind, read_from))
        except KeyError:
            raise InputError(f"--storage: {where} holds no study {tune.study_name!r}") from None
        counts, best = study_counts(study), best_trial(study)
    live = {}
    if holder and os.path.isfile(store.path("tune_status.json")):
        try:
            live = json.load(open(store.path("tune_status.json")))
        except (OSError, ValueError):
            live = {}
    return {"study": tune.study_name, "method": tune.method, "run_dir": store.root, "storage": f"{kind}:{where}",
            "state": "running" if holder else "stopped", "pid": holder, "trials": tune.trials, **counts,
            "running": live.get("running", []), "stages_running": live.get("stages_running", {}),
            "eta_s": live.get("eta_s"), "best_value": best.value if best else None,
            "best_slot": best.user_attrs["slot"] if best else None, "best_params": best.params if best else None}


def study_status_text(s: dict) -> str:
    lines = [f"study {s['study']} ({s['method']}; {s['state']}{', pid ' + str(s['pid']) if s['pid'] else ''}): "
             f"{s['finished']}/{s['trials']} trials finished ({s['complete']} complete, {s['pruned']} pruned, "
             f"{s['failed']} failed), {len(s['running'])} running; {s['interrupted']} interrupted attempts"]
    if s["best_value"] is not None:
        lines.append(f"  best value {s['best_value']:.3f} (slot {s['best_slot']}): "
                     + ", ".join(f"{k}={v}" for k, v in s["best_params"].items()))
    else:
        lines.append("  no complete trial yet")
    if s["running"]:
        lines.append(f"  running slots {s['running']}" + (f", ETA {fmt_duration(s['eta_s'])}" if s["eta_s"] else ""))
    if s["state"] == "stopped" and s["finished"] < s["trials"]:
        lines.append("  stopped: rerun the same `harness tune` command to resume")
    return "\n".join(lines)


def trials_frame(study):
    import pandas as pd
    rows = []
    for t in study.get_trials(deepcopy=False):
        iv = dict(sorted(t.intermediate_values.items()))
        rows.append({"number": t.number, "slot": t.user_attrs.get("slot"), "state": t.state.name.lower(),
                     "interrupted": t.state.name == "FAIL" and "error" not in t.user_attrs,
                     "value": t.value, "best_step": t.user_attrs.get("best_step"),
                     "last_step": max(iv) if iv else None, "intermediate_values": json.dumps(iv),
                     "wall_s": t.user_attrs.get("wall_s"), "error": t.user_attrs.get("error"),
                     "options": json.dumps(t.user_attrs.get("options"), sort_keys=True),
                     **{f"params_{k}": v for k, v in t.params.items()},
                     "started": t.datetime_start, "finished": t.datetime_complete})
    df = pd.DataFrame(rows)
    for k in ("slot", "best_step", "last_step"):      # integers, missing where a trial has none
        if k in df:
            df[k] = df[k].astype("Int64")
    return df


def write_outputs(tune: TuneSpec, study, store, kind: str, where: str, tune_file: str) -> None:
    with atomic_path(store.path("trials.parquet"), suffix=".parquet") as tmp:
        trials_frame(study).to_parquet(tmp, index=False)
    best = best_trial(study)
    if best is None:
        return
    s = study_counts(study)
    rel = os.path.relpath(store.path("best.yaml"))
    doc = {"study": tune.study_name, "tune_file": tune_file, "method": tune.method, "profile": tune.profile,
           "storage": store.portable(f"{kind}:{where}"),     # a journal file: relative to the run folder
           "objective": f"mean validation success over {tune.evaluation.val_episodes} episodes x "
                        f"{len(tune.seeds)} seeds x {len(tune.tasks)} task entries, "
                        f"{tune.objective.checkpoint} checkpoint",
           "value": best.value, "trial": best.number, "slot": best.user_attrs["slot"],
           "best_step": best.user_attrs.get("best_step"),
           "trials": {k: s[k] for k in ("finished", "complete", "pruned", "failed")} | {"of": tune.trials},
           "params": best.params, "options": best.user_attrs["options"]}
    text = (f"# The best trial of Optuna study {tune.study_name} (python -m harness tune {tune_file} --profile "
            f"{tune.profile}).\n# A sweep takes its options with: {{name: {tune.method}, options_from: {rel}}}\n"
            + yaml.safe_dump(doc, sort_keys=False))
    atomic_write(store.path("best.yaml"), text)


def write_figures(study, store) -> dict:
    """Optuna's matplotlib plots: the optimisation history and the parameters' importances."""
    import warnings

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.importance import PedAnovaImportanceEvaluator
    from optuna.visualization import matplotlib as ovm
    out = {}
    for name, plot in (("optimization_history", lambda: ovm.plot_optimization_history(study)),
                       ("param_importances", lambda: ovm.plot_param_importances(
                           study, evaluator=PedAnovaImportanceEvaluator()))):
        path = store.path("figures", f"{name}.png")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ax = plot()
                fig = ax.figure
                with atomic_path(path, suffix=".png") as tmp:
                    fig.savefig(tmp, dpi=120, bbox_inches="tight")
                plt.close(fig)
            out[name] = path
        except Exception as e:   # noqa: BLE001 - too few trials, or no variation to attribute
            out[name] = f"not drawn: {type(e).__name__}: {' '.join(str(e).split())[:200]}"
    return out


def summary_text(s: dict) -> str:
    lines = [f"study {s['study']}: {s['finished']}/{s['trials']} trials finished ({s['complete']} complete, "
             f"{s['pruned']} pruned, {s['failed']} failed; {s['interrupted']} interrupted attempts, "
             f"their slots run again); "
             f"{fmt_duration(s['elapsed_s'])}"]
    if s["stopped"]:
        lines.append("stopped: rerun the same command to resume")
    if s["best_value"] is not None:
        lines.append(f"best: {s['best_value']:.4f} (slot {s['best_slot']}) "
                     + ", ".join(f"{k}={v}" for k, v in (s["best_params"] or {}).items()))
    if s["best_yaml"]:
        lines.append(f"best.yaml: {os.path.relpath(s['best_yaml'])}")
    lines.append(f"trials: {os.path.relpath(s['trials_parquet'])}")
    for k, v in s["figures"].items():
        lines.append(f"figure {k}: {os.path.relpath(v) if os.path.isabs(v) else v}")
    return "\n".join(lines)
