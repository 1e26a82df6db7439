"""The long-form data model of the reports, and its two sources: the paper and a run's results.

Every table generator reads one long-form pandas DataFrame, one row per
(table, method, task, demos, variant, seed), whatever the numbers came from:

``table``
    Which paper table the row belongs to, one of :data:`TABLE_IDS`
    (``sim-results``, ``abl-results``, ``multi-task-results``, ``ablation_act_diffusion``,
    ``auto-alpha``, ``new-appearances``, ``single-camera``). A run that feeds two tables
    (say the default VoxAct-B run on open_drawer, which is also the "predefined alpha"
    row of ``auto-alpha``) appears once per table.
``method``
    Method key: ``voxact_b``, ``act``, ``diffusion_policy``, ``voxposer``,
    ``bimanual_peracts``, and the ablations ``voxact_b_wo_vlm``, ``voxact_b_wo_sam``,
    ``voxact_b_wo_acting_stabilizing``, ``voxact_b_wo_arm_id``; and the reference methods
    :data:`REFERENCE_METHODS` (``expert``, ``noop``), the bounds, shown below the paper's rows.
``task``
    ``open_jar``, ``open_drawer``, ``put_item_in_drawer``, ``hand_over_item``.
``demos``
    Number of training demonstrations (int).
``variant``
    ``""`` for the default setting, else one of ``fas``, ``fas_nsv`` (ACT / Diffusion Policy
    ablation), ``alpha=0.3`` (a fixed alpha other than the predefined one), ``auto_alpha``
    (VLM-estimated alpha), ``new_appearance``, ``single_camera``.
``seed``
    Training seed (int), or None for a value that is already a mean over seeds (the paper's).
``success``
    Test success rate in percent (0..100) of that seed. Several rows with the same key and
    seed are averaged first.
``n_seeds``
    Only for pre-aggregated rows (seed None): how many seeds the value averages.
``runner``, ``profile``, ``tags``, ``config``, ``policies``, ``tuned``
    What a run's row stands on (empty for the paper's rows): the runner (the method's code; a
    sweep entry's key may differ, ``act_tuned``), the sweep's profile, the runner's tags (JSON;
    its stand-ins, :mod:`reports.standins`), the resolved configuration of the test record
    (JSON, read from ``RUN/records/<record>.json``; empty where the run has no record), the
    policies the test used (comma-separated, from ``checkpoints``) and, for a sweep entry whose
    options came from a tuning study (``options_from``, resolved into the spec's ``tuned``), that
    study (JSON: study, value, trials, file).

The results store of the harness is a parquet file, ``RUN_DIR/results/results.parquet``, read
by :func:`load_results`. Its columns (more are allowed and ignored):

``schema_version``  int, must equal :data:`REPORT_SCHEMA_VERSION` on every row.
``table, method, task, demos, variant, seed, success``  as above (seed an int).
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
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from .records import RunRecords
from .schema import (  # the results schema, which the harness's store writes
    CHECKPOINT_COLUMNS,
    RESULTS_COLUMNS,
    TABLE_IDS,
)
from .schema import SCHEMA_VERSION as REPORT_SCHEMA_VERSION

KEY_COLUMNS: tuple[str, ...] = ("table", "method", "task", "demos", "variant")
LONG_COLUMNS: tuple[str, ...] = (*KEY_COLUMNS, "seed", "success", "n_seeds", "detector", "n_seeds_asked",
                                 "git_commits", "git_dirty", "sim", "selection_evaluations", "episodes", "trains",
                                 "git_dirty_stages", "code_versions", "tags", "runner", "profile", "config",
                                 "policies", "tuned", "parameters")
AGG_COLUMNS: tuple[str, ...] = (
    *KEY_COLUMNS, "mean", "std", "ci_lo", "ci_hi", "n_seeds", "n_seeds_asked", "detector", "stand_in",
    "git_commits", "git_dirty",
    "mixed_provenance",        # marked: a dirty tree, or a component at two code versions (provenance_note says which)
    "provenance_note",         # what is not one clean commit's code ("" where nothing is)
    "sim",
    "selection_evaluations",   # mean over seeds of the validation evaluations the checkpoint selection cost
    "n_episodes",              # test episodes summed over the seeds (NaN where a row does not say)
    "trains",                  # False for a method that trains nothing (one evaluation, no seeds); else True
    # what a cell stands on (the same names and forms as the captions' facts of reports/tables.py):
    "episodes_per_seed",       # the distinct test-episode counts of its seeds, comma-separated ("" unknown)
    "runner", "profile",       # the runners and profiles of its rows, comma-separated ("" for the paper's)
    "stand_ins",               # JSON [[component, code], ...]: every stand-in of its rows (reports.standins)
    "upper_bound",             # why the cell is an upper bound of the paper's method (standins.upper_bound); ""
    "configs",                 # JSON list of the distinct resolved configurations of its test records
    "policies",                # the policies its tests used, comma-separated
    "tuned",                   # JSON of the tuning study its options came from; "" for none
    "parameters",              # the distinct trainable-parameter counts of its policies, comma-separated
                               # (their train records' ``training.parameters``; "" where none says)
)

# The reference methods: the scripted expert (the demonstrator, an upper bound) and noop (both arms
# hold still, a lower bound). Not in the paper; the tables show them as reference rows below the
# paper's rows, the figures as reference lines.
REFERENCE_METHODS: tuple[str, ...] = ("expert", "noop")

# Methods that do not train (results.parquet's ``trains`` column, from ``Runner.trains()``): their
# results do not depend on the number of demonstrations, and the paper prints one run in both demo
# columns of Table 1 ("VoxPoser does not have training, so its 10 and 100 results are identical").
# A run that has such a method's result for one of a table's demo columns only (the smoke profile
# runs the 10-demo column) shows it in the others. Results without the column fill nothing.
TRAINING_FREE_DEMOS: dict[str, tuple[int, ...]] = {"sim-results": (10, 100)}

# Demonstrations of the appendix experiments: the paper's text trains them on 10 demos (the
# setting of the main open_drawer result they are compared with); the YAML does not repeat it.
APPENDIX_DEMOS = 10


class ReportInputError(Exception):
    """Input a report cannot be built from; the message is one line meant for the user."""


#: the paper's published facts, kept in the repository (package data of ``reports``): its numbers,
#: and the layout of its tables (what ``report --paper`` must reproduce; read by the tests)
PAPER_DIR = Path(__file__).resolve().parent / "paper"


def default_paper_path() -> Path:
    """``reports/paper/published_results.yaml``: the paper's numbers (its header names the source)."""
    return PAPER_DIR / "published_results.yaml"


def default_paper_tables_path() -> Path:
    """``reports/paper/published_tables.yaml``: the layout of the paper's Tables 1-5 (header lines,
    spans, rules, rows, bold cells, shaded rows) as read off its LaTeX source."""
    return PAPER_DIR / "published_tables.yaml"


def read_paper_yaml(path: Path | str | None = None) -> dict[str, Any]:
    p = Path(path) if path is not None else default_paper_path()
    if not p.is_file():
        raise ReportInputError(f"paper results not found: {p}")
    with p.open() as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict):
        raise ReportInputError(f"paper results {p} is not a mapping")
    return data


def _row(table: str, method: str, task: str, demos: int, variant: str, success: float | None,
         n_seeds: int) -> dict[str, Any] | None:
    if success is None:  # null in the YAML: not run ("-" in the paper)
        return None
    return {
        "table": table, "method": method, "task": task, "demos": int(demos), "variant": variant,
        "seed": None, "success": float(success), "n_seeds": int(n_seeds), "detector": None,
        "n_seeds_asked": int(n_seeds),
    }


def _paper_rows(doc: Mapping[str, Any]) -> Iterable[dict[str, Any] | None]:
    sim = doc["sim_results"]
    for method, per_task in sim["rows"].items():
        for task in sim["tasks"]:
            for demos, value in zip(sim["demos"], per_task[task], strict=True):
                yield _row("sim-results", method, task, demos, "", value, sim["seeds"])

    abl = doc["ablations"]
    for method, value in abl["rows"].items():
        yield _row("abl-results", method, abl["task"], abl["demos"], "", value, abl["seeds"])

    multi = doc["multi_task"]
    for method, per_task in multi["rows"].items():
        for task, value in per_task.items():
            yield _row("multi-task-results", method, task, multi["demos"], "", value, multi["seeds"])

    actdp = doc["act_dp_ablation"]
    for method, per_task in actdp["rows"].items():
        for task, values in per_task.items():
            for variant, value in zip(actdp["variants"], values, strict=True):
                yield _row("ablation_act_diffusion", method, task, actdp["demos"], variant, value,
                           actdp["seeds"])

    app = doc["appendix_experiments"]
    auto = app["auto_alpha"]
    yield _row("auto-alpha", "voxact_b", "open_drawer", APPENDIX_DEMOS, "", auto["predefined_alpha"],
               auto["seeds"])
    yield _row("auto-alpha", "voxact_b", "open_drawer", APPENDIX_DEMOS, "auto_alpha",
               auto["estimated_alpha"], auto["seeds"])
    new = app["new_appearances"]
    for task, per_method in new.items():
        if task == "seeds":
            continue
        for method, value in per_method.items():
            yield _row("new-appearances", method, task, APPENDIX_DEMOS, "new_appearance", value,
                       new["seeds"])
    cam = app["single_camera"]
    yield _row("single-camera", "voxact_b", "open_drawer", APPENDIX_DEMOS, "single_camera",
               cam["front_only"], cam["seeds"])
    yield _row("single-camera", "voxact_b", "open_drawer", APPENDIX_DEMOS, "",
               cam["front_and_wrists"], cam["seeds"])


def load_paper(path: Path | str | None = None) -> pd.DataFrame:
    """The paper's numbers (published_results.yaml) as the long-form frame, one row per cell.

    Cells the paper did not run (null) have no row. ``seed`` is None and ``n_seeds`` holds the
    number of training seeds the paper averaged.
    """
    doc = read_paper_yaml(path)
    try:
        rows = [r for r in _paper_rows(doc) if r is not None]
    except (KeyError, TypeError, ValueError) as exc:
        raise ReportInputError(f"paper results are not in the expected layout: {exc!r}") from exc
    df = pd.DataFrame(rows, columns=list(LONG_COLUMNS))
    df["seed"] = df["seed"].astype(object)
    return df


def paper_hyperparameters(path: Path | str | None = None) -> dict[str, dict[str, Any]]:
    """The ``hyperparameters`` section of the YAML: method -> {parameter: value}."""
    doc = read_paper_yaml(path)
    return {str(m): dict(cfg) for m, cfg in doc.get("hyperparameters", {}).items()}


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


def fill_training_free(df: pd.DataFrame, training_free: set[str]) -> pd.DataFrame:
    """Copy the rows of the ``training_free`` methods into the demo columns of
    :data:`TRAINING_FREE_DEMOS` that they lack (same table, task, variant and seed)."""
    extra = []
    for table, demos in TRAINING_FREE_DEMOS.items():
        sel = df[(df["table"] == table) & df["method"].isin(sorted(training_free))]
        if sel.empty:
            continue
        for _, group in sel.groupby(["method", "task", "variant", "seed"], sort=False, dropna=False):
            have = set(int(d) for d in group["demos"])
            src = group[group["demos"] == min(have)]
            for d in demos:
                if d not in have:
                    extra.append(src.assign(demos=int(d)))
    if not extra:
        return df
    return pd.concat([df, *extra], ignore_index=True)


def _version_text(value: object) -> str:
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return repr(value)
    return str(int(number)) if number.is_integer() else str(number)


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


def provenance_warnings(agg: pd.DataFrame) -> list[str]:
    """One line per aggregated cell that is not one clean commit's code, saying what is not
    (``provenance_note``: a dirty tree's records, a component at two versions)."""
    out = []
    if agg.empty or "mixed_provenance" not in agg.columns:
        return out
    for _, r in agg[agg["mixed_provenance"].fillna(False).astype(bool)].iterrows():
        out.append(f"{r['table']}/{r['method']}/{r['task']}/d{int(r['demos'])}"
                   + (f"/{r['variant']}" if r["variant"] else "") + f": {r['provenance_note']}")
    return out


def _distinct(group: pd.DataFrame, column: str) -> list[str]:
    return list(dict.fromkeys(str(v) for v in group.get(column, pd.Series(dtype=object)).dropna() if str(v)))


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


def _provenance_of(group: pd.DataFrame) -> tuple[bool, str]:
    """Whether a cell's rows (its seeds) are not one clean commit's code, and what: the records
    made from a tree with uncommitted changes, and each component at more than one version."""
    why = []
    dirty = any(bool(v) for v in group.get("git_dirty", pd.Series(dtype=object)).dropna())
    if dirty:
        stages = sorted({x for v in group.get("git_dirty_stages", pd.Series(dtype=object)).dropna()
                         for x in str(v).split(",") if x})
        why.append("records made from a tree with uncommitted changes"
                   + (f" ({', '.join(s.replace('@', ' at ') for s in stages)})" if stages else ""))
    versions: dict[str, set[int]] = {}
    for v in group.get("code_versions", pd.Series(dtype=object)).dropna():
        for k, vs in (v if isinstance(v, Mapping) else {}).items():
            versions.setdefault(k, set()).update(vs)
    for k, vs in sorted(versions.items()):
        if len(vs) > 1:
            why.append(f"{k} at " + " and ".join(f"v{x}" for x in sorted(vs)))
    return bool(why), "; ".join(why)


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


def _cell_facts(group: pd.DataFrame, seeded: pd.DataFrame) -> dict[str, Any]:
    """What a cell stands on (:data:`AGG_COLUMNS`' last ones): its seeds' test-episode counts, its
    runners and profiles, its stand-ins and upper bound (reports/standins.py, from the rows' tags)
    and its test records' configurations; empty for the paper's rows, which carry none."""
    from .standins import in_legend_order, stand_ins, upper_bound
    found: dict[tuple[str, str], None] = {}
    bounds: list[str] = []
    runners = [str(r) for r in group.get("runner", pd.Series(dtype=object)).dropna() if str(r)]
    for runner, tags in zip(group.get("runner", pd.Series([None] * len(group), index=group.index)),
                            group.get("tags", pd.Series([None] * len(group), index=group.index)), strict=True):
        if not isinstance(runner, str) or not runner:     # the paper's rows
            continue
        found.update(dict.fromkeys(stand_ins(runner, tags).items()))
        why = upper_bound(runner, tags)
        if why and why not in bounds:
            bounds.append(why)
    ranked = in_legend_order(found)
    episodes = ""
    if len(seeded) and "episodes" in seeded:
        per_seed = pd.to_numeric(seeded.groupby("seed")["episodes"].mean(), errors="coerce")
        if len(per_seed) and per_seed.notna().all():
            episodes = ",".join(str(int(e)) for e in sorted(set(per_seed.round().astype(int))))
    configs = list(dict.fromkeys(str(c) for c in group.get("config", pd.Series(dtype=object)).dropna() if str(c)))
    return {
        "episodes_per_seed": episodes,
        "runner": ",".join(dict.fromkeys(runners)),
        "profile": ",".join(dict.fromkeys(str(p) for p in group.get("profile", pd.Series(dtype=object)).dropna()
                                          if str(p))),
        "stand_ins": json.dumps([list(p) for p in ranked]),
        "upper_bound": "; ".join(bounds),
        "configs": json.dumps([json.loads(c) for c in configs], sort_keys=True),
        "policies": ",".join(sorted({p for v in _distinct(group, "policies") for p in v.split(",") if p})),
        "tuned": (_distinct(group, "tuned") or [""])[0],     # a cell is one sweep entry: one study at most
        "parameters": ",".join(str(n) for n in sorted({int(x) for v in _distinct(group, "parameters")
                                                      for x in v.split(",") if x})),
    }


def is_stand_in_detector(detector: object) -> bool:
    """True for detectors that replace the paper's perception: ``sim_*`` or ``ground_truth``."""
    if not isinstance(detector, str):
        return False
    return detector.startswith("sim_") or detector == "ground_truth"


def bootstrap_ci(values: np.ndarray, *, n_boot: int = 2000, seed: int = 0,
                 level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean over ``values`` (the per-seed success rates)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    if x.size == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0 * 100.0
    lo, hi = np.percentile(means, [tail, 100.0 - tail])
    return float(lo), float(hi)


def aggregate(df: pd.DataFrame, *, n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """One row per cell (:data:`KEY_COLUMNS`): mean, std, bootstrap 95% CI and count of seeds.

    Per-seed rows are first averaged per seed. Pre-aggregated rows (seed None, the paper's)
    pass through with their ``n_seeds`` and no spread. The bootstrap uses the same fixed
    ``seed`` for every cell, so the result does not depend on row order.
    """
    records: list[dict[str, Any]] = []
    if df.empty:
        return pd.DataFrame(columns=list(AGG_COLUMNS))
    for key, group in df.groupby(list(KEY_COLUMNS), sort=False, dropna=False):
        rec: dict[str, Any] = dict(zip(KEY_COLUMNS, key, strict=True))
        seeds = group["seed"] if "seed" in group else pd.Series([None] * len(group))
        seeded = group[seeds.notna()]
        detectors = sorted({d for d in group.get("detector", pd.Series(dtype=object)).dropna() if d != ""})
        asked_col = group.get("n_seeds_asked", pd.Series(dtype=float)).dropna()
        if len(seeded):
            per_seed = seeded.groupby("seed")["success"].mean().to_numpy(dtype=float)
            n = int(per_seed.size)
            lo, hi = bootstrap_ci(per_seed, n_boot=n_boot, seed=seed)
            rec.update(mean=float(per_seed.mean()),
                       std=float(per_seed.std(ddof=1)) if n > 1 else math.nan,
                       ci_lo=lo if n > 1 else math.nan, ci_hi=hi if n > 1 else math.nan, n_seeds=n)
            per_seed_episodes = pd.to_numeric(seeded.groupby("seed")["episodes"].mean(), errors="coerce") \
                if "episodes" in seeded else pd.Series(dtype=float)
            rec["n_episodes"] = (float(per_seed_episodes.sum()) if len(per_seed_episodes)
                                 and per_seed_episodes.notna().all() else math.nan)
        else:
            n_col = group.get("n_seeds", pd.Series(dtype=float)).dropna()
            rec.update(mean=float(group["success"].mean()), std=math.nan, ci_lo=math.nan,
                       ci_hi=math.nan, n_seeds=int(n_col.max()) if len(n_col) else 1, n_episodes=math.nan)
        rec["n_seeds_asked"] = int(asked_col.max()) if len(asked_col) else rec["n_seeds"]
        rec["detector"] = ",".join(detectors)
        rec["stand_in"] = any(is_stand_in_detector(d) for d in detectors)
        commits = sorted({c for v in group.get("git_commits", pd.Series(dtype=object)).dropna()
                          for c in str(v).split(",") if c})
        dirty = any(bool(v) for v in group.get("git_dirty", pd.Series(dtype=object)).dropna())
        rec["git_commits"] = ",".join(commits)
        rec["git_dirty"] = dirty
        rec["mixed_provenance"], rec["provenance_note"] = _provenance_of(group)
        sims = sorted({str(v) for v in group.get("sim", pd.Series(dtype=object)).dropna() if str(v)})
        if len(sims) > 1:
            raise ReportInputError(f"cell {'/'.join(str(k) for k in key)} mixes simulators {', '.join(sims)}: "
                                   f"give each simulator's cells a variation of their own")
        rec["sim"] = sims[0] if sims else ""
        cost = pd.to_numeric(group.get("selection_evaluations", pd.Series(dtype=float)), errors="coerce").dropna()
        rec["selection_evaluations"] = float(cost.mean()) if len(cost) else math.nan
        # training-free only where every row says so (the paper's rows do not: NaN)
        trains = group.get("trains", pd.Series(dtype=object)).dropna()
        rec["trains"] = bool(trains.empty or trains.astype(bool).any())
        rec.update(_cell_facts(group, seeded))
        records.append(rec)
    return pd.DataFrame.from_records(records, columns=list(AGG_COLUMNS))
