"""A run's results as the long-form frame of :mod:`reports.data`: ``RUN/results/results.parquet``,
what the run folder's records and spec add to its rows, the checkpoint search, several runs as one.

The results store of the harness is a parquet file, ``RUN_DIR/results/results.parquet``, read
by :func:`load_results`. Its columns (more are allowed and ignored):

``schema_version``  int, must equal :data:`REPORT_SCHEMA_VERSION` on every row.
``table, method, task, demos, variant, seed, success``  as in :mod:`reports.data` (seed an int).
``detector``        the perception detector the cell used, e.g. ``owlvit_sam`` or a stand-in:
                    ``sim_mask`` (any ``sim_*``) or ``ground_truth``; ``""`` for methods without
                    one. Stand-in cells are marked in the tables.
``n_seeds_asked``   how many seeds the sweep asked for that cell (the captions say so; the seeds
                    a cell has are counted from its rows, never taken from here).
``split``           optional; ``"val"`` or ``"test"``. When present only ``"test"`` rows count.
``git_commits``     optional; the distinct commits (comma-separated) of the records the row comes
                    from (its demos, training, selection and test); ``git_commit`` (the test
                    record's) when it is absent.
``git_dirty``       optional; whether any of them was made from a tree with uncommitted changes.
``git_dirty_stages``  optional; which of them ("<stage kind>@<commit>", comma-separated).
``code_versions``   optional; JSON, component ("task open_drawer", "runner act", "demo schema") ->
                    the distinct versions among the row's records. Results written before the
                    column existed have these two computed from the run folder's records (its
                    plan.json and records/, as the store does) where the folder has them.
                    A cell is marked in the tables (and named, with what differs, in a warning by
                    ``python -m harness report``) where its records, or the seeds it averages, come
                    from a tree with uncommitted changes or hold a component at two versions; not
                    where its stages merely ran at several commits (a resumed or merged sweep).
``tags``, ``runner``, ``profile``  optional; the runner's tags (JSON), the runner's key and the
                    sweep profile (``smoke``, ``cpu``, ``paper``): the cell's stand-ins and upper
                    bound (reports/standins.py) and the profile its numbers come from.

The schema (columns, table ids, version) is defined once, in ``reports/schema.py``; the records
are read through ``reports/records.py`` (the harness's store writes both).

Optionally ``RUN_DIR/results/checkpoints.parquet`` (:func:`load_checkpoints`) holds the
checkpoint search: columns ``cell, policy, checkpoint_step, success``, one row per validation
evaluation of a policy's checkpoint; ``policy`` is whatever the method trains (``acting`` and
``stabilizing`` for VoxAct-B, ``left`` and ``right`` for Bimanual PerActs, ``policy`` for the
one-policy methods). :func:`load_checkpoints` adds ``chosen``: whether the cell's test record
used that checkpoint (from results.parquet's optional ``cell`` and ``checkpoints`` columns).
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from .data import KEY_COLUMNS, LONG_COLUMNS, ReportInputError, fill_training_free
from .records import RunRecords
from .runfolder import plan_cells
from .schema import CHECKPOINT_COLUMNS, RESULTS_COLUMNS  # the results schema, which the harness's store writes
from .schema import SCHEMA_VERSION as REPORT_SCHEMA_VERSION


def load_results(run_dir: Path | str) -> pd.DataFrame:
    """Read ``run_dir/results/results.parquet`` into the long-form frame (test split only).

    Raises :class:`ReportInputError` (one-line message) when the folder or the file is missing,
    unreadable, lacks a required column, has another ``schema_version``, holds no test rows,
    or has a success outside 0..100 or a non-integer demos / seed / n_seeds_asked.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise ReportInputError(f"run folder not found: {run}")
    path = run / "results" / "results.parquet"
    if not path.is_file():
        raise ReportInputError(f"no results in {run}: {path.relative_to(run)} not found")
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types; all mean "not a readable parquet"
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ReportInputError(f"cannot read {path}: {first}") from exc
    missing = [c for c in RESULTS_COLUMNS if c not in df.columns]
    if missing:
        raise ReportInputError(f"{path} lacks required columns: {', '.join(missing)}")
    versions = sorted({_version_text(v) for v in df["schema_version"].unique()})
    if len(df) and versions != [str(REPORT_SCHEMA_VERSION)]:
        raise ReportInputError(
            f"{path} has schema_version {', '.join(versions)}; "
            f"this report reads version {REPORT_SCHEMA_VERSION} only"
        )
    if "split" in df.columns:
        df = df[df["split"] == "test"]
    if df.empty:
        raise ReportInputError(f"no test-split results in {path}")
    success = pd.to_numeric(df["success"], errors="coerce")
    if success.isna().any() or (success < 0).any() or (success > 100).any():
        raise ReportInputError(f"{path}: success must be a percentage in 0..100 on every row")
    out = df[list(RESULTS_COLUMNS[1:])].copy()
    out["success"] = success.astype(float)
    for column in ("demos", "seed", "n_seeds_asked"):
        values = pd.to_numeric(out[column], errors="coerce")
        if values.isna().any() or (values != values.round()).any():
            raise ReportInputError(f"{path}: {column} must be an integer on every row")
        out[column] = values.astype(int)
    for column in ("table", "method", "task"):
        out[column] = out[column].astype(str)
    out["variant"] = out["variant"].fillna("").astype(str)
    out["detector"] = out["detector"].fillna("").astype(str)
    if "git_commits" in df.columns:
        out["git_commits"] = df["git_commits"].fillna("").astype(str)
    elif "git_commit" in df.columns:
        out["git_commits"] = df["git_commit"].fillna("").astype(str)
    else:
        out["git_commits"] = ""
    out["git_dirty"] = ([bool(v) if pd.notna(v) else False for v in df["git_dirty"]]
                        if "git_dirty" in df.columns else False)
    out["git_dirty_stages"] = (df["git_dirty_stages"].fillna("").astype(str)
                               if "git_dirty_stages" in df.columns else "")
    out["code_versions"] = ([_versions_of(v) for v in df["code_versions"]] if "code_versions" in df.columns
                            else [{} for _ in range(len(df))])
    if "code_versions" not in df.columns:    # written before the column: from the folder's records
        from_records = _records_provenance(run, df)
        if from_records is not None:
            for column in ("git_commits", "git_dirty", "git_dirty_stages", "code_versions"):
                out[column] = from_records[column].to_numpy()
    for column in ("tags", "runner", "profile"):
        out[column] = df[column].fillna("").astype(str) if column in df.columns else ""
    out.loc[out["runner"] == "", "runner"] = out["method"]
    if "tags" not in df.columns:     # results without tags name their detector only: its stand-in is the tags' one
        out["tags"] = [json.dumps({"detector": d}) if d else "" for d in out["detector"]]
    out["config"], out["parameters"] = _test_record_facts(run, df)
    # the simulator the test episodes ran on; results written before the column existed all ran on
    # PyBullet, then the only backend
    out["sim"] = df["sim"].fillna("pybullet").astype(str) if "sim" in df.columns else "pybullet"
    # the validation evaluations of the cell's checkpoint selection (none for results without it)
    out["selection_evaluations"] = (pd.to_numeric(df["selection_evaluations"], errors="coerce")
                                    if "selection_evaluations" in df.columns else np.nan)
    # the selection's validation success of the checkpoints the test used (results written before
    # the column: from the run folder's select records)
    out["val_score"] = (pd.to_numeric(df["val_score"], errors="coerce") if "val_score" in df.columns
                        else _selection_scores(run, df))
    # the test episodes behind a seed's success rate (NaN for results without the column)
    out["episodes"] = pd.to_numeric(df["episodes"], errors="coerce") if "episodes" in df.columns else np.nan
    out["n_seeds"] = np.nan
    _add_row_facts(out, df, run)
    # whether the runner trains; results without the column: where the test records name the
    # checkpoints they used, a test without any trained nothing; else every method is taken to
    if "trains" in df.columns:
        out["trains"] = df["trains"].fillna(True).astype(bool)
    else:
        out["trains"] = [bool(p) for p in out["policies"]] if "checkpoints" in df.columns else True
    training_free = set(out.loc[~out["trains"], "method"].astype(str))
    out = fill_training_free(out, training_free)
    return out[list(LONG_COLUMNS)].reset_index(drop=True)


def _version_text(value: object) -> str:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return repr(value)
    return str(int(number)) if number.is_integer() else str(number)


def _versions_of(text: object) -> dict[str, list[int]]:
    """results.parquet's ``code_versions`` JSON as component -> versions ({} for none)."""
    if not isinstance(text, str) or not text.strip():
        return {}
    got = json.loads(text)
    return {str(k): [int(x) for x in v] for k, v in got.items()} if isinstance(got, dict) else {}


def _records_provenance(run: Path, df: pd.DataFrame) -> pd.DataFrame | None:
    """Per row of ``df`` (results.parquet, with its ``cell`` column), the provenance columns
    computed from the run folder's records as the store computes them
    (:meth:`reports.records.RunRecords.records_provenance`); None where the folder has no
    plan.json and records, or the results no ``cell`` column."""
    if "cell" not in df.columns or not (run / "records").is_dir():
        return None
    try:
        cells = {c["id"]: c for c in json.loads((run / "plan.json").read_text()).get("cells", [])}
    except (OSError, ValueError, AttributeError):
        return None
    store = RunRecords(run)
    per_cell: dict[str, dict] = {}
    rows = []
    for cell_id in df["cell"].astype(str):
        if cell_id not in per_cell:
            c = cells.get(cell_id)
            if c is None:
                return None
            stages = [s["id"] for s in c.get("stages", [])]
            select = next((s["id"] for s in c.get("stages", []) if s.get("kind") == "select"), None)
            got = store.records_provenance(store.record_ids(stages, select))
            per_cell[cell_id] = {**got, "code_versions": _versions_of(got["code_versions"])}
        rows.append(per_cell[cell_id])
    return pd.DataFrame(rows, index=df.index)


def _selection_scores(run: Path, df: pd.DataFrame) -> list[float]:
    """Per row of ``df`` (results.parquet, with its ``cell`` column), the validation success (%)
    its cell's select record gives the chosen checkpoints (``best_score``), read through the run
    folder's plan.json; NaN where the cell has no selection or the folder no such record."""
    nan = float("nan")
    if "cell" not in df.columns:
        return [nan] * len(df)
    cells = plan_cells(run)
    store = RunRecords(run)
    out = []
    for cell_id in df["cell"].astype(str):
        stages = (cells.get(cell_id) or {}).get("stages", [])
        select = next((s["id"] for s in stages if s.get("kind") == "select"), None)
        score = (store.get(select) or {}).get("best_score") if select else None
        out.append(100.0 * float(score) if isinstance(score, (int, float)) else nan)
    return out


def _test_record_facts(run: Path, df: pd.DataFrame) -> tuple[list[str], list[str]]:
    """Per row, its test record's resolved configuration as JSON (``RUN/records/<record>.json``,
    results.parquet's ``record`` column), and the trainable parameters of the policies it ran
    ("n" or "n1,n2", in policy order), read from the train records its checkpoints name; "" where
    the run has no such record or the trainings state no count (records older than the field)."""
    if "record" not in df.columns:
        return [""] * len(df), [""] * len(df)
    seen: dict[str, tuple[str, str]] = {}
    for rid in dict.fromkeys(df["record"].fillna("").astype(str)):
        got = _read_record(run, rid) if rid else None
        config = got.get("config") if isinstance(got, Mapping) else None
        counts = []
        checkpoints = got.get("checkpoints") if isinstance(got, Mapping) else None
        for _, c in sorted((checkpoints or {}).items()):
            train = _read_record(run, str(c.get("train", ""))) if isinstance(c, Mapping) and c.get("train") else None
            n = ((train or {}).get("training") or {}).get("parameters")
            if isinstance(n, int) and n > 0:
                counts.append(str(n))
        seen[rid] = (json.dumps(config, sort_keys=True) if isinstance(config, Mapping) else "", ",".join(counts))
    rows = [seen[r] for r in df["record"].fillna("").astype(str)]
    return [c for c, _ in rows], [n for _, n in rows]


def _read_record(run: Path, rid: str) -> dict | None:
    """``RUN/records/<rid>.json``; None where it is not there (a record that is there but cannot be
    read is an error)."""
    path = run / "records" / f"{rid}.json"
    if not path.is_file():
        return None
    try:
        got = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ReportInputError(f"cannot read {path}: {' '.join(str(exc).split())[:200]}") from exc
    return got if isinstance(got, Mapping) else None


def _add_row_facts(out: pd.DataFrame, df: pd.DataFrame, run: Path) -> None:
    """The columns ``policies`` and ``tuned`` of :func:`load_results` (the module doc), from
    results.parquet's ``checkpoints`` and the run's spec (``RUN/spec.yaml``)."""
    def policies(checkpoints: object) -> str:
        try:
            got = json.loads(checkpoints) if isinstance(checkpoints, str) and checkpoints else {}
        except ValueError:
            return ""
        return ",".join(sorted(got)) if isinstance(got, Mapping) else ""
    out["policies"] = [policies(c) for c in df["checkpoints"]] if "checkpoints" in df.columns else ""
    tuned = spec_tuned(run)
    out["tuned"] = [tuned.get(m, "") for m in out["method"]]


def spec_tuned(run_dir: Path | str) -> dict[str, str]:
    """method key -> JSON of the tuning study whose best options its sweep entry took
    (``options_from``; the spec's resolved ``tuned``), from ``RUN/spec.yaml``; empty without one."""
    path = Path(run_dir) / "spec.yaml"
    try:
        doc = yaml.safe_load(path.read_text()) if path.is_file() else None
    except (OSError, yaml.YAMLError) as exc:
        raise ReportInputError(f"cannot read {path}: {' '.join(str(exc).split())[:200]}") from exc
    out: dict[str, str] = {}
    methods = ((doc or {}).get("grid") or {}).get("methods") or [] if isinstance(doc, Mapping) else []
    for entry in methods:
        if isinstance(entry, Mapping) and isinstance(entry.get("tuned"), Mapping):
            t = entry["tuned"]
            out[str(entry.get("label") or entry.get("name"))] = json.dumps(
                {"study": t.get("study"), "value": t.get("value"), "profile": t.get("profile"),
                 "trials": (t.get("trials") or {}).get("finished"), "file": t.get("file") or entry.get("options_from"),
                 "options": t.get("options")}, sort_keys=True, default=str)
    return out


def load_checkpoints(run_dir: Path | str) -> pd.DataFrame | None:
    """``run_dir/results/checkpoints.parquet`` if present (columns :data:`CHECKPOINT_COLUMNS`),
    with a boolean column ``chosen``: the checkpoints the cells' test records used."""
    path = Path(run_dir) / "results" / "checkpoints.parquet"
    if not path.is_file():
        return None
    try:
        df = pd.read_parquet(path)
    except Exception as exc:
        raise ReportInputError(f"cannot read {path}: {str(exc).splitlines()[0]}") from exc
    missing = [c for c in CHECKPOINT_COLUMNS if c not in df.columns]
    if missing:
        raise ReportInputError(f"{path} lacks required columns: {', '.join(missing)}")
    chosen = chosen_checkpoints(Path(run_dir) / "results" / "results.parquet")
    keys = zip(df["cell"].astype(str), df["policy"].astype(str), df["checkpoint_step"].astype(int), strict=True)
    return df.assign(chosen=[k in chosen for k in keys])


def chosen_checkpoints(results_path: Path) -> set[tuple[str, str, int]]:
    """(cell, policy, step) of every checkpoint a test record used, from results.parquet's
    ``cell`` and ``checkpoints`` (JSON: policy -> {"step", ...}) columns; empty without them."""
    if not results_path.is_file():
        return set()
    try:
        df = pd.read_parquet(results_path)
    except Exception as exc:  # pyarrow raises several types; all mean "not a readable parquet"
        raise ReportInputError(f"cannot read {results_path}: {str(exc).splitlines()[0]}") from exc
    if "cell" not in df.columns or "checkpoints" not in df.columns:   # an older store: none marked
        return set()
    out: set[tuple[str, str, int]] = set()
    for cell, text in zip(df["cell"], df["checkpoints"], strict=True):
        try:
            candidate = json.loads(text) if text else {}
        except (TypeError, ValueError):
            continue
        for policy, ckpt in candidate.items():
            if isinstance(ckpt, Mapping) and "step" in ckpt:
                out.add((str(cell), str(policy), int(ckpt["step"])))
    return out


def run_folders(run_dir: Path | str | Iterable[Path | str] | None) -> list[Path]:
    """One run folder, several, or none, as a list."""
    if run_dir is None:
        return []
    return [Path(run_dir)] if isinstance(run_dir, (str, Path)) else [Path(r) for r in run_dir]


def load_runs(run_dirs: Iterable[Path | str]) -> tuple[pd.DataFrame, dict[str, str], pd.DataFrame | None]:
    """Several run folders as one report's input: their results (:func:`load_results`), method
    labels and checkpoint evaluations, concatenated. A cell's seed must come from one folder:
    the same (table, method, task, demos, variant, seed) in two of them is a
    :class:`ReportInputError` naming both (two measurements of one seed would be averaged
    silently). The same cell in two tables (Table 1's VoxAct-B cell, which the ablation and
    selection sweeps share) is two keys, not a clash."""
    frames, labels, checkpoints = [], {}, []
    where: dict[tuple, Path] = {}
    for run in map(Path, run_dirs):
        df = load_results(run)
        for key in dict.fromkeys(df[[*KEY_COLUMNS, "seed"]].itertuples(index=False, name=None)):
            if key in where:
                table, method, task, demos, variant, seed = key
                raise ReportInputError(
                    f"{table} {method} {task} {demos} demos{' ' + variant if variant else ''} seed {seed} "
                    f"is in both {where[key]} and {run}: report them separately")
            where[key] = run
        frames.append(df)
        for method, label in load_method_labels(run).items():
            labels.setdefault(method, label)
        ck = load_checkpoints(run)
        if ck is not None:
            checkpoints.append((run, ck))
    if not frames:
        raise ReportInputError("RUN_DIR is required (or --paper for the paper's numbers)")
    return pd.concat(frames, ignore_index=True), labels, _merge_checkpoints(checkpoints)


def _merge_checkpoints(parts: list[tuple[Path, pd.DataFrame]]) -> pd.DataFrame | None:
    """The runs' checkpoint evaluations, one cell's once where two folders hold the same ones (a
    cell they share); a cell id whose evaluations differ between folders (another validation
    protocol) is kept for each, named ``cell (folder)``."""
    seen: dict[str, frozenset] = {}
    out = []
    for run, ck in parts:
        for cell, g in ck.groupby("cell", sort=False):
            rows = frozenset(map(tuple, g[list(CHECKPOINT_COLUMNS)].astype(str).to_numpy()))
            if cell in seen:
                if seen[cell] == rows:
                    continue
                g = g.assign(cell=f"{cell} ({run.name})")
            else:
                seen[cell] = rows
            out.append(g)
    return pd.concat(out, ignore_index=True) if out else None


def load_method_labels(run_dir: Path | str) -> dict[str, str]:
    """method -> the label its runner gave (results.parquet's optional ``method_label`` column);
    empty for results written before the column existed."""
    path = Path(run_dir) / "results" / "results.parquet"
    df = pd.read_parquet(path)
    if "method_label" not in df.columns:
        return {}
    pairs = df[["method", "method_label"]].dropna().drop_duplicates()
    return {str(m): str(lbl) for m, lbl in zip(pairs["method"], pairs["method_label"]) if str(lbl)}
