"""The command line, ``python -m harness <command>``: the parser and the table of commands
(``parser.py``), the commands by what they work on (``episodes.py``: one task's demos, evaluations,
trainings and keyframe diagnostics; ``scene.py``: the scene, layouts and benchmarks; ``runs.py``:
sweeps, tuning and run folders), and what every command shares: input checks (``inputs.py``), the
one-line ``error:`` with exit code 2 (``errors.py``), durations (``text.py``)."""


def main(argv=None) -> int:
    from harness.cli.parser import main as _main     # not at import: harness.cli.errors is imported widely
    return _main(argv)
