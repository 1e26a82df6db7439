"""Digests of the report each committed results folder builds: a change to the code that leaves
every result alone must leave every report byte for byte the same (``tests/test_reports.py``
rebuilds each report and compares).

A report's text and pictures are digested: the LaTeX tables, the Markdown and HTML pages and the
figures' PNGs. Left out: the PDFs (pdflatex and matplotlib stamp them with the time) and the
LaTeX log, and the PNGs of the PDF's pages (their source, ``tables.tex``, is digested).

    python -m tests.report_digests            # rebuild every committed report, compare
    python -m tests.report_digests --write    # ... and record the digests (a deliberate change)

The digests are of reports built with pdflatex on the path (``index.html`` links the PDF when
there is one), as CI has it.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DIGESTS = ROOT / "tests" / "data" / "report_digests.json"
KEPT = (".tex", ".md", ".html", ".png")


def committed_runs() -> list[str]:
    return sorted(p.parent.parent.name for p in (ROOT / "results").glob("*/results/results.parquet"))


def digests(out_dir: Path) -> dict[str, str]:
    """{path relative to the report folder: sha256} of the files a report's bytes are checked on."""
    out = {}
    for p in sorted(out_dir.rglob("*")):
        rel = p.relative_to(out_dir).as_posix()
        if not p.is_file() or p.suffix not in KEPT or (p.suffix == ".png" and rel.startswith("tables-p")):
            continue
        out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def build(run: str, out_dir: Path) -> int:
    """What ``python -m harness report results/RUN --compare-paper --out DIR`` writes: through the
    harness's command, which gives the report the methods' labels and paper profiles (a run whose
    results carry no labels is named by them)."""
    from harness.cli import main
    return main(["report", str(ROOT / "results" / run), "--compare-paper", "--out", str(out_dir)]
                + ([] if shutil.which("pdflatex") else ["--no-pdf"]))


def differences(run: str, got: dict[str, str], recorded: dict[str, dict[str, str]], pdf: bool) -> list[str]:
    """What differs from the recorded digests of ``run`` (without pdflatex: the HTML pages, which
    link the PDF, are not compared)."""
    want = dict(recorded.get(run, {}))
    if not pdf:
        want = {k: v for k, v in want.items() if not k.endswith(".html")}
        got = {k: v for k, v in got.items() if not k.endswith(".html")}
    if not want:
        return [f"no digests recorded for results/{run}"]
    return ([f"{k}: changed" for k in sorted(set(got) & set(want)) if got[k] != want[k]]
            + [f"{k}: no longer written" for k in sorted(set(want) - set(got))]
            + [f"{k}: new" for k in sorted(set(got) - set(want))])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="record the digests in tests/data/report_digests.json")
    args = ap.parse_args(argv)
    if args.write and not shutil.which("pdflatex"):
        print("error: --write needs pdflatex (the recorded digests are of reports with their PDF)", file=sys.stderr)
        return 2
    recorded = json.loads(DIGESTS.read_text()) if DIGESTS.is_file() else {}
    now, bad = {}, 0
    with tempfile.TemporaryDirectory(prefix="report-digests-") as tmp:
        for run in committed_runs():
            out = Path(tmp) / run
            if build(run, out) != 0:
                print(f"results/{run}: the report failed", file=sys.stderr)
                return 1
            now[run] = digests(out)
            diff = differences(run, now[run], recorded, pdf=bool(shutil.which("pdflatex")))
            bad += bool(diff)
            print(f"results/{run}: {len(now[run])} files, " + ("same" if not diff else "; ".join(diff[:6])))
    if args.write:
        DIGESTS.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"wrote {DIGESTS.relative_to(ROOT)}")
        return 0
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
