"""The results schema: what the harness's store writes and the reports read (one definition for
both, owned by the reader; ``harness/sweep/store.py`` imports it to write).

``RUN/results/results.parquet`` has one row per (cell, test task): the columns below. The
reports require :data:`RESULTS_COLUMNS` and read the optional provenance ones when present.
``RUN/records/<stage id>.json`` holds one record per finished stage (``reports/records.py``
reads them).
"""
from __future__ import annotations

#: of results.parquet's rows; the reports read this version only
SCHEMA_VERSION = 1
#: of the JSON records under RUN/records/
RECORD_VERSION = 2      # 2: tags, the resolved config, code versions, git_dirty

#: the report tables a results row may feed (the paper's table labels)
TABLE_IDS: tuple[str, ...] = (
    "sim-results",
    "abl-results",
    "multi-task-results",
    "ablation_act_diffusion",
    "auto-alpha",
    "new-appearances",
    "single-camera",
    "cross-sim",
    "checkpoint-selection",
    "tuned-vs-default",
    "learned-detector",
)

#: required columns of results.parquet
RESULTS_COLUMNS: tuple[str, ...] = (
    "schema_version", "table", "method", "task", "demos", "variant", "seed", "success",
    "detector", "n_seeds_asked",
)
#: optional columns the store writes and the reports read when present
PROVENANCE_COLUMNS: tuple[str, ...] = (
    "git_commit",    # the test record's commit
    "git_commits",   # the distinct commits of all the cell's records (demos .. test), comma-separated
    "git_dirty",     # any of the cell's records was made from a tree with uncommitted changes
    "git_dirty_stages",  # which: "<stage kind>@<commit>", comma-separated ("" for none)
    "code_versions",  # JSON: component ("task open_drawer", "runner act", "demo schema") -> its distinct
                      # versions among the cell's records (two of one component: another code's numbers)
    "tags",          # the runner's tags() as JSON
    "failures",      # per-episode outcome counts as JSON: {"success": n, "ik_failed": m, ...}
    "waypoint_miss",  # per role, per expert waypoint, the median miss over the episodes (m), as JSON
    "method_label",  # the runner's report label (``Runner.label``)
    "trains",        # whether the runner trains (``Runner.trains()``): else its result holds for any demo count
    "sim",           # the simulator the test episodes ran on
    "train_sim",     # the simulator of the training demos and the validation episodes
    "val_score",     # the selection's validation success of the checkpoints the test used (%; NaN: no selection)
)
CHECKPOINT_COLUMNS: tuple[str, ...] = ("cell", "policy", "checkpoint_step", "success")
EVALUATION_COLUMNS: tuple[str, ...] = ("cell", "candidate", "success")
