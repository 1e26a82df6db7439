"""One CPU kernel level for every run (harness/kernels.py): the pins the CLI sets before torch
loads, the switch that leaves them off, and that the kernel level is what moves a training's
bytes (so pinning it is what holds two machines' trainings together)."""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import pytest

from harness.kernels import PINS, SWITCH, _has_avx2, pin, pins_in_effect

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
needs_avx2 = pytest.mark.skipif(not _has_avx2(), reason="the pins apply on CPUs with AVX2")


@needs_avx2
def test_pin_sets_what_is_unset_and_leaves_the_rest():
    env = {"MKL_CBWR": "COMPATIBLE"}
    assert pin(env) == {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
    assert pins_in_effect(env) == {**PINS, "MKL_CBWR": "COMPATIBLE"}
    assert pin({SWITCH: "1"}) == {} and pins_in_effect({}) == dict.fromkeys(PINS)


@needs_avx2
def test_the_cli_runs_torch_at_the_pinned_level():
    code = ("import sys, runpy; sys.argv = ['harness', '--help']\n"
            "try:\n    runpy.run_module('harness', run_name='__main__')\nexcept SystemExit:\n    pass\n"
            "import torch, json, os; print(json.dumps([torch.backends.cpu.get_cpu_capability(), "
            "{k: os.environ.get(k) for k in %r}]))" % (list(PINS),))
    env = {k: v for k, v in os.environ.items() if k not in PINS and k != SWITCH}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**env, "PYTHONPATH": ROOT},
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    cap, pins = json.loads(out.stdout.strip().splitlines()[-1])
    assert cap == "AVX2" and pins == PINS
    native = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**env, "PYTHONPATH": ROOT, SWITCH: "1"},
                            capture_output=True, text=True)
    assert json.loads(native.stdout.strip().splitlines()[-1])[1] == dict.fromkeys(PINS)


def _train(tmp, name: str, **env) -> str:
    out = tmp / name
    base = {k: v for k, v in os.environ.items() if k not in PINS and k != SWITCH}
    r = subprocess.run([sys.executable, "-m", "harness", "train", "--task", "open_drawer", "--method", "diffusion_policy",
                        "--demos", "1", "--profile", "smoke", "--option", "steps=20", "--image-size", "32",
                        "--out", str(out)], cwd=ROOT, env={**base, "PYTHONPATH": ROOT, **env},
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return hashlib.sha256((out / "checkpoints" / "policy_step0000020.safetensors").read_bytes()).hexdigest()


@needs_avx2
@pytest.mark.integration
@pytest.mark.slow
def test_the_kernel_level_moves_a_trainings_bytes(tmp_path):
    """The same seeded training twice at the pinned level: the same bytes; at ATen's scalar
    kernels: other bytes (the difference the pins take away between an AVX2 and an AVX-512
    machine)."""
    a, b = _train(tmp_path, "a"), _train(tmp_path, "b")
    scalar = _train(tmp_path, "scalar", ATEN_CPU_CAPABILITY="default")
    assert a == b and scalar != a
