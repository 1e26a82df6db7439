"""Resumable training: where a stopped training picks up, and what it needs to pick up exactly.

At every checkpoint, and between checkpoints every ``RESUME_EVERY_S`` seconds (``Schedule``), a
trainer that supports it (``Runner.resumable_training``) writes ``<policy>_resume.pt`` beside the
checkpoints: the step, the model's and the optimiser's state
(and the LR scheduler's and the EMA's where there are any), every random generator the training
draws from, and the checkpoints saved so far. Called again on the same folder with
``resume=True``, the trainer loads it and goes on from the next step; the steps after it are the
ones an uninterrupted training would have taken, so the final weights are the same bit for bit
(``tests/test_resume.py`` kills a training and compares). A finished training deletes the file.

The file also keeps ``elapsed_s``: the seconds the training has run over all its segments, each
counted from its ``load`` to its last ``save`` (what a killed segment trained after its last save
is trained again, and counted, by the next one). ``elapsed`` reads it, so the harness's training
record can say what a resumed training cost in all (``resumed_wall_s``), not only its last segment.

The file is read with ``torch.load(weights_only=True)``: tensors, numbers, strings and containers
only, so loading it runs no pickled code. A file written for another configuration is refused.
"""
from __future__ import annotations

import csv
import os
import random
import time
from typing import Any

import numpy as np
import torch

from methods.checkpoint import Checkpoint, CheckpointError

FORMAT = "voxactb-bench-resume/1"
# between checkpoints, a resume file once this many seconds have passed since the last one, so a
# stop loses at most ~5 min of training, not a checkpoint interval (VoxAct-B's cpu profile: 2,000
# steps, ~10 min). The environment's VOXACTB_RESUME_EVERY_S overrides it (0: after every step).
RESUME_EVERY_S = 300.0

# resume path -> (when this process's segment of that training began, the seconds of the earlier
# segments): set by ``load``, read by ``save``
_SEGMENTS: dict[str, tuple[float, float]] = {}


class Schedule:
    """When a training of ``steps`` steps writes its resume file: after every checkpoint but the
    last, and after any other step once ``every_s`` seconds have passed since the last one."""

    def __init__(self, steps: int, every_s: float | None = None):
        env = os.environ.get("VOXACTB_RESUME_EVERY_S")
        self.steps = steps
        self.every_s = every_s if every_s is not None else float(env) if env else RESUME_EVERY_S
        self.last = time.monotonic()

    def due(self, step: int, checkpointed: bool) -> bool:
        if step >= self.steps:          # a finished training needs none
            return False
        now = time.monotonic()
        if checkpointed or now - self.last >= self.every_s:
            self.last = now
            return True
        return False


def resume_path(out_dir: str, policy: str) -> str:
    return os.path.join(out_dir, f"{policy}_resume.pt")


def _np_global_state() -> dict:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def _set_np_global_state(s: dict) -> None:
    np.random.set_state((s["name"], s["keys"].numpy().astype(np.uint32), s["pos"], s["has_gauss"], s["cached"]))


def random_state(generators: dict[str, Any]) -> dict:
    """The global generators' states (torch, NumPy, Python) and those of ``generators`` (name ->
    a ``torch.Generator`` or a ``numpy.random.Generator``)."""
    version, internal, gauss = random.getstate()
    out: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": _np_global_state(),
                           "python": {"version": version, "internal": list(internal), "gauss": gauss}, "own": {}}
    for name, g in generators.items():
        if isinstance(g, torch.Generator):
            out["own"][name] = {"torch": g.get_state()}
        else:
            out["own"][name] = {"numpy": _big_ints_as_text(g.bit_generator.state)}
    return out


def set_random_state(state: dict, generators: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    _set_np_global_state(state["numpy"])
    py = state["python"]
    random.setstate((py["version"], tuple(py["internal"]), py["gauss"]))
    for name, g in generators.items():
        got = state["own"][name]
        if isinstance(g, torch.Generator):
            g.set_state(got["torch"])
        else:
            g.bit_generator.state = _text_as_big_ints(got["numpy"])


def _big_ints_as_text(d):
    """A NumPy bit generator's state holds 128-bit integers; kept as text so the file stays plain."""
    if isinstance(d, dict):
        return {k: _big_ints_as_text(v) for k, v in d.items()}
    if isinstance(d, int) and not isinstance(d, bool):
        return f"int:{d}"
    return d


def _text_as_big_ints(d):
    if isinstance(d, dict):
        return {k: _text_as_big_ints(v) for k, v in d.items()}
    if isinstance(d, str) and d.startswith("int:"):
        return int(d[4:])
    return d


def save(out_dir: str, policy: str, step: int, *, config: dict, states: dict[str, Any],
         generators: dict[str, Any], checkpoints: list[Checkpoint], resumed_at: list[int]) -> None:
    """Atomic write of the resume file (temporary file, then rename): a kill mid-write leaves the
    previous one. ``states``: name -> a ``state_dict()`` (model, optimizer, scheduler, ema)."""
    from tasks.atomic import atomic_path
    doc = {"format": FORMAT, "policy": policy, "step": int(step), "config": _plain(config),
           "states": states, "random": random_state(generators),
           "checkpoints": [{"policy": c.policy, "step": int(c.step), "path": os.path.basename(c.path)}
                           for c in checkpoints],
           "resumed_at": [int(s) for s in resumed_at]}
    path = resume_path(out_dir, policy)
    began, before = _SEGMENTS.get(path, (None, 0.0))
    if began is not None:
        doc["elapsed_s"] = before + time.monotonic() - began
    with atomic_path(path, suffix=".pt") as tmp, open(tmp, "wb") as f:
        torch.save(doc, f)


def load(out_dir: str, policy: str, config: dict, added: dict | None = None) -> dict | None:
    """The resume file of ``policy`` in ``out_dir``, or None where there is none. A file of
    another configuration, or whose checkpoints are gone, raises CheckpointError. ``added``: the
    config class's ``ADDED_FIELDS``: a field the file does not hold, which the current config
    holds at that earlier value, is the same configuration (a field added to the code since)."""
    path = resume_path(out_dir, policy)
    if not os.path.isfile(path):
        _SEGMENTS[path] = (time.monotonic(), 0.0)       # a training from its first step
        return None
    try:
        doc = torch.load(path, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure to read means "not a usable resume file"
        raise CheckpointError(f"resume file {path!r} cannot be read ({type(e).__name__}); delete it to retrain") from None
    if doc.get("format") != FORMAT or doc.get("policy") != policy:
        raise CheckpointError(f"resume file {path!r} is not a {policy!r} resume file of this format")
    if not same_config(doc.get("config"), config, added or {}):
        raise CheckpointError(f"resume file {path!r} was written for another configuration; delete it to retrain")
    doc["checkpoints"] = [Checkpoint(c["policy"], c["step"], os.path.join(out_dir, c["path"]))
                          for c in doc["checkpoints"]]
    gone = [c.path for c in doc["checkpoints"] if not os.path.isfile(c.path)]
    if gone:
        raise CheckpointError(f"resume file {path!r} names checkpoint {gone[0]!r}, which is gone; delete it to retrain")
    _SEGMENTS[path] = (time.monotonic(), float(doc.get("elapsed_s") or 0.0))
    return doc


def restore(doc: dict, objects: dict[str, Any], generators: dict[str, Any],
            partial_models: bool = False) -> tuple[int, list[Checkpoint], list[int]]:
    """Loads a resume file's states into ``objects`` (name -> what has ``load_state_dict``;
    ``partial_models``: a model's state holds only its trainable part) and its random states into
    the generators; returns
    (the step to go on after, the checkpoints saved so far, the resume steps with this one)."""
    for name, obj in objects.items():
        if isinstance(obj, torch.nn.Module):
            obj.load_state_dict(doc["states"][name], strict=not partial_models)
        else:
            obj.load_state_dict(doc["states"][name])
    set_random_state(doc["random"], generators)
    return doc["step"], doc["checkpoints"], doc["resumed_at"] + [doc["step"]]


def stopped_step(out_dir: str, policy: str) -> int | None:
    """The step a stopped training of ``policy`` in ``out_dir`` will resume after (None: no file,
    or one that cannot be read)."""
    try:
        return int(torch.load(resume_path(out_dir, policy), weights_only=True)["step"])
    except Exception:  # noqa: BLE001 - absent or unreadable: nothing to resume
        return None


def elapsed(out_dir: str, policy: str) -> float:
    """The seconds the stopped training of ``policy`` in ``out_dir`` ran before it stopped, as its
    resume file counted them (0.0: no file, one that cannot be read, or one written before the
    files kept the count)."""
    try:
        return float(torch.load(resume_path(out_dir, policy), weights_only=True).get("elapsed_s") or 0.0)
    except Exception:  # noqa: BLE001 - absent or unreadable: nothing ran before
        return 0.0


def finish(out_dir: str, policy: str) -> None:
    """A finished training's resume file is removed (its last checkpoint is the result)."""
    try:
        os.remove(resume_path(out_dir, policy))
    except FileNotFoundError:
        pass


def trim_csv_log(path: str, step: int) -> bool:
    """Keep the header and the rows up to ``step`` of a training log (the rows a killed training
    wrote after its last resume point are written again). True where the file has a header."""
    if not os.path.isfile(path):
        return False
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:                     # killed before its header reached the disk
        return False
    keep = rows[:1] + [r for r in rows[1:] if r and int(float(r[0])) <= step]
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(keep)
    return True


def same_config(stored, config: dict, added: dict) -> bool:
    """Whether a resume file's ``stored`` config is ``config``, less fields added to the code since
    the file was written (``added``: field -> the value that reproduces the code before it)."""
    if not isinstance(stored, dict):
        return False
    now, added_plain = _plain(config), _plain(added)
    for k in set(now) - set(stored):
        if k in added_plain and now[k] == added_plain[k]:
            now.pop(k)
    return stored == now


def _plain(config: dict) -> dict:
    """The configuration as JSON would hold it (tuples as lists), for comparison."""
    import json
    return json.loads(json.dumps(config, sort_keys=True, default=str))
