"""What a report reads of a run folder beside ``results/*.parquet``: the training logs, the
failure causes per cell, and the evaluation videos (each function reads files only).

- :func:`load_training_logs`: ``checkpoints/<train id>/*train_log.csv`` (the methods' CSV logs),
  joined to their cell and policy by ``records/<train id>.json`` and to the cell's tasks and label
  by ``plan.json``; long form, one row per (train stage, logged step);
- :func:`load_failures`: results.parquet's ``failures`` JSON column, one row per (cell, task, cause);
- :func:`load_videos`: the sidecars ``videos/**/<episode>.json`` that harness/evaluation/video.py writes beside
  each MP4, with every path made relative to the run folder.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd

#: the column of a training log that is its total loss (VoxAct-B: ``total``; ACT / Diffusion Policy: ``loss``)
TOTAL_LOSS = ("total", "loss")
TRAINING_COLUMNS = ("cell", "method", "task", "policy", "train", "step", "loss", "trans_err_voxels")
FAILURE_COLUMNS = ("cell", "method", "task", "cause", "episodes")


def plan_cells(run: Path) -> dict[str, dict]:
    """The run's planned cells by id (plan.json), none where it has no plan."""
    try:
        plan = json.loads((run / "plan.json").read_text())
    except (OSError, ValueError):
        return {}
    return {c["id"]: c for c in plan.get("cells", [])}


def load_training_logs(run_dir: Path | str) -> pd.DataFrame:
    """Every train stage's CSV log (columns :data:`TRAINING_COLUMNS`; ``trans_err_voxels`` is NaN
    for methods that do not log it); empty when the run trained nothing."""
    run = Path(run_dir)
    cells = plan_cells(run)
    rows = []
    for rec_path in sorted((run / "records").glob("train-*.json")):
        try:
            rec = json.loads(rec_path.read_text())
        except (OSError, ValueError):
            continue
        tid, policy = rec.get("id", rec_path.stem), str(rec.get("policy", "policy"))
        d = run / "checkpoints" / tid
        logs = [p for p in (d / f"{policy}_train_log.csv", d / "train_log.csv") if p.is_file()]
        if not logs:
            continue
        try:
            log = pd.read_csv(logs[0])
        except (OSError, ValueError, pd.errors.ParserError):
            continue
        total = next((c for c in TOTAL_LOSS if c in log.columns), None)
        if total is None or "step" not in log.columns or log.empty:
            continue
        cid = str(rec.get("cell", ""))
        cell = cells.get(cid, {})
        parts = cid.split("/")
        rows.append(pd.DataFrame({
            "cell": cid, "method": cell.get("label") or str(rec.get("method", "")),
            "task": "+".join(cell.get("tasks", [])) or (parts[1] if len(parts) > 1 else ""),
            "policy": policy, "train": tid, "step": pd.to_numeric(log["step"], errors="coerce"),
            "loss": pd.to_numeric(log[total], errors="coerce"),
            "trans_err_voxels": (pd.to_numeric(log["trans_err_voxels"], errors="coerce")
                                 if "trans_err_voxels" in log.columns else float("nan"))}))
    if not rows:
        return pd.DataFrame(columns=list(TRAINING_COLUMNS))
    return pd.concat(rows, ignore_index=True).dropna(subset=["step", "loss"])[list(TRAINING_COLUMNS)]


def load_failures(run_dir: Path | str) -> pd.DataFrame:
    """Test episodes per (cell, task, outcome) from results.parquet's ``failures`` column
    (columns :data:`FAILURE_COLUMNS`; ``cause`` "success" for the successes); empty without it."""
    path = Path(run_dir) / "results" / "results.parquet"
    try:
        df = pd.read_parquet(path)
    except Exception:  # noqa: BLE001 - pyarrow raises several types; no file: no breakdown
        return pd.DataFrame(columns=list(FAILURE_COLUMNS))
    if "failures" not in df.columns or "cell" not in df.columns:
        return pd.DataFrame(columns=list(FAILURE_COLUMNS))
    if "split" in df.columns:
        df = df[df["split"] == "test"]
    rows = []
    for _, r in df.iterrows():
        try:
            counts = json.loads(r["failures"]) if r["failures"] else {}
        except (TypeError, ValueError):
            continue
        label = r["method_label"] if "method_label" in df.columns and isinstance(r["method_label"], str) \
            and r["method_label"] else r["method"]
        for cause, n in counts.items():
            rows.append({"cell": str(r["cell"]), "method": str(label), "task": str(r["task"]),
                         "cause": str(cause), "episodes": int(n)})
    return pd.DataFrame(rows, columns=list(FAILURE_COLUMNS))


def load_videos(run_dir: Path | str, relative_to: Path | str | None = None) -> list[dict]:
    """Every evaluation video of the run (its sidecar's fields; ``video``, ``first``, ``last`` and
    ``voxels`` relative to ``relative_to``, by default the run folder; ``cell``: the folder under
    ``videos/`` less the task), in folder order. A sidecar whose MP4 is missing is left out."""
    run = Path(run_dir)
    base = Path(os.path.relpath(run.resolve(), Path(relative_to).resolve())) if relative_to is not None else Path(".")
    out = []
    for side in sorted((run / "videos").glob("**/*.json")):
        try:
            v = json.loads(side.read_text())
        except (OSError, ValueError):
            continue
        d = side.parent
        if not isinstance(v, dict) or not (d / str(v.get("video", ""))).is_file():
            continue
        rel = d.relative_to(run)
        v.update({k: (base / rel / v[k]).as_posix() for k in ("video", "first", "last") if v.get(k)})
        v["voxels"] = [(base / rel / p).as_posix() for p in v.get("voxels", [])]
        v["cell"] = "/".join(rel.parts[1:-1])
        out.append(v)
    return out
