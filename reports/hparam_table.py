"""The hyperparameter table (the paper's ``hparam_combined``): the paper's values, or a run's beside them.

:func:`render_hparams` renders it, the paper's from a mapping method -> config, a run's from
:func:`run_hyperparameters` (the paper's values beside the ones the results ran with, read from
their records).
"""
from __future__ import annotations

import json
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd

from .latex import RenderedTable, escape_latex, wrap_table
from .layouts import TABLE_TITLES

# The hyperparameter table's headers name the methods shorter ("ACT Value").
HPARAM_METHOD_LABELS: dict[str, str] = {"act": "ACT", "diffusion_policy": "Diffusion Policy"}
# Row order and wording of the paper's hyperparameter table; other keys follow, in given order.
HPARAM_LABELS: dict[str, str] = {
    "learning_rate": "learning rate",
    "weight_decay": "weight decay (for transformer only)",
    "encoder_layers": r"\# encoder layers",
    "decoder_layers": r"\# decoder layers",
    "layers": r"\# layers",
    "feedforward_dim": "feedforward dimension",
    "hidden_dim": "hidden dimension",
    "embedding_dim": "embedding dimension",
    "heads": r"\# heads",
    "chunk_size": "chunk size",
    "beta": "beta",
    "dropout": "dropout",
    "attention_dropout": "attention dropout probability",
    "train_diffusion_steps": "train diffusion steps",
    "test_diffusion_steps": "test diffusion steps",
    "ema_power": "ema power",
}
HPARAM_TABLE_ID = "hparam_combined"
HPARAM_CAPTION = ("Combined hyperparameters of ACT and Diffusion Policy. A dash (``-'') indicates "
                  "the absence of a hyperparameter for a given method.")


def format_hparam(value: Any) -> str:
    """Hyperparameter values as the paper writes them: 3e-5, 1e-4, 3200, 0.75."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        value = float(value)
        if value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e5):
            mantissa, exponent = f"{value:e}".split("e")
            mantissa = mantissa.rstrip("0").rstrip(".")
            return f"{mantissa}e{int(exponent)}"
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return ", ".join(format_hparam(v) for v in value)
    return escape_latex(str(value))


@dataclass(frozen=True)
class HparamColumn:
    """One column of the hyperparameter table: a method's values under one setting."""
    method: str                    # the runner ("act")
    setting: str                   # LaTeX sub-header: "paper", "cpu", "cpu, tuned"
    values: Mapping[str, Any]      # row key (:data:`HPARAM_LABELS`) -> value


def render_hparams(hparams: Mapping[str, Mapping[str, Any]] | Sequence[HparamColumn], *,
                   caption: str = HPARAM_CAPTION) -> RenderedTable:
    """The ``hparam_combined`` table, either as the paper's (method -> {parameter: value}, in the
    mapping's order, one "<method> Value" column each) or from :class:`HparamColumn` s (a header
    per method over its settings' columns: the paper's beside the ones results ran with).

    Rows follow the paper's order (:data:`HPARAM_LABELS`), then parameters it does not list;
    a dash where a method has no such parameter.
    """
    grouped = not isinstance(hparams, Mapping)
    cols = (list(hparams) if grouped else
            [HparamColumn(m, f"{HPARAM_METHOD_LABELS.get(m, escape_latex(m))} Value", v) for m, v in hparams.items()])
    if not cols:
        raise ValueError("no methods to tabulate hyperparameters for")
    keys = [k for k in HPARAM_LABELS if any(k in c.values for c in cols)]
    for c in cols:
        keys.extend(k for k in c.values if k not in keys)
    if grouped:
        methods = list(dict.fromkeys(c.method for c in cols))
        spans = [sum(c.method == m for c in cols) for m in methods]
        head = [" & ".join(["", *(rf"\multicolumn{{{n}}}{{c}}{{{HPARAM_METHOD_LABELS.get(m, escape_latex(m))}}}"
                                  for m, n in zip(methods, spans, strict=True))]) + r" \\"]
        rules, start = [], 2
        for n in spans:
            rules.append(rf"\cmidrule(lr){{{start}-{start + n - 1}}}")
            start += n
        head += [" ".join(rules), " & ".join(["Hyperparameter", *(c.setting for c in cols)]) + r" \\"]
    else:
        head = [" & ".join(["Hyperparameter", *(c.setting for c in cols)]) + r" \\"]
    body = []
    for k in keys:
        label = HPARAM_LABELS.get(k, escape_latex(k.replace("_", " ")))
        body.append(" & ".join([label, *(format_hparam(c.values.get(k)) for c in cols)]) + r" \\")
    tabular = [
        r"\begin{tabular}{l" + "c" * len(cols) + "}",
        r"\toprule",
        *head,
        r"\midrule",
        *body,
        r"\bottomrule",
        r"\end{tabular}",
    ]
    return RenderedTable(HPARAM_TABLE_ID, wrap_table(HPARAM_TABLE_ID, tabular, [], caption),
                         len(keys) * len(cols), len(keys) * len(cols))


def run_hyperparameters(agg: pd.DataFrame, paper: Mapping[str, Mapping[str, Any]],
                        fields: Mapping[str, Mapping[str, str]],
                        labels: Mapping[str, str] | None = None) -> tuple[list[HparamColumn], str] | None:
    """The hyperparameter table of a run's report: for each method of ``paper`` (method ->
    {row key: the paper's value}) that has results in ``agg``, the paper's column and one column
    per setting its results ran with, read from their test records' resolved configurations
    (``fields``: method -> {row key: configuration field}); a setting is the profile and, where a
    sweep entry took a tuning study's options (``options_from``), that study. Returns the columns
    and the caption naming which tables' cells each column's values come from; None when no
    method of ``paper`` has results with a recorded configuration.
    """
    labels = labels or {}
    columns: list[HparamColumn] = []
    where: list[str] = []
    missing: list[str] = []
    for method, paper_values in paper.items():
        mine = agg[[method in str(r).split(",") for r in agg["runner"]]] if "runner" in agg else agg.iloc[:0]
        if mine.empty:
            continue
        settings: dict[tuple, dict[str, Any]] = {}
        for _, rec in mine.iterrows():
            configs = json.loads(rec["configs"]) if isinstance(rec.get("configs"), str) and rec["configs"] else []
            tuned = json.loads(rec["tuned"]) if isinstance(rec.get("tuned"), str) and rec["tuned"] else None
            for cfg in configs:
                values = {k: cfg.get(f) for k, f in fields.get(method, {}).items()}
                key = (str(rec.get("profile", "")), json.dumps(tuned, sort_keys=True) if tuned else "",
                       json.dumps(values, sort_keys=True, default=str))
                got = settings.setdefault(key, {"values": values, "tuned": tuned, "tables": [], "methods": []})
                for lst, v in ((got["tables"], str(rec["table"])), (got["methods"], str(rec["method"]))):
                    if v not in lst:
                        lst.append(v)
        name = HPARAM_METHOD_LABELS.get(method, labels.get(method, method))
        if not settings:
            missing.append(name)
            continue
        columns.append(HparamColumn(method, "paper", paper_values))
        heads = [k[0] + (", tuned" if k[1] else "") for k in settings]
        for i, (key, got) in enumerate(settings.items()):
            head = heads[i] + (f" ({heads[:i + 1].count(heads[i])})" if heads.count(heads[i]) > 1 else "")
            columns.append(HparamColumn(method, escape_latex(head), got["values"]))
            tables = [t for t in TABLE_TITLES if t in got["tables"]] + [t for t in got["tables"] if t not in TABLE_TITLES]
            keys = "" if got["methods"] == [method] else " (" + ", ".join(got["methods"]) + ")"
            text = (f"{name} {head}: the {name} cells{keys} of the "
                    + _and([TABLE_TITLES.get(t, t) for t in tables]) + f" table{'s' if len(tables) > 1 else ''}")
            t = got["tuned"]
            if t:
                value = t.get("value")
                text += (f", with the options Optuna study {t.get('study')} found ("
                         + (f"{t['trials']} trials, " if t.get("trials") is not None else "")
                         + (f"validation success {float(value):.2f}, " if isinstance(value, (int, float)) else "")
                         + f"{t.get('file')})")
            where.append(escape_latex(text))
    if not columns:
        return None
    caption = ("Hyperparameters of " + _and([HPARAM_METHOD_LABELS.get(c.method, c.method)
                                              for c in columns if c.setting == "paper"])
               + ": the paper's values (its table, the methods' paper profile) beside the ones the results of "
               "this report ran with, read from their test records' resolved configurations. "
               + "; ".join(where) + ".")
    if missing:
        caption += " " + escape_latex(f"The records of {_and(missing)}'s results hold no resolved configuration.")
    caption += " A dash (``-'') indicates the absence of a hyperparameter for a given method."
    return columns, caption


def _and(items: Sequence[str]) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1] if items else ""
