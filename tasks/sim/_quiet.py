"""Import pybullet without its build-time banner landing on stdout (``--json`` commands must print
exactly one JSON object there): the banner is sent to stderr instead. ``tasks/sim/pybullet_sim.py``
imports pybullet through :func:`import_pybullet`, so the banner is redirected wherever the
simulator is first loaded (``import tasks`` loads none)."""
from __future__ import annotations

import ctypes
import os
import sys
import threading

_LOCK = threading.Lock()   # two threads swapping fd 1 at once could leave stdout on stderr


def import_pybullet():
    with _LOCK:
        if "pybullet" in sys.modules:
            return sys.modules["pybullet"]
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            os.dup2(2, 1)
            import pybullet
            try:
                ctypes.CDLL(None).fflush(None)
            except OSError:
                pass
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        return pybullet
