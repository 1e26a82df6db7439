"""The layouts of the numeric tables: which cells each has, in which rows and columns.

Each numeric table is a :class:`TableSpec`: column groups (one per task, with one column per
number of demos or per variant), rows (one per method, or per method setting), and the paper's
styling (bold best value per column, the VoxAct-B row shaded). :data:`TABLE_SPECS` holds the
paper's tables, the results its appendix text gives without a table, and tables of our own;
:func:`reports.tables.render_table` fills one from aggregated cells, and :func:`unplaced_cells`
names the cells no layout has a place for.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import pandas as pd

from .data import APPENDIX_DEMOS, REFERENCE_METHODS
from .latex import escape_latex

CellKey = tuple[str, str, str, int, str]

TASK_HEADERS: dict[str, tuple[str, str]] = {
    "open_jar": ("Open", "Jar"),
    "open_drawer": ("Open", "Drawer"),
    "put_item_in_drawer": ("Put Item", "in Drawer"),
    "hand_over_item": ("Hand Over", "Item"),
}
TASK_NAMES: dict[str, str] = {t: " ".join(h) for t, h in TASK_HEADERS.items()}


@dataclass(frozen=True)
class Column:
    label: str          # sub-header ("10", "FAS"); "" when the group has a single column
    task: str
    demos: int
    variant: str = ""


@dataclass(frozen=True)
class ColumnGroup:
    header: tuple[str, ...]   # one string per header line
    columns: tuple[Column, ...]


# Row labels come from the methods (``Runner.label``): the harness passes them (``labels``) and a
# run's results carry them (``method_label``); a method without one is named by its key.
@dataclass(frozen=True)
class RowSpec:
    method: str
    label: str | None = None     # None: the method's label (``labels``), else its key
    variant: str | None = None   # overrides the columns' variant (rows that are settings)
    ours: bool = False
    note: str = "reference"      # below the paper's rows: "reference" (the bounds) or "not in the paper"

    def text(self, labels: Mapping[str, str]) -> str:
        return self.label or escape_latex(labels.get(self.method, self.method))


@dataclass(frozen=True)
class TableSpec:
    id: str                       # the paper's \label without "tab:"
    caption: str                  # may use {demos}
    groups: tuple[ColumnGroup, ...]
    rows: tuple[RowSpec, ...]
    stub_header: str = "Method"   # text above the row labels
    bold_best: bool = True
    shade_ours: bool = True
    in_paper: bool = True         # False: numbers from the appendix text, or a table of our own
    mark_sim: bool = True         # mark the cells that did not run on PyBullet (False: the columns say it)
    selection_cost: bool = False  # a last column: the validation evaluations each row's selection cost
    # rows below the paper's, not in the paper (the bounds): shown only when the data has them
    reference_rows: tuple[RowSpec, ...] = ()

    @property
    def columns(self) -> tuple[Column, ...]:
        return tuple(c for g in self.groups for c in g.columns)

    def cell_key(self, row: RowSpec, col: Column) -> CellKey:
        variant = col.variant if row.variant is None else row.variant
        return (self.id, row.method, col.task, col.demos, variant)

    def cell_keys(self) -> list[CellKey]:
        """Every cell of the layout, the reference rows' included."""
        return [self.cell_key(r, c) for r in (*self.rows, *self.reference_rows) for c in self.columns]


def _row(method: str, *, ours: bool = False, variant: str | None = None, label: str | None = None) -> RowSpec:
    return RowSpec(method=method, label=label, variant=variant, ours=ours)


def _task_group(task: str, columns: Sequence[tuple[str, int, str]]) -> ColumnGroup:
    return ColumnGroup(TASK_HEADERS[task], tuple(Column(lbl, task, d, v) for lbl, d, v in columns))


_TASKS_4 = ("open_jar", "open_drawer", "put_item_in_drawer", "hand_over_item")
_TASKS_3 = _TASKS_4[:3]
# The bounds of every table (data.REFERENCE_METHODS): below the paper's rows, where a run has them.
REFERENCE_ROWS: tuple[RowSpec, ...] = tuple(_row(m) for m in REFERENCE_METHODS)

TABLE_SPECS: dict[str, TableSpec] = {
    spec.id: replace(spec, reference_rows=REFERENCE_ROWS)
    for spec in (
        # the paper's tables
        TableSpec(
            id="sim-results",
            caption=("Performance of different methods on bimanual manipulation tasks in "
                     "simulation, based on {demos} (task-specific) training demonstrations, "
                     "evaluated on unseen test episodes with the best checkpoints from validation."),
            groups=tuple(_task_group(t, [("10", 10, ""), ("100", 100, "")]) for t in _TASKS_4),
            rows=(_row("diffusion_policy"), _row("act"), _row("voxposer"), _row("bimanual_peracts"),
                  _row("voxact_b", ours=True)),
        ),
        TableSpec(
            id="abl-results",
            caption="Ablation experiment results in simulation ({demos} training demonstrations).",
            groups=(_task_group("open_drawer", [("", 10, "")]),),
            rows=(_row("voxact_b_wo_vlm"), _row("voxact_b_wo_sam"),
                  _row("voxact_b_wo_acting_stabilizing"), _row("voxact_b_wo_arm_id"),
                  _row("voxact_b", ours=True)),
        ),
        TableSpec(
            id="multi-task-results",
            caption=("Multi-task results of ACT and VoxAct-B trained on {demos} demonstrations "
                     "of each task."),
            groups=tuple(_task_group(t, [("", 10, "")]) for t in _TASKS_3),
            rows=(_row("act"), _row("voxact_b", ours=True)),
            stub_header="",
            shade_ours=False,
        ),
        TableSpec(
            id="ablation_act_diffusion",
            caption=("Ablation results of ACT and Diffusion Policy trained on {demos} "
                     "demonstrations. ``FAS'' refers to the demonstrations with fixed acting and "
                     "stabilizing arms (i.e., right acting and left stabilizing), while "
                     "``FAS+NSV'' refers to fixed acting and stabilizing and without size "
                     "variation in the environment."),
            groups=tuple(_task_group(t, [("FAS", 100, "fas"), ("FAS+NSV", 100, "fas_nsv")])
                         for t in _TASKS_3),
            rows=(_row("diffusion_policy"), _row("act")),
            bold_best=False,
            shade_ours=False,
        ),
        # the results the paper's appendix text gives, without a table there
        TableSpec(
            id="auto-alpha",
            caption=(r"Automatic selection of $\alpha$ (estimated by the VLMs from the object's "
                     r"largest dimension) versus the predefined $\alpha$, on Open Drawer with "
                     "{demos} demonstrations."),
            groups=(_task_group("open_drawer", [("", APPENDIX_DEMOS, "")]),),
            rows=(_row("voxact_b", variant="auto_alpha", label=r"VoxAct-B, estimated $\alpha$"),
                  _row("voxact_b", variant="", ours=True, label=r"VoxAct-B, predefined $\alpha$ (ours)")),
            stub_header="Setting",
            in_paper=False,
        ),
        TableSpec(
            id="new-appearances",
            caption=("Jars and drawers of different appearances: trained on {demos} "
                     "demonstrations with several jars (drawer textures), evaluated on them."),
            groups=tuple(_task_group(t, [("", APPENDIX_DEMOS, "new_appearance")])
                         for t in ("open_jar", "open_drawer")),
            rows=(_row("act"), _row("voxact_b", ours=True)),
            in_paper=False,
        ),
        TableSpec(
            id="single-camera",
            caption=("Single (front) camera versus the front and wrist cameras, on Open Drawer "
                     "with {demos} demonstrations."),
            groups=(_task_group("open_drawer", [("", APPENDIX_DEMOS, "")]),),
            rows=(_row("voxact_b", variant="single_camera", label="VoxAct-B, front camera only"),
                  _row("voxact_b", variant="", ours=True,
                       label="VoxAct-B, front and wrist cameras (ours)")),
            stub_header="Setting",
            in_paper=False,
        ),
        # tables of our own, not in the paper
        TableSpec(
            id="checkpoint-selection",
            caption=("Checkpoint selection's worth (not in the paper): VoxAct-B with {demos} "
                     "demonstrations, the same trained checkpoints tested after each selection "
                     "strategy; the last column is the validation evaluations the selection cost "
                     "(a cell's mean)."),
            groups=tuple(_task_group(t, [("", 10, "")]) for t in _TASKS_4),
            rows=(_row("voxact_b_latest", label="Latest checkpoints"),
                  _row("voxact_b", ours=True, label="Coordinate search (ours, the paper's)"),
                  _row("voxact_b_full_grid", label="Full grid")),
            stub_header="Selection",
            bold_best=False,
            in_paper=False,
            selection_cost=True,
        ),
        TableSpec(
            id="cross-sim",
            caption=("Across simulators (not in the paper): trained on one simulator's {demos} "
                     "demonstrations (training and checkpoint selection there), tested on the same "
                     "simulator or on the other; PB is PyBullet, SA is SAPIEN, train$\\to$test."),
            groups=(_task_group("open_drawer", [(r"PB$\to$PB", 10, "pybullet"), (r"SA$\to$SA", 10, "sapien"),
                                                (r"PB$\to$SA", 10, "pybullet_to_sapien"),
                                                (r"SA$\to$PB", 10, "sapien_to_pybullet")]),),
            rows=(_row("act"), _row("voxact_b", ours=True)),
            bold_best=False,
            in_paper=False,
            mark_sim=False,
        ),
        TableSpec(
            id="learned-detector",
            caption=("A detector learned from the training scenes (not in the paper): VoxAct-B with "
                     "{demos} demonstrations, its validation and test crops and roles from the "
                     "simulator's instance mask or from a segmentation network trained on renders of "
                     "the training split's scenes (pixels only at test time); the same trained "
                     "checkpoints per pair of rows, so a pair's gap is perception's cost. w/o SAM: every "
                     "point in the mask's bounding box."),
            groups=tuple(_task_group(t, [("", 10, "")]) for t in _TASKS_4),
            rows=(_row("voxact_b", ours=True, label="VoxAct-B, simulator mask"),
                  _row("voxact_b_learned", label="VoxAct-B, learned detector"),
                  _row("voxact_b_wo_sam", label="VoxAct-B w/o SAM, simulator box"),
                  _row("voxact_b_wo_sam_learned", label="VoxAct-B w/o SAM, learned detector's box")),
            stub_header="Detector",
            bold_best=False,
            in_paper=False,
        ),
        TableSpec(
            id="tuned-vs-default",
            caption=("Tuned against default (not in the paper): ACT on Open Drawer with {demos} "
                     "demonstrations, trained in full with its profile's options and with the options "
                     "an Optuna study found (the best trial's validation success, never the test "
                     "split), both with the best checkpoint on the same validation episodes and tested "
                     "on the same episodes."),
            groups=(_task_group("open_drawer", [("", 10, "")]),),
            rows=(_row("act", label="ACT, profile options"),
                  _row("act_tuned", label="ACT, tuned options (Optuna)")),
            stub_header="Options",
            bold_best=False,
            in_paper=False,
        ),
    )
}
# How the captions name the tables (the hyperparameter table says which tables' cells a column's values come from)
TABLE_TITLES: dict[str, str] = {
    "sim-results": "main results", "abl-results": "ablations", "multi-task-results": "multi-task",
    "auto-alpha": "estimated-alpha", "new-appearances": "new-appearances", "single-camera": "single-camera",
    "ablation_act_diffusion": "FAS/NSV ablation", "cross-sim": "across-simulators",
    "checkpoint-selection": "checkpoint-selection", "tuned-vs-default": "tuned-against-default",
    "learned-detector": "learned-detector",
}


def cells_by_key(agg: pd.DataFrame | None) -> dict[CellKey, pd.Series]:
    """The cells of ``agg`` (:func:`reports.data.aggregate`) by their :data:`CellKey`."""
    if agg is None or agg.empty:
        return {}
    return {
        (str(r["table"]), str(r["method"]), str(r["task"]), int(r["demos"]), str(r["variant"])): r
        for _, r in agg.iterrows()
    }


def with_other_methods(spec: TableSpec, agg: pd.DataFrame | None, labels: Mapping[str, str] | None) -> TableSpec:
    """``spec`` with a row, below the paper's and the references, for each method ``agg`` has
    results of for this table that the paper's layout does not name and that a runner labels (a
    method a user added); a name no runner has (a typo) stays unplaced."""
    if agg is None or agg.empty:
        return spec
    named = {r.method for r in (*spec.rows, *spec.reference_rows)}
    others = sorted(({str(m) for m in agg.loc[agg["table"] == spec.id, "method"]} - named) & set(labels or {}))
    return replace(spec, reference_rows=(*spec.reference_rows,
                                         *(RowSpec(method=m, note="not in the paper") for m in others)))


def layout_keys(specs: Mapping[str, TableSpec] | None = None) -> set[CellKey]:
    """Every cell of every numeric table."""
    return {k for spec in (specs or TABLE_SPECS).values() for k in spec.cell_keys()}


def unplaced_cells(agg: pd.DataFrame, specs: Mapping[str, TableSpec] | None = None) -> list[CellKey]:
    """Aggregated cells no table layout has a place for (misnamed method, variant, ...)."""
    known = layout_keys(specs)
    return [key for key in cells_by_key(agg) if key not in known]
