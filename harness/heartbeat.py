"""A worker stage's sign of life: what a sweep reads to tell a slow stage from a hung one.

A stage makes progress when an evaluation finishes an episode (``tick``, called by
harness/evaluation/evaluate.py) or when a file under its output folder changes (a training's log
row, checkpoint or resume file; a demo set's growing HDF5). ``Watch`` runs in the worker beside the
stage and reports each change to the sweep's ``Beats`` actor; the driver cancels a stage whose last
report is older than ``spec.stall_s`` (harness/sweep/execute.py) and retries it as it would a dead
worker. Outside a sweep nothing listens and ``tick`` only counts.
"""
from __future__ import annotations

import os
import threading
import time

_ticks = 0


def tick() -> None:
    """One unit of progress (an evaluation episode finished)."""
    global _ticks
    _ticks += 1


def _folder_signature(folders: list[str]) -> tuple:
    sig = []
    for root in folders:
        for d, _, names in os.walk(root):
            for n in names:
                try:
                    st = os.stat(os.path.join(d, n))
                except OSError:
                    continue
                sig.append((d, n, st.st_size, st.st_mtime_ns))
    return tuple(sorted(sig))


class Watch:
    """While the block runs, reports to ``beat`` (a callable) at the start and after each change
    of the progress counter or of the files under ``folders``, looking every ``every_s``."""

    def __init__(self, beat, folders: list[str], every_s: float):
        self.beat, self.folders, self.every_s = beat, folders, every_s
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="heartbeat", daemon=True)

    def _state(self) -> tuple:
        return _ticks, _folder_signature(self.folders)

    def _loop(self) -> None:
        last = self._state()
        while not self.stop.wait(self.every_s):
            now = self._state()
            if now != last:
                last = now
                self._send()

    def _send(self) -> None:
        try:
            self.beat()
        except Exception:   # noqa: BLE001 - the listener is gone (the driver ended): nothing to tell
            pass

    def __enter__(self):
        self._send()
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()
        return False


class Beats:
    """The sweep's listener (a Ray actor on the driver's node): the last report of each stage
    attempt, as seconds since it came."""

    def __init__(self):
        self.last: dict[str, float] = {}

    def beat(self, key: str) -> None:
        self.last[key] = time.monotonic()

    def ages(self) -> dict[str, float]:
        now = time.monotonic()
        return {k: now - t for k, t in self.last.items()}
