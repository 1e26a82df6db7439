"""Rows whose options are chosen on validation: a method's own options or a tuning study's.

The paper tunes its baselines ("we tune their parameters (e.g., chunk size and action horizon) to
improve performance"). A sweep states that as two entries of one method, one with the method's
profile options and one with a study's best options (``{name: act, label: act_tuned,
options_from: results/tune_act-cpu/best.yaml}``); each entry trains, selects its checkpoints on
the validation episodes and is tested as any other. :func:`choose_options` then fills a table's
row of the method (``act``) with whichever entry did better on validation, never on test:

1. The candidates of a row's cell (table, task, demos, variant) are the method's own cell and
   every cell of the same key whose runner is the row's method, whose options came from a study
   (``tuned``) and that the table has no row of its own for (``tuned-vs-default`` shows both).
2. The row shows the candidate with the highest validation success of its chosen checkpoints
   (``val_score``, the mean over its seeds); a tie keeps the method's own options.
3. Where a candidate has no validation score nothing is compared: the method's own cell stays.
   Where the method's own cell was not measured the tuned one is not shown in its place (nothing
   to beat); it stays an unplaced cell, which ``harness report`` names.

Each decided cell says what was chosen and on which scores in ``options_choice``; the captions,
the HTML pages and the README blocks print it
(:meth:`reports.captions.CaptionFacts.choice_sentence`). The tuned candidates
leave the table's cells either way, so no figure counts them twice.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping

import pandas as pd

from .layouts import TABLE_SPECS, TASK_NAMES, TableSpec


def _study(rec: pd.Series) -> str:
    text = rec.get("tuned", "")
    try:
        got = json.loads(text) if isinstance(text, str) and text else {}
    except ValueError:
        got = {}
    return str(got.get("study") or "?") if isinstance(got, Mapping) else "?"


def _score(rec: pd.Series) -> float:
    value = rec.get("val_score", math.nan)
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _pct(x: float) -> str:
    return f"{x:.1f}".rstrip("0").rstrip(".") + "%"


def _where(label: str, rec: pd.Series) -> str:
    variant = str(rec.get("variant", "") or "")
    return (f"{label}, {TASK_NAMES.get(str(rec['task']), str(rec['task']))}, {int(rec['demos'])} demos"
            + (f" ({variant})" if variant else ""))


def _decide(label: str, own: pd.Series, tuned: list[pd.Series]) -> tuple[pd.Series, str]:
    """The candidate a row's cell shows, and the sentence that says why."""
    where = _where(label, own)
    others = ", ".join(f"{r['method']} (study {_study(r)})" for r in tuned)
    if math.isnan(_score(own)) or any(math.isnan(_score(r)) for r in tuned):
        return own, (f"{where}: the profile options, as the validation scores of the profile options and of "
                     f"{others} can not be compared (one has none)")
    best = max(tuned, key=_score)
    if _score(best) > _score(own):
        rest = [r for r in tuned if r is not best]
        return best, (f"{where}: the options of Optuna study {_study(best)} (sweep entry {best['method']}), "
                      f"validation {_pct(_score(best))} against the profile options' {_pct(_score(own))}"
                      + "".join(f" and {r['method']}'s {_pct(_score(r))}" for r in rest))
    return own, (f"{where}: the profile options, validation {_pct(_score(own))} against "
                 + " and ".join(f"{_pct(_score(r))} with study {_study(r)}'s (sweep entry {r['method']})"
                                for r in tuned))


def choose_options(agg: pd.DataFrame, specs: Mapping[str, TableSpec] | None = None,
                   labels: Mapping[str, str] | None = None) -> pd.DataFrame:
    """``agg`` (:func:`reports.data.aggregate`) with each table row's cells chosen between the
    method's own options and its tuned entries' (the module's rule); the chosen cells keep the
    row's method key and say what was chosen in ``options_choice``."""
    if agg is None or agg.empty or "tuned" not in agg.columns:
        return agg
    specs = specs if specs is not None else TABLE_SPECS
    labels = labels or {}
    rows = agg.reset_index(drop=True)
    drop: set[int] = set()
    replaced: dict[int, pd.Series] = {}
    for table_id, spec in specs.items():
        in_table = rows[rows["table"] == table_id]
        if in_table.empty:
            continue
        named = {r.method for r in (*spec.rows, *spec.reference_rows)}
        for method in dict.fromkeys(r.method for r in spec.rows):
            tuned_rows = in_table[(in_table["method"] != method) & ~in_table["method"].isin(sorted(named))
                                  & (in_table["runner"].astype(str) == method)
                                  & (in_table["tuned"].fillna("").astype(str) != "")]
            for key, group in tuned_rows.groupby(["task", "demos", "variant"], sort=False):
                task, demos, variant = key
                own = in_table[(in_table["method"] == method) & (in_table["task"] == task)
                               & (in_table["demos"] == demos) & (in_table["variant"] == variant)]
                if own.empty:
                    continue        # nothing to beat: the tuned cells stay unplaced
                own_index = int(own.index[0])
                chosen, why = _decide(labels.get(method, method), own.iloc[0], [r for _, r in group.iterrows()])
                replaced[own_index] = chosen.copy()
                replaced[own_index]["method"] = method
                replaced[own_index]["options_choice"] = why
                drop.update(int(i) for i in group.index)
    if not replaced:
        return agg
    out = rows.copy()
    for i, rec in replaced.items():
        out.loc[i, list(rec.index)] = rec.to_numpy()
    return out.drop(index=sorted(drop)).reset_index(drop=True)

