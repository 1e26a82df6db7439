"""One CPU kernel level for every training and evaluation: the same floats on every x86 machine
that has AVX2, whatever else its CPU offers.

torch picks its CPU kernels by what the CPU supports, in three places: ATen's vectorised kernels
(``ATEN_CPU_CAPABILITY``: default, avx2, avx512), oneDNN's convolutions and matmuls
(``ONEDNN_MAX_CPU_ISA``) and MKL's BLAS (``MKL_CBWR``, conditional numerical reproducibility).
Each moves the floats: a 20-step Diffusion Policy smoke training on an AVX2 machine (AMD EPYC,
one thread) gives other checkpoint bytes with ``ATEN_CPU_CAPABILITY=default``, with
``ONEDNN_MAX_CPU_ISA=SSE41`` and with ``MKL_CBWR=COMPATIBLE``, and the same bytes twice with none
set or with all three at AVX2 (issue 49: an AVX-512 machine trained other weights from the same
seeds). So the harness pins all three at AVX2 before torch loads (``pin``: the CLI's entry point;
a sweep's local Ray workers inherit the environment, a cluster's get it in the runtime env; the
test suite's conftest; a script that trains through ``methods`` directly calls it first), and
every record's ``machine`` names the pins it ran under. On the AVX2 machine above, ATen and oneDNN
pinned at AVX2 change nothing, MKL's AVX2 path does: a 20-step ACT smoke training gives other
bytes with ``MKL_CBWR=AVX2`` than without (Diffusion Policy's the same), so ACT trainings recorded
before the pins (at 7206df8) are not bit-reproduced by the pinned harness even on that machine;
their records' ``machine`` has no ``kernel_pins``. A variable already set is left as set, and
``VOXACTB_NATIVE_KERNELS=1`` pins nothing (the CPU's own best kernels: faster on AVX-512 machines,
other floats). A CPU without AVX2 gets no pins (its kernels are below the pinned level anyway).
"""
from __future__ import annotations

import os

__all__ = ["PINS", "SWITCH", "pin", "pins_in_effect"]

#: the kernel level every machine is held to
PINS = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_CBWR": "AVX2"}
#: set to 1: no pins, the CPU's own kernels
SWITCH = "VOXACTB_NATIVE_KERNELS"


def _has_avx2() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx2" in line.split()
    except OSError:
        pass
    return False


def pin(environ=None) -> dict[str, str]:
    """Sets the pins in ``environ`` (``os.environ``) where they are not set already; returns what
    it set. Must run before torch is imported to take effect in this process."""
    env = os.environ if environ is None else environ
    if env.get(SWITCH, "") not in ("", "0") or not _has_avx2():
        return {}
    out = {}
    for k, v in PINS.items():
        if k not in env:
            env[k] = v
            out[k] = v
    return out


def pins_in_effect(environ=None) -> dict[str, str | None]:
    """The three kernel variables as this process sees them (None: unset, the CPU's own level)."""
    env = os.environ if environ is None else environ
    return {k: env.get(k) for k in PINS}
