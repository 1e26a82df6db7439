"""Where a record comes from: the code's versions (part of every stage's cache key), the git
commit and whether the tree had uncommitted changes, package versions.

Code versions: each task class has ``version`` (its layout, physics, expert, success check),
the demo files have ``tasks.demos.SCHEMA_VERSION`` and each runner has ``version`` (its training
and rollout). A stage's versions are those its result depends on (:func:`stage_versions`); they go
into its id (harness/sweep/plan.py) and its record, so that bumping one makes a sweep redo what it
affects and ``harness status`` lists the records that the current code would not reuse.
"""
from __future__ import annotations

import os
import platform
import subprocess
from collections.abc import Sequence

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PACKAGES = ("numpy", "torch", "pybullet", "ompl", "sapien", "ray", "pydantic", "h5py", "gymnasium", "voxactb-bench")


# ------------------------------------------------------------------ the machine a stage ran on
def machine() -> dict:
    """What of the machine can move a stage's numbers, read on the worker that ran it: the CPU
    model and its flags that pick torch's kernels (AVX-512, AMX, bf16), torch's thread count and the
    kernel level it dispatches to, the oneDNN / MKL builds. Two records of one stage that differ here
    may differ in their floats (issue 49: the same seeds gave other weights on another machine)."""
    out: dict = {"platform": platform.machine(), "cpus": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as f:
            info = f.read()
        model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("model name")), None)
        flags = next((ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags")), [])
        out["cpu"] = model
        out["cpu_flags"] = sorted(f for f in set(flags) if f.startswith(("avx512", "amx", "avx2", "fma")) or f == "avx_vnni")
    except OSError:
        out["cpu"] = platform.processor() or None
    try:
        import torch
        out["torch_threads"] = torch.get_num_threads()
        out["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
        out["mkldnn"] = bool(torch.backends.mkldnn.is_available())
        out["mkl"] = bool(torch.backends.mkl.is_available())
        out["deterministic_algorithms"] = torch.are_deterministic_algorithms_enabled()
    except Exception:   # noqa: BLE001 - torch absent: the stage used none
        pass
    from harness.kernels import pins_in_effect
    out["kernel_pins"] = pins_in_effect()      # the kernel level it was held to (harness/kernels.py)
    return out


# ------------------------------------------------------------------ code versions
def task_version(task: str) -> int:
    from tasks.registry import get_task
    return int(get_task(task).version)


def task_eval_version(task: str) -> int:
    from tasks.registry import get_task
    return int(get_task(task).eval_version)


def demo_schema() -> int:
    from tasks.demos import SCHEMA_VERSION
    return int(SCHEMA_VERSION)


def runner_version(method: str) -> int:
    from methods.runner import get_runner
    return int(get_runner(method).version)


def stage_versions(kind: str, tasks: Sequence[str], method: str | None = None,
                   trains: bool = True) -> dict:
    """The code versions a stage's result depends on: ``demos`` its task's and the demo schema;
    the others the cell's tasks', the runner's and (for a runner that trains on demos) the schema;
    the evaluating stages (every kind but ``demos`` and ``train``) also the tasks' evaluation
    versions (``task_eval``), left out while all of them are 0 so that ids made before it stay."""
    out: dict = {"tasks": {t: task_version(t) for t in tasks}}
    if kind == "detector":                 # a learned detector: its task's scenes and its own code
        from methods.perception.learned import VERSION
        out["detector"] = int(VERSION)
        return out
    if kind == "demos":
        out["demo_schema"] = demo_schema()
        return out
    if kind != "train" and any(task_eval_version(t) for t in tasks):
        out["task_eval"] = {t: task_eval_version(t) for t in tasks}
    if method is not None:
        out["runner"] = {"name": method, "version": runner_version(method)}
    if trains:
        out["demo_schema"] = demo_schema()
    return out


def stale_reason(versions: dict | None, kind: str | None = None) -> str | None:
    """Why a record made with ``versions`` is not what the current code would make (None: it is);
    ``kind`` is the record's stage kind (an evaluating stage also depends on ``task_eval``)."""
    if not versions:
        return "no code versions recorded (made before versions were)"
    diffs = []
    for t, v in (versions.get("tasks") or {}).items():
        try:
            now = task_version(t)
        except KeyError:
            diffs.append(f"task {t} no longer exists")
            continue
        if now != v:
            diffs.append(f"task {t} v{v} -> v{now}")
    if "detector" in versions:
        from methods.perception.learned import VERSION
        if versions["detector"] != VERSION:
            diffs.append(f"learned detector v{versions['detector']} -> v{VERSION}")
    if kind not in ("demos", "train", "detector"):     # the stages that evaluate also keep the evaluation version
        for t in versions.get("tasks") or {}:
            try:
                now = task_eval_version(t)
            except KeyError:
                continue
            was = (versions.get("task_eval") or {}).get(t, 0)
            if now != was:
                diffs.append(f"task {t} evaluation v{was} -> v{now}")
    if "demo_schema" in versions and versions["demo_schema"] != demo_schema():
        diffs.append(f"demo schema v{versions['demo_schema']} -> v{demo_schema()}")
    r = versions.get("runner")
    if r:
        try:
            now = runner_version(r["name"])
        except KeyError:
            diffs.append(f"runner {r['name']} no longer exists")
        else:
            if now != r["version"]:
                diffs.append(f"runner {r['name']} v{r['version']} -> v{now}")
    return "; ".join(diffs) or None


# ------------------------------------------------------------------ git
def git_commit(root: str | None = None) -> str:
    """HEAD's commit, read from .git (no git process); "unknown" without one."""
    root = root or ROOT
    g = os.path.join(root, ".git")
    try:
        if os.path.isfile(g):   # a worktree: "gitdir: ..."
            with open(g) as f:
                g = f.read().split(":", 1)[1].strip()
        with open(os.path.join(g, "HEAD")) as f:
            head = f.read().strip()
        if not head.startswith("ref:"):
            return head
        ref = head.split(None, 1)[1]
        common = os.path.join(g, "commondir")
        dirs = [g]
        if os.path.isfile(common):
            with open(common) as f:
                dirs.append(os.path.join(g, f.read().strip()))
        for d in dirs:
            p = os.path.join(d, ref)
            if os.path.isfile(p):
                with open(p) as f:
                    return f.read().strip()
        for d in dirs:
            packed = os.path.join(d, "packed-refs")
            if os.path.isfile(packed):
                with open(packed) as f:
                    for line in f:
                        if line.strip().endswith(" " + ref):
                            return line.split()[0]
    except (OSError, IndexError):
        pass
    return "unknown"


def git_dirty(root: str | None = None) -> bool | None:
    """Whether the work tree has uncommitted changes (``git status --porcelain``: modified,
    staged or untracked files); None when git or the repository is not there."""
    try:
        r = subprocess.run(["git", "-C", root or ROOT, "status", "--porcelain"], capture_output=True,
                           text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    if r.returncode != 0:
        return None
    return bool(r.stdout.strip())


_PROV: dict | None = None


def provenance() -> dict:
    """The process's provenance (computed once): git commit and dirtiness, package versions, host."""
    global _PROV
    if _PROV is None:
        from importlib.metadata import PackageNotFoundError, version
        v = {"python": platform.python_version()}
        for p in PACKAGES:
            try:
                v[p] = version(p)
            except PackageNotFoundError:
                pass
        _PROV = {"git_commit": git_commit(), "git_dirty": git_dirty(), "versions": v, "host": platform.node()}
    return _PROV
