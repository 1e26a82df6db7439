"""The configuration every registered method builds, at every profile, to tell whether a change of
the config code (``methods/config.py`` and the methods' config classes) altered what the harness
hashes into stage ids: a config's ``to_dict()`` and its ``identity`` (``MethodConfig.identity``).

An int that became a float, a tuple that became a list or a field that appeared would move stage
ids (or the records' configs) and orphan committed results, so the store keeps each value's exact
Python type: ``{"tuple": [...]}`` for a tuple, ``{"dict": {...}}`` for a dict, JSON's own
numbers, strings, booleans, null and lists for the rest.

Cases, for each method of ``methods.runner.known_methods()`` defined under ``methods/`` (not one a
test or a docs example registered in the same process) and each profile:
``runner`` (``Runner(profile=p).config``, with the runner's preset), ``resolved`` (the config a
sweep cell hashes, ``harness.sweep.resolve.resolve_config``, with a seed and a variation's cameras) and,
for some methods, ``overrides`` (options given as a sweep file or a study would give them: ints
for float fields, lists for tuple fields, a dict in another key order). ``tests/data/method_configs.json``
holds them.

    python -m tests.method_configs          # compare, as tests/test_method_configs.py does
    python -m tests.method_configs --write  # store what the code builds now (only where a change
                                            # of the configs is meant, with the versions it needs)
"""
from __future__ import annotations

import json
import os
import sys
from typing import Any

HERE = os.path.dirname(os.path.abspath(__file__))
STORE = os.path.join(HERE, "data", "method_configs.json")
PROFILES = ("smoke", "cpu", "paper")
#: options as sweep files and studies give them, per method (each the int or list form of a value
#: the config holds as a float or a tuple, or a value it normalises)
OVERRIDES: dict[str, dict[str, Any]] = {
    "act": {"lr": 1, "kl_weight": 10, "lr_backbone": 1, "cameras": ("front",), "execute_steps": 5, "crop_ratio": 1},
    "diffusion_policy": {"lr": 1, "betas": [1, 0.95], "cameras": ("front", "left_wrist"), "execute_steps": 4,
                         "ema_power": 1},
    "voxact_b": {"alpha": 1, "aug_yaw_deg": 10, "aug_translation": 0, "cameras": ["front"],
                 "keyframe_buffers": {"right": 4, "left": 12}, "detector_config": {"centroid": "bbox"}},
    "voxposer": {"map_centre": [0, 0, 1], "map_extent": 2, "cameras": ["front", "right_wrist"]},
    "expert": {"skip": "acting"},
    "noop": {"steps": 3},
}
VARIATION = {"cameras": ["front", "left_wrist"]}


def encode(v: Any) -> Any:
    """``v`` as JSON that keeps its Python type (see the module doc)."""
    if isinstance(v, tuple):
        return {"tuple": [encode(x) for x in v]}
    if isinstance(v, list):
        return [encode(x) for x in v]
    if isinstance(v, dict):
        return {"dict": {str(k): encode(x) for k, x in v.items()}}
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise TypeError(f"a config value of type {type(v).__name__}: {v!r}")


def _entry(cls, config: dict) -> dict:
    return {"class": cls.config_cls.__name__, "to_dict": encode(config), "identity": encode(cls.config_cls.identity(config))}


def snapshot() -> dict:
    """case -> {"class", "to_dict", "identity"}, cases named ``method/profile/kind``."""
    from harness.sweep.resolve import resolve_config
    from methods.runner import get_runner, known_methods
    out = {}
    for name in known_methods():
        cls = get_runner(name)
        if not cls.__module__.startswith("methods."):   # a runner a test or a docs example registered
            continue
        for p in PROFILES:
            out[f"{name}/{p}/runner"] = _entry(cls, cls(profile=p).config.to_dict())
            config = resolve_config(cls, p, {}, 1, VARIATION, None)[0]
            out[f"{name}/{p}/resolved"] = _entry(cls, config)
            if name in OVERRIDES:
                out[f"{name}/{p}/overrides"] = _entry(cls, cls(dict(OVERRIDES[name]), profile=p).config.to_dict())
    return out


def differences(stored: dict, now: dict) -> list[str]:
    """The cases whose class, dict or identity differ in a key, a value or a value's type, or that
    one side lacks. The order of a dict's keys is not compared: stage ids hash the configs with
    sorted keys, and nothing else reads the order (reports sort them, records and checkpoints are
    read by key); a config class's fields come in its base classes' order first."""
    return [k for k in sorted(set(stored) | set(now))
            if json.dumps(stored.get(k), sort_keys=True) != json.dumps(now.get(k), sort_keys=True)]


def load() -> dict:
    with open(STORE) as f:
        return json.load(f)


def main(argv: list[str]) -> int:
    now = snapshot()
    if "--write" in argv:
        with open(STORE, "w") as f:     # one case a line
            f.write("{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(v)}" for k, v in now.items()) + "\n}\n")
        print(f"wrote {os.path.relpath(STORE)} ({len(now)} cases)")
        return 0
    diffs = differences(load(), now)
    for k in diffs:
        print(f"differs: {k}")
    print(f"{len(now)} cases, {len(diffs)} differ")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
