"""A runner's resolved config for a cell: what the plan and the spec check build runners with."""
from __future__ import annotations


def resolve_config(cls, profile: str, options: dict, seed: int, variation: dict, image_size: int | None):
    """The runner's resolved config for a cell -> (config dict, policies, tags, image size).

    The harness fills the fields a cell decides when the config has them and the options do not
    set them: ``seed``, ``cameras`` (the variation's), ``image_size`` (evaluation.image_size);
    ``alpha: auto`` becomes ``auto_alpha: true`` for configs with that field. Raises ConfigError."""
    from dataclasses import fields
    names = {f.name for f in fields(cls.config_cls)}
    kw = dict(options)
    if kw.get("alpha") == "predefined":
        kw["alpha"] = None
    if kw.get("alpha") == "auto" and "auto_alpha" in names:
        kw["alpha"] = None
        kw["auto_alpha"] = True
    kw.setdefault("seed", seed)
    if "cameras" in names:
        kw.setdefault("cameras", tuple(variation["cameras"]))
    runner = cls(kw, profile=profile)
    config = runner.config.to_dict()
    size = config.get("image_size") or image_size or 128
    tags = runner.tags()
    return config, tuple(runner.policies), dict(tags), int(size)
