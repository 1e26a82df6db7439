"""What a table's numbers stand on, read from its cells: the facts every page that shows them
states (the PDF's captions, the README blocks, the HTML page).

:func:`caption_facts` reads them off :func:`reports.data.aggregate`'s cells, never off a sweep's
spec: the training seeds and test episodes the cells have, the profile of every method with
what it means (training steps, batch size and policies from the test records' resolved
configurations, beside the paper profile's where the caller passes the methods' paper
configurations), the stand-ins (:mod:`reports.standins`) with one mark each, and the upper
bounds. A table states one seed count and one episode count, the ones most of its trained
cells have; a cell with another shows its own (:meth:`CaptionFacts.cell_note`).

Parameter counts are the trainable parameters each training's record states (its checkpoints'
``training.parameters``); cells whose records predate the field state none, and no count is
retyped here.
"""
from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd

from .standins import describe, in_legend_order

#: the marks of the stand-ins, in the order of :data:`reports.standins.STAND_INS`, per table
MARK_LETTERS = "abcdefghijklmnopqrstuvwxyz"


@dataclass(frozen=True)
class StandInNote:
    mark: str        # the letter the table's cells and rows carry
    component: str   # "detector", "lmp", "text_encoder", "image_backbone", ...
    code: str        # "sim_mask", "scripted", ...
    short: str       # "simulator mask"
    long: str        # "the renderer's instance mask in place of OWL-ViT + SAM"


@dataclass(frozen=True)
class ProfileNote:
    methods: tuple[str, ...]   # the methods' labels
    text: str                  # "cpu profile, 10,000 training steps of batch 2 for each policy (...)"


@dataclass(frozen=True)
class CaptionFacts:
    published: bool                        # the paper's numbers (no records behind them)
    seeds: int | None                      # the training seeds the caption states (most trained cells')
    seed_counts: tuple[int, ...]           # every count the trained cells have
    seeds_asked: tuple[int, ...]           # what the sweeps asked for, where cells have fewer (the spec's)
    episodes: int | None                   # test episodes a seed the caption states; None unknown
    episode_counts: tuple[int, ...]
    profiles: tuple[ProfileNote, ...]
    stand_ins: tuple[StandInNote, ...]
    upper_bounds: tuple[tuple[str, str], ...]   # (method label, why it is one)
    untrained: tuple[str, ...]             # labels of the methods that train nothing
    choices: tuple[str, ...] = ()          # rows whose options were chosen on validation (reports/options.py)

    # ------------------------------------------------------------------ per cell
    def cell_note(self, rec: pd.Series) -> str:
        """A cell's own training seeds and test episodes where they differ from the caption's:
        "1 seed", "2 seeds, 10 episodes"; "" where they do not."""
        parts = []
        if _trains(rec) and self.seeds is not None and not self.published:
            n = int(rec["n_seeds"])
            if n != self.seeds:
                parts.append(f"{n} seed{'s' if n != 1 else ''}")
        counts = _episode_counts(rec)
        if self.episodes is not None and counts and counts != (self.episodes,):
            parts.append(f"{_span(counts)} episodes")
        return ", ".join(parts)

    def cell_marks(self, rec: pd.Series) -> tuple[str, ...]:
        """The marks of a cell's stand-ins, in the legend's order."""
        have = set(cell_stand_ins(rec))
        return tuple(n.mark for n in self.stand_ins if (n.component, n.code) in have)

    @staticmethod
    def is_upper_bound(rec: pd.Series) -> bool:
        return bool(str(rec.get("upper_bound", "") or ""))

    # ------------------------------------------------------------------ the caption's sentences
    def seeds_sentence(self, how: str = "") -> str:
        """"Test success rate (%) ..." with the seeds and episodes the cells have (plain text);
        ``how`` says how a cell shows its own count (" as a subscript")."""
        text = "Test success rate (%)"
        if self.episodes is not None:
            text += f" on {self.episodes} test episodes a seed"
        if self.seeds is not None:
            text += f", mean over {self.seeds} training seed{'s' if self.seeds != 1 else ''}"
        spans = []
        if not self.published and len(self.seed_counts) > 1:
            spans.append(f"{_span(self.seed_counts)} seeds")
        if len(self.episode_counts) > 1:
            spans.append(f"{_span(self.episode_counts)} episodes")
        if spans:
            text += f"; a cell with another count shows its own{how} ({' and '.join(spans)} in all)"
        if not self.published and self.seeds_asked:
            text += f"; the sweep asked for {_span(self.seeds_asked)} seeds a cell"
        return text + "."

    def profile_sentence(self) -> str:
        if not self.profiles:
            return ""
        def text(p: ProfileNote) -> str:     # "A, B: train nothing"
            return "train nothing" if p.text == "trains nothing" and len(p.methods) > 1 else p.text
        if len(self.profiles) == 1 and len(self.profiles[0].methods) > 1:     # one for all: no names
            only = self.profiles[0]
            return f"Every row: {'trains nothing' if only.text == 'trains nothing' else only.text}."
        return (f"Profile{'s' if len(self.profiles) > 1 else ''}: "
                + "; ".join(f"{', '.join(p.methods)}: {text(p)}" for p in self.profiles) + ".")

    def stand_in_sentence(self) -> str:
        if not self.stand_ins:
            return ""
        return "Stand-ins: " + "; ".join(f"({n.mark}) {n.long}" for n in self.stand_ins) + "."

    def upper_bound_sentence(self) -> str:
        if not self.upper_bounds:
            return ""
        return ("Upper bound" + ("s" if len(self.upper_bounds) > 1 else "") + " (never bold, never a baseline): "
                + "; ".join(f"{label}: {why}" for label, why in self.upper_bounds) + ".")

    def choice_sentence(self) -> str:
        if not self.choices:
            return ""
        return "Options chosen on validation, never on test: " + "; ".join(self.choices) + "."

    def sentences(self) -> list[str]:
        """Every fact as a plain-text sentence (an HTML page escapes and shows them)."""
        return [s for s in (self.seeds_sentence(), self.profile_sentence(), self.stand_in_sentence(),
                            self.upper_bound_sentence(), self.choice_sentence()) if s]


def caption_facts(agg: pd.DataFrame, table_id: str | None = None, *, labels: Mapping[str, str] | None = None,
                  paper_configs: Mapping[str, Mapping[str, Any]] | None = None,
                  published: bool = False, methods: Sequence[str] | None = None) -> CaptionFacts:
    """The facts of the cells of ``agg`` (:func:`reports.data.aggregate`), of table ``table_id``
    where given (else every row of ``agg``: a caller passes the cells its table shows).

    ``labels`` (method -> label) names the methods; ``paper_configs`` (runner -> its paper
    profile's configuration, from the code: :func:`harness.hparams.paper_profiles`) adds the paper
    profile's steps beside each measured profile; ``published``: the cells are the paper's;
    ``methods`` orders the profile notes (the table's rows; else the cells' order).
    """
    cells = agg if table_id is None or agg.empty else agg[agg["table"] == table_id]
    labels = labels or {}
    trained = [r for _, r in cells.iterrows() if _trains(r)]
    seed_counts = tuple(sorted({int(r["n_seeds"]) for r in trained}))
    seeds = _most_common([int(r["n_seeds"]) for r in trained])
    asked = tuple(sorted({int(r["n_seeds_asked"]) for r in trained if pd.notna(r.get("n_seeds_asked"))
                          and int(r["n_seeds"]) < int(r["n_seeds_asked"])}))
    per_cell_episodes = [c for _, r in cells.iterrows() for c in _episode_counts(r)]
    episodes = _most_common(per_cell_episodes)

    used = {p for _, r in cells.iterrows() for p in cell_stand_ins(r)}
    ranked = in_legend_order(used)
    notes = tuple(StandInNote(MARK_LETTERS[i % len(MARK_LETTERS)], c, k, describe(c, k), describe(c, k, long=True))
                  for i, (c, k) in enumerate(ranked))

    present = list(dict.fromkeys(str(m) for m in cells["method"])) if len(cells) else []
    ordered = list(dict.fromkeys([m for m in (methods or []) if m in present] + present))
    names = _names(ordered, labels)
    profiles: dict[str, list[str]] = {}
    bounds: list[tuple[str, str]] = []
    untrained: list[str] = []
    for m in ordered:
        mc = cells[cells["method"] == m]
        why = next((str(v) for v in mc.get("upper_bound", pd.Series(dtype=object)).dropna() if str(v)), "")
        if why:
            bounds.append((names[m], why))
        if not any(_trains(r) for _, r in mc.iterrows()):
            untrained.append(names[m])
        if not published:
            text = profile_text(mc, paper_configs)
            if text:
                profiles.setdefault(text, []).append(names[m])
    return CaptionFacts(
        published=published, seeds=seeds, seed_counts=seed_counts, seeds_asked=asked,
        episodes=episodes, episode_counts=tuple(sorted(set(per_cell_episodes))),
        profiles=tuple(ProfileNote(tuple(ms), text) for text, ms in profiles.items()),
        stand_ins=notes, upper_bounds=tuple(bounds), untrained=tuple(untrained),
        choices=tuple(dict.fromkeys(str(v) for v in cells.get("options_choice", pd.Series(dtype=object)).dropna()
                                    if str(v))))


def profile_text(cells: pd.DataFrame, paper_configs: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """What one method's cells ran at, from their records: "cpu profile, 10,000 training steps of
    batch 2 for each policy (acting, stabilizing; the paper profile: 400,000 of batch 1)"; "trains
    nothing"; "" where the cells name no profile (the paper's)."""
    profiles = sorted({p for v in cells.get("profile", pd.Series(dtype=object)).dropna() for p in str(v).split(",") if p})
    if not profiles:
        return ""
    if not any(_trains(r) for _, r in cells.iterrows()):
        return "trains nothing"
    text = f"{'/'.join(profiles)} profile"
    configs = [c for v in cells.get("configs", pd.Series(dtype=object)).dropna() if str(v) for c in json.loads(v)]
    if not configs:
        return text + " (its records hold no resolved configuration)"
    steps = _values(configs, "steps")
    batch = _values(configs, "batch_size")
    policies = sorted({p for v in cells.get("policies", pd.Series(dtype=object)).dropna() for p in str(v).split(",") if p})
    aside = []
    if steps:
        text += f", {_span(steps)} training steps" + (f" of batch {_span(batch)}" if batch else "")
        if len(policies) > 1:
            text += " for each policy"
            aside.append(", ".join(policies))
    counts = sorted({int(x) for v in cells.get("parameters", pd.Series(dtype=object)).dropna()
                     for x in str(v).split(",") if x})
    if counts:
        text += (f", {'-'.join(dict.fromkeys(_parameters(n) for n in (counts[0], counts[-1])))} trainable parameters"
                 + (" each" if len(policies) > 1 else ""))
    studies = [json.loads(v) for v in cells.get("tuned", pd.Series(dtype=object)).dropna() if str(v)]
    if studies:
        text += ", with the options Optuna study " + ", ".join(sorted({str(s.get("study")) for s in studies})) + " found"
    runners = sorted({r for v in cells.get("runner", pd.Series(dtype=object)).dropna() for r in str(v).split(",") if r})
    paper = [(paper_configs or {}).get(r) for r in runners]
    if paper and all(isinstance(p, Mapping) for p in paper) and profiles != ["paper"]:
        p_steps = _values(paper, "steps")
        p_batch = _values(paper, "batch_size")
        if p_steps:
            aside.append(f"the paper profile: {_span(p_steps)}" + (f" of batch {_span(p_batch)}" if p_batch else ""))
    return text + (f" ({'; '.join(aside)})" if aside else "")


def _parameters(n: int) -> str:
    """A parameter count as a caption prints it: "32.41 M", "853 k"."""
    return f"{n / 1e6:.2f} M" if n >= 1_000_000 else f"{n / 1e3:.0f} k"


def cell_stand_ins(rec: pd.Series) -> list[tuple[str, str]]:
    """A cell's (component, code) stand-ins (aggregate's ``stand_ins`` column)."""
    text = rec.get("stand_ins", "")
    if not isinstance(text, str) or not text:
        return []
    return [(str(c), str(k)) for c, k in json.loads(text)]


def _names(methods: Sequence[str], labels: Mapping[str, str]) -> dict[str, str]:
    """method -> its label; methods that share a label (one runner under two sweep keys) keep
    their key beside it."""
    shown = {m: labels.get(m, m) for m in methods}
    counts = Counter(shown.values())
    return {m: (f"{v} ({m})" if counts[v] > 1 else v) for m, v in shown.items()}


def _trains(rec: pd.Series) -> bool:
    return bool(rec.get("trains", True))


def _episode_counts(rec: pd.Series) -> tuple[int, ...]:
    text = rec.get("episodes_per_seed", "")
    if not isinstance(text, str) or not text:
        return ()
    return tuple(int(x) for x in text.split(","))


def _most_common(values: Sequence[int]) -> int | None:
    """The most frequent value; on a tie the largest."""
    if not values:
        return None
    counts = Counter(values)
    return max(counts, key=lambda v: (counts[v], v))


def _values(configs: Sequence[Mapping[str, Any]], key: str) -> list[int]:
    return sorted({int(c[key]) for c in configs if isinstance(c.get(key), (int, float)) and not isinstance(c.get(key), bool)})


def _span(values: Sequence[int]) -> str:
    """"25", "1-2", "2,000-10,000"."""
    vs = sorted(set(values))
    if not vs:
        return ""
    return f"{vs[0]:,}" if len(vs) == 1 else f"{vs[0]:,}-{vs[-1]:,}"
