"""Ray for the sweeps: the remote stage task, which errors mean a dead worker, and a local
cluster's life (its temp dir inside the run folder, the orphans a killed driver left, start and
stop). harness/sweep/execute.py schedules stages on it; nothing here knows a plan."""
from __future__ import annotations

import os
import signal
import tempfile
import time
from contextlib import contextmanager
from typing import TYPE_CHECKING

from harness.sweep.store import Store
from tasks.atomic import atomic_write

if TYPE_CHECKING:
    from harness.sweep.plan import Plan

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


_REMOTE = None


def stage_task():
    """The Ray remote function that runs one stage on a worker (harness/sweep/stages.py's FUNCTIONS);
    made once per process, after Ray is imported."""
    global _REMOTE
    if _REMOTE is None:
        import ray

        @ray.remote(max_retries=0)
        def stage_task(kind: str, kwargs: dict, files: dict | None = None, beats=None, beat_key: str = "",
                       beat_every_s: float = 10.0) -> dict:
            """``files``: the stage's files through a storage (harness/sweep/storage.py), None
            where the run folder is shared. ``beats``: the sweep's listener (harness/heartbeat.py),
            told of the stage's progress as ``beat_key``."""
            import socket
            from contextlib import nullcontext

            from harness.heartbeat import Watch
            from harness.sweep.stages import FUNCTIONS
            from harness.sweep.storage import staged
            t0 = time.time()
            with staged(files, kwargs) as (kw, back):
                watch = nullcontext() if beats is None else \
                    Watch(lambda: beats.beat.remote(beat_key), [kw["out_dir"]] if kw.get("out_dir") else [], beat_every_s)
                with watch:
                    out = FUNCTIONS[kind](**kw)
            out = back(out)
            out["pid"] = os.getpid()
            out["host"] = socket.gethostname()
            out["node"] = ray.get_runtime_context().get_node_id()
            out["gpus"] = [str(g) for g in ray.get_gpu_ids()]    # the GPU slots Ray gave the stage
            out["ran"] = [t0, time.time()]                        # when it held them (the worker's clock)
            from harness.sweep.provenance import machine
            out["machine"] = machine()                            # what can move its floats
            return out

        _REMOTE = stage_task
    return _REMOTE


def worker_death_errors() -> tuple:
    """The Ray errors that mean a worker died (retried), not that a stage raised (not retried)."""
    import ray.exceptions as E
    return tuple(getattr(E, n) for n in ("WorkerCrashedError", "OutOfMemoryError", "NodeDiedError", "ObjectLostError",
                                         "LocalRayletDiedError", "OwnerDiedError", "RaySystemError")
                 if hasattr(E, n))


def ray_temp_dir(store: Store) -> str:
    """Ray's temp dir inside the run folder, unless the path is too long for its unix sockets
    (< 108 bytes with the session and socket names appended): then a short one under /tmp,
    recorded in RUN/ray_tmp.txt."""
    d = store.path("ray_tmp")
    if len(d) > 40:
        rec = store.path("ray_tmp.txt")
        if os.path.isfile(rec):
            prev = open(rec).read().strip()
            if prev and os.path.isdir(prev):
                return prev
        os.makedirs("/tmp/vxb", exist_ok=True)
        d = tempfile.mkdtemp(prefix="r", dir="/tmp/vxb")
        atomic_write(store.path("ray_tmp.txt"), d + "\n")
    return d


def reap_orphans(ray_dir: str) -> list[int]:
    """SIGKILLs what a killed driver's local Ray left running (its agents outlive the raylet):
    the processes of this user with a file open under this run's Ray temp dir. Called with the
    run folder's lock held, so no live sweep owns them."""
    killed = []
    if not os.path.isdir("/proc") or not os.path.isdir(ray_dir):
        return killed
    me, uid = os.getpid(), os.getuid()
    prefix = os.path.realpath(ray_dir) + os.sep
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == me:
            continue
        try:
            if os.stat(f"/proc/{d}").st_uid != uid:
                continue
            for fd in os.listdir(f"/proc/{d}/fd"):
                try:
                    if os.readlink(f"/proc/{d}/fd/{fd}").startswith(prefix):
                        os.kill(int(d), signal.SIGKILL)
                        killed.append(int(d))
                        break
                except OSError:
                    continue
        except OSError:
            continue
    return killed


@contextmanager
def driving(store: Store):
    """A driver's session on a run folder (``harness sweep``'s, ``harness tune``'s): the folder
    locked for the block (one driver per folder; an InputError names the live one), and at its
    end, however it ends, Ray shut down if the block started or joined it (``start_ray``) and the
    folder unlocked."""
    store.lock()
    try:
        yield
    finally:
        stop_ray(store)


def stop_ray(store: Store) -> None:
    """The end of a driver's session: Ray shut down (best effort) and the run folder unlocked."""
    import ray
    if ray.is_initialized():
        try:
            ray.shutdown()
        except Exception:   # noqa: BLE001
            pass
    store.unlock()


def start_ray(store: Store, address: str | None = None, num_cpus: int | None = None) -> bool:
    """Starts a local Ray (True) or joins ``address`` (False)."""
    import ray
    paths = [ROOT] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    os.environ["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))   # workers import the project
    if address:
        # the cluster's workers import this project from the same path (one machine, or a shared
        # filesystem, which the run folder needs anyway): PYTHONPATH travels in the runtime env
        from harness.kernels import pins_in_effect
        pins = {k: v for k, v in pins_in_effect().items() if v is not None}   # the driver's kernel level
        ray.init(address=address, log_to_driver=False, logging_level="ERROR",
                 runtime_env={"env_vars": {"PYTHONPATH": os.environ["PYTHONPATH"], **pins}})
        return False
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    tmp = ray_temp_dir(store)
    reap_orphans(tmp)
    ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, _temp_dir=tmp,
             log_to_driver=False, logging_level="ERROR")
    return True


# ------------------------------------------------------------------ resources the cluster must offer
def resource_kinds_to_run(plan: "Plan", done: set[str]) -> list[str]:
    """The ``spec.resources`` entries that stages still to run take: demos, train (the trainings
    and the learned detectors'), select (the selection's validation episodes), test."""
    stages = {"demos": lambda c: [s.id for s in c.demo_stages],
              "train": lambda c: [s.id for s in (*c.detector_stages, *c.train_stages)],   # a detector trains on its entry
              "select": lambda c: [c.select_stage.id] if c.select_stage else [],
              "test": lambda c: [t.id for t in c.test_stages]}
    return [kind for kind, ids in stages.items() if any(i not in done for c in plan.runnable for i in ids(c))]


def check_cluster_fits(plan: "Plan", done: set[str], nodes: list[dict]) -> None:
    """Raises InputError (one line: the stage kind, what it asks, what the cluster's nodes have)
    when no alive node of ``nodes`` (``ray.nodes()``) can run a stage the plan still has to run:
    Ray would queue such a task forever (an infeasible-task warning in a log nobody reads)."""
    from harness.cli.errors import InputError
    alive = [n.get("Resources") or {} for n in nodes if n.get("Alive", True)]
    for kind in resource_kinds_to_run(plan, done):
        r = getattr(plan.spec.resources, kind)
        need = {"CPU": r.cpus, "GPU": r.gpus, "memory": (r.memory_gb or 0.0) * 2**30}
        if any(all(node.get(k, 0.0) >= v for k, v in need.items() if v) for node in alive):
            continue
        raise InputError(f"resources.{kind}: the {kind} stages ask {_offer(need)}; no node of the cluster has that "
                         f"({len(alive)} node{'s' if len(alive) != 1 else ''}: "
                         f"{'; '.join(_offer(n) for n in alive) or 'none alive'})")


def _offer(res: dict) -> str:
    """``{"CPU": 2, "GPU": 0, "memory": bytes}`` as ``2 CPUs, 0 GPUs, 17.5 GB memory``."""
    out = [f"{res.get('CPU', 0):g} CPUs", f"{res.get('GPU', 0):g} GPUs"]
    if res.get("memory"):
        out.append(f"{res['memory'] / 2**30:.1f} GB memory")
    return ", ".join(out)
