"""Import pybullet without its build-time banner landing on stdout (``--json`` commands must print
exactly one JSON object there): the banner is sent to stderr instead."""
from __future__ import annotations

import ctypes
import os
import sys


def import_pybullet():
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


pybullet = import_pybullet()
