"""Test-session settings: one intra-op torch thread per process (the suite shares 2 cores with
the simulator; more threads only oversubscribe them), and torch's CPU kernels at the level every
harness command holds them to (harness/kernels.py), before torch loads, so that what a test
trains in-process is what a sweep's workers train."""
import os

from harness.kernels import pin

pin()
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("RAY_AUTH_MODE", "disabled")

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass
