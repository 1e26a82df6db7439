"""The long-form data model of the reports, and its reduction to one row per cell.

Every table generator reads one long-form pandas DataFrame, one row per
(table, method, task, demos, variant, seed), whatever the numbers came from:

``table``
    Which paper table the row belongs to, one of :data:`reports.schema.TABLE_IDS`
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
``val_score``
    The validation success (%) its checkpoint selection gave the checkpoints the test used (the
    select record's ``best_score``); NaN for a method that selects nothing.

The frame's two sources: the paper's numbers (:func:`reports.published.load_paper`) and a run's
results (:func:`reports.results.load_results`, whose docstring specifies results.parquet's
columns). :func:`aggregate` reduces the frame to one row per cell (:data:`AGG_COLUMNS`): the mean
over seeds, its spread, the seeds and what the cell stands on.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

KEY_COLUMNS: tuple[str, ...] = ("table", "method", "task", "demos", "variant")
LONG_COLUMNS: tuple[str, ...] = (*KEY_COLUMNS, "seed", "success", "n_seeds", "detector", "n_seeds_asked",
                                 "git_commits", "git_dirty", "sim", "selection_evaluations", "episodes", "trains",
                                 "git_dirty_stages", "code_versions", "tags", "runner", "profile", "config",
                                 "policies", "tuned", "parameters", "val_score")
AGG_COLUMNS: tuple[str, ...] = (
    *KEY_COLUMNS, "mean", "std", "ci_lo", "ci_hi", "n_seeds", "n_seeds_asked", "detector", "stand_in",
    "git_commits", "git_dirty",
    "mixed_provenance",        # marked: a dirty tree, or a component at two code versions (provenance_note says which)
    "provenance_note",         # what is not one clean commit's code ("" where nothing is)
    "sim",
    "selection_evaluations",   # mean over seeds of the validation evaluations the checkpoint selection cost
    "val_score",               # mean over seeds of the selection's validation success of the chosen
                               # checkpoints (%; NaN where no seed's selection says)
    "options_choice",          # where a row's options were chosen on validation (reports/options.py): what
                               # was chosen, on which scores; "" elsewhere
    "n_episodes",              # test episodes summed over the seeds (NaN where a row does not say)
    "trains",                  # False for a method that trains nothing (one evaluation, no seeds); else True
    # what a cell stands on (the same names and forms as the captions' facts of reports/captions.py):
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


def _distinct(group: pd.DataFrame, column: str) -> list[str]:
    return list(dict.fromkeys(str(v) for v in group.get(column, pd.Series(dtype=object)).dropna() if str(v)))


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
        scores = (pd.to_numeric(seeded.groupby("seed")["val_score"].mean(), errors="coerce")
                  if len(seeded) and "val_score" in seeded else pd.Series(dtype=float))
        rec["val_score"] = float(scores.mean()) if len(scores) and scores.notna().all() else math.nan
        rec["options_choice"] = ""
        # training-free only where every row says so (the paper's rows do not: NaN)
        trains = group.get("trains", pd.Series(dtype=object)).dropna()
        rec["trains"] = bool(trains.empty or trains.astype(bool).any())
        rec.update(_cell_facts(group, seeded))
        records.append(rec)
    return pd.DataFrame.from_records(records, columns=list(AGG_COLUMNS))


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
