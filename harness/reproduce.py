"""``harness reproduce RUN --cell CELL``: rerun one recorded cell from nothing and compare.

The cell's stages (its demos, trainings, selection with every validation evaluation, test) run
again in a scratch folder with the run's own resolved spec (RUN/spec.yaml), through the same sweep
machinery, and each new record is compared with the committed one: the demo arrays' digest, each
checkpoint's digest and the training's last logged losses, every validation score, every test
episode's outcome. What may differ without the cell differing (timings, sessions, the machine,
where a stage ran) is left out, as ``record_equal_view`` leaves it out for a resumed run; the git
commit and package versions are shown beside a difference, not counted as one. The first
difference of each record is printed; the exit code is 0 when every record is the same, 1 when
one differs or is missing.

Where a cell cannot be bit-identical (another CPU's kernels: harness/kernels.py pins what torch
lets it pin), ``--judge statistics`` judges it by its test outcomes instead and says so: the
rerun and the record ran the same test episodes (the same seeds), so each test stage is a paired
comparison, and McNemar's exact test on the episodes one won and the other lost gives the chance
of a split at least as uneven from two equally good policies. The cell is consistent when every
test stage's p is at least ``alpha`` (5%); the machines of both sides (``machine`` of the
records: CPU model, kernel flags and pins, threads) are printed beside the verdict, and the exit
code is 0 when consistent, 1 otherwise. A missing test record is a difference either way.
"""
from __future__ import annotations

import json
import math
import os
import sys

from harness.cli.errors import InputError

IGNORED = {"git_commit", "git_dirty", "versions", "record_version"}   # shown, not compared
NEWER = {"arrays_sha256"}        # fields records made before them lack: compared where the record has them


def first_difference(a, b, path: str = "") -> str | None:
    """Where ``a`` and ``b`` first differ (a dotted path and both values), None when equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                return f"{path}{k}: {'absent' if k not in a else _short(a[k])} in the rerun, " \
                       f"{'absent' if k not in b else _short(b[k])} in the record"
            d = first_difference(a[k], b[k], f"{path}{k}.")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path.rstrip('.')}: {len(a)} items in the rerun, {len(b)} in the record"
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{path}{i}.")
            if d:
                return d
        return None
    return None if a == b else f"{path.rstrip('.')}: {_short(a)} in the rerun, {_short(b)} in the record"


def _short(v) -> str:
    s = json.dumps(v, default=str)
    return s if len(s) <= 120 else s[:117] + "..."


def mcnemar_exact(lost: int, won: int) -> float:
    """Two-sided exact McNemar p for a paired comparison with ``lost`` and ``won`` discordant pairs:
    the chance that a fair coin splits ``lost + won`` flips at least as unevenly."""
    n, k = lost + won, min(lost, won)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def paired_outcomes(record: dict, rerun: dict) -> dict:
    """The two test records' episodes paired by episode seed: how many each won, and how many
    the rerun lost (won in the record) and won (lost in the record); unpaired seeds are counted."""
    old = {e["seed"]: bool(e.get("success")) for e in record.get("episodes", [])}
    new = {e["seed"]: bool(e.get("success")) for e in rerun.get("episodes", [])}
    both = sorted(set(old) & set(new))
    return {"paired": len(both), "unpaired": len(set(old) ^ set(new)),
            "record_won": sum(old[s] for s in both), "rerun_won": sum(new[s] for s in both),
            "lost": sum(old[s] and not new[s] for s in both), "won": sum(new[s] and not old[s] for s in both)}


def describe_machine(m: dict | None) -> str:
    """A record's ``machine`` (harness/sweep/provenance.py) in one line: what can move its floats."""
    if not m:
        return "not recorded"
    pins = "/".join(sorted({str(v).upper() for v in (m.get("kernel_pins") or {}).values() if v})) or "none"
    return (f"{m.get('cpu') or '?'} ({','.join(m.get('cpu_flags') or []) or 'no AVX flags'}; "
            f"kernels {m.get('torch_cpu_capability') or '?'}, pins {pins}; {m.get('torch_threads', '?')} torch threads)")


def statistical_verdict(test_pairs: list[tuple[str, dict | None, dict | None]], alpha: float = 0.05
                        ) -> tuple[bool, list[str]]:
    """Each test stage's paired comparison (:func:`paired_outcomes`, :func:`mcnemar_exact`): whether
    every one is consistent at ``alpha``, and one line per stage saying why."""
    ok, lines = True, []
    for rid, old, new in test_pairs:
        if old is None or new is None:
            ok = False
            lines.append(f"  {rid}: {'not made by the rerun' if new is None else 'only in the rerun'}: nothing to compare")
            continue
        o = paired_outcomes(old, new)
        p = mcnemar_exact(o["lost"], o["won"])
        good = p >= alpha and o["unpaired"] == 0
        ok = ok and good
        lines.append(f"  {rid}: {o['rerun_won']}/{o['paired']} in the rerun, {o['record_won']}/{o['paired']} in the "
                     f"record; {o['lost'] + o['won']} episodes differ ({o['lost']} lost, {o['won']} won), "
                     f"McNemar exact p = {p:.3f}: " + ("consistent" if good else "not consistent")
                     + f" at {alpha:.0%}" + (f"; {o['unpaired']} episode seeds unpaired" if o["unpaired"] else ""))
    return ok, lines


def cell_record_ids(plan, cell, records) -> list[str]:
    """The ids of every record ``cell`` made in ``records`` (a RunRecords): its planned stages and
    the validation evaluations (and their shards) its selection ran."""
    ids = [sid for sid, m in plan.stages().items() if cell.id in m["cells"]]
    sel = records.get(cell.select_stage.id) if cell.select_stage else None
    for e in (sel or {}).get("evaluations", []):
        for rid in e.get("records", []):
            if rid not in ids:
                ids.append(rid)
                ids += [s for s in (records.get(rid) or {}).get("shards", []) if s not in ids]
    return ids


def reproduce(run_dir: str, cell_id: str, out: str, *, num_cpus: int | None = None, address: str | None = None,
              progress: bool = True, judge: str = "records", alpha: float = 0.05) -> int:
    import yaml

    from harness.sweep.execute import run_sweep
    from harness.sweep.load import validate_doc
    from harness.sweep.plan import Plan, build_plan
    from harness.sweep.store import record_equal_view
    from reports.records import RunRecords

    spec_path = os.path.join(run_dir, "spec.yaml")
    if not os.path.isfile(spec_path) or not os.path.isdir(os.path.join(run_dir, "records")):
        raise InputError(f"{run_dir}: not a run folder (no spec.yaml and records/)")
    with open(spec_path) as f:
        plan = build_plan(validate_doc(yaml.safe_load(f)))
    cells = {c.id: c for c in plan.runnable}
    if cell_id not in cells:
        raise InputError(f"--cell: {cell_id!r} is not a cell of {run_dir} ({len(cells)} cells, e.g. "
                         f"{', '.join(list(cells)[:3])})")
    cell = cells[cell_id]
    committed = RunRecords(run_dir)
    if not all(committed.has(t.id) for t in cell.test_stages):
        raise InputError(f"--cell: {cell_id} has no test record in {run_dir} under this code's stage ids "
                         "(not run there, or its code versions changed since)")
    if os.path.isdir(os.path.join(out, "records")) and os.listdir(os.path.join(out, "records")):
        raise InputError(f"--out: {out} already holds records; a reproduction starts from an empty folder")
    ids = cell_record_ids(plan, cell, committed)

    summary = run_sweep(Plan(spec=plan.spec, cells=[cell]), out, num_cpus=num_cpus, address=address, progress=progress)
    if summary["stopped"]:
        print("reproduce: stopped before the cell finished: nothing compared", file=sys.stderr)
        return 130
    rerun = RunRecords(out)
    differ = same = 0
    print(f"reproduce {cell_id} of {run_dir} in {out}: {len(ids)} records")
    for rid in ids + [r for r in cell_record_ids(plan, cell, rerun) if r not in ids]:
        old, new = committed.get(rid), rerun.get(rid)
        if old is None or new is None:
            differ += 1
            print(f"  {rid}: {'only in the rerun' if old is None else 'not made by the rerun'}")
            continue
        b = {k: v for k, v in record_equal_view(old).items() if k not in IGNORED}
        a = {k: v for k, v in record_equal_view(new).items() if k not in IGNORED and (k in b or k not in NEWER)}
        d = first_difference(a, b)
        if d is None:
            same += 1
            print(f"  {rid} ({old.get('stage')}): same")
            continue
        differ += 1
        print(f"  {rid} ({old.get('stage')}): differs at {d}")
        for k in ("machine", "git_commit", "versions"):
            if old.get(k) != new.get(k):
                print(f"    {k}: {_short(new.get(k))} in the rerun, {_short(old.get(k))} in the record")
    print(f"reproduce: {same} of {same + differ} records the same" + (f", {differ} differ or are missing" if differ else ""))
    if judge != "statistics" or not differ:
        return 0 if not differ else 1
    tests = [t.id for t in cell.test_stages]
    ok, lines = statistical_verdict([(t, committed.get(t), rerun.get(t)) for t in tests], alpha)
    machines = {side: sorted({describe_machine(r.get("machine")) for r in
                              (store.get(i) for i in ids) if r and r.get("stage") in ("train", "shard", "test")})
                for side, store in (("record", committed), ("rerun", rerun))}
    print(f"judged by statistics, not record for record ({differ} records differ): the test outcomes are "
          + ("consistent" if ok else "not consistent"))
    print("\n".join(lines))
    for side, ms in machines.items():
        print(f"  machines of the {side}: {'; '.join(ms) or 'not recorded'}")
    return 0 if ok else 1
