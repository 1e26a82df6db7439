"""``run_study``: a tune file's study run, top to bottom.

1. The study (harness/tune/study.py): a storage holding another tune file's study is refused
   before anything is written; then the run folder is locked, a trial a killed driver left running
   is marked failed, and Ray starts (harness/sweep/cluster.py's ``driving``).
2. Ask / run / tell, ``parallel`` slots in flight: slot ``s`` is asked once slots
   ``0..s-parallel`` are finished; each runs in a thread of its own (harness/tune/trials.py). Ctrl-C
   or SIGTERM stops the sweep's stages (``Sweep.stoppable``, the same stop a sweep has); a stopped
   trial's slot runs again when the same command runs again.
3. The outputs (harness/tune/outputs.py), after each trial and at the end.
"""
from __future__ import annotations

import json
import os
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor
from concurrent.futures import wait as fwait
from typing import Any

import yaml

from harness.cli.inputs import writable_dir
from harness.tune.outputs import print_progress, progress_status, write_figures, write_outputs
from harness.tune.space import first_value, space_of, tune_options
from harness.tune.spec import TuneSpec, checked_trial_spec
from harness.tune.study import STORAGE_FILE, check_existing, open_study, slot_states, storage_of
from harness.tune.trials import Trials
from tasks.atomic import atomic_write


def run_study(tune: TuneSpec, run_dir: str, *, tune_file: str = "", storage: str | None = None,
              address: str | None = None, num_cpus: int | None = None, progress: bool = True) -> dict:
    from optuna.trial import TrialState

    from harness.sweep.cluster import driving, start_ray
    from harness.sweep.execute import Sweep
    from harness.sweep.plan import Plan
    from harness.sweep.store import Store

    # 1. the study (a storage holding another tune file's study is refused before anything is written)
    kind, where = storage_of(tune, run_dir, storage)
    check_existing(tune, kind, where)
    space = space_of(tune)
    base = checked_trial_spec(tune, {k: first_value(d) for k, d in space.items()}, "search_space")
    writable_dir(run_dir, "output")
    store = Store(run_dir)
    with driving(store):
        store.clean_partials()
        start_ray(store, address, num_cpus)
        # a trial's stage no node can run would wait forever: refused before the study is touched
        import ray

        from harness.sweep.cluster import check_cluster_fits
        from harness.sweep.plan import build_plan
        check_cluster_fits(build_plan(base), set(), ray.nodes())
        study = open_study(tune, kind, where, tune_file)
        done, interrupted = slot_states(study)
        atomic_write(store.path("tune.yaml"), yaml.safe_dump(tune.model_dump(mode="json"), sort_keys=False))
        atomic_write(store.path(STORAGE_FILE), store.portable(f"{kind}:{where}") + "\n")
        sweep = Sweep(Plan(spec=base, cells=[]), store, progress=False)
        trials = Trials(tune, sweep)
        t0 = time.time()
        session_walls: list[float] = []

        # 2. ask / run / tell, `parallel` slots in flight; slot s waits for slots 0..s-parallel
        todo = [s for s in range(tune.trials) if s not in done]
        inflight: dict[int, tuple[Any, Future, float]] = {}
        pool = ThreadPoolExecutor(max_workers=tune.parallel, thread_name_prefix="trial")
        last = {"t": 0.0, "line": ""}
        with sweep.stoppable(pool):      # Ctrl-C, SIGTERM or an error: the trials stop, their threads end
            while (todo or inflight) and not (sweep.stop_requested() and not inflight):
                while (todo and not sweep.stop_requested() and len(inflight) < tune.parallel
                       and all(x in done for x in range(todo[0] - tune.parallel + 1))):
                    slot = todo.pop(0)
                    study.sampler.prepare(slot)
                    trial = study.ask()
                    trial.set_user_attr("slot", slot)
                    options = tune_options(tune, trial, space)
                    trial.set_user_attr("options", options)
                    inflight[slot] = (trial, pool.submit(trials.run, trial, slot, options), time.time())
                fwait([f for _, f, _ in inflight.values()], timeout=1.0, return_when=FIRST_COMPLETED)
                for slot in sorted(inflight):
                    trial, fut, since = inflight[slot]
                    if not fut.done():
                        continue
                    del inflight[slot]
                    out = fut.result()
                    if out[0] == "complete":
                        study.tell(trial, out[1])
                    elif out[0] == "pruned":
                        study.tell(trial, state=TrialState.PRUNED)
                    elif out[0] == "failed":
                        trial.set_user_attr("error", out[1][:500])
                        study.tell(trial, state=TrialState.FAIL)
                    else:                      # stopped: the slot runs again (next time, when the driver stops)
                        study.tell(trial, state=TrialState.FAIL)
                        todo = sorted([*todo, slot])
                        continue
                    done.add(slot)
                    session_walls.append(time.time() - since)
                    write_outputs(tune, study, store, kind, where, tune_file)
                sweep.check_nodes()        # a node left and none can run a trial's stage: stop (below)
                sweep.check_stalls()       # a hung trial stage: cancelled and retried
                status = progress_status(tune, study, inflight, sweep, t0, session_walls)
                atomic_write(store.path("tune_status.json"), json.dumps(status, default=str))
                if progress:
                    print_progress(status, last)

        # 3. the outputs
        write_outputs(tune, study, store, kind, where, tune_file)
        figures = write_figures(study, store)
        status = progress_status(tune, study, {}, sweep, t0, session_walls)
        summary = {**status, "run_dir": store.root, "storage": f"{kind}:{where}", "interrupted_marked": interrupted,
                   "stopped": sweep.stop_requested() and status["finished"] < tune.trials,
                   "best_yaml": store.path("best.yaml") if os.path.isfile(store.path("best.yaml")) else None,
                   "trials_parquet": store.path("trials.parquet"), "figures": figures,
                   "session_trial_s": session_walls, "elapsed_s": time.time() - t0}
        store.write_summary(summary)
        if sweep.unfit:           # the cluster lost the nodes a trial's stage needs: one line, exit 2
            from harness.cli.errors import InputError
            raise InputError(sweep.unfit)
        return summary
