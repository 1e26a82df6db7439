"""Method configurations: what every registered method builds at every profile is what the store
holds (tests/method_configs.py), to the Python type of each value, since the configs are hashed
into stage ids and kept in records and checkpoints; and a bad option is one line naming its field."""
from __future__ import annotations

import pytest


def test_every_method_builds_the_configs_the_store_holds():
    """Each method's config at each profile (its runner's, a sweep cell's resolved one, and with
    options in the forms sweep files give them) has the stored keys with the stored values and
    types, and the stored identity. Where a change of the configs is meant, the
    runners' versions move and ``python -m tests.method_configs --write`` stores the new ones."""
    from tests.method_configs import differences, load, snapshot
    stored, now = load(), snapshot()
    diffs = differences(stored, now)
    assert not diffs, f"configs differ from tests/data/method_configs.json: {', '.join(diffs)}"


def _error(method: str, options: dict) -> str:
    from methods.config import ConfigError
    from methods.runner import get_runner
    try:
        get_runner(method)(options, profile="smoke")
    except ConfigError as e:
        return str(e)
    raise AssertionError(f"{method} took {options}")


@pytest.mark.parametrize("method, options, message", [
    ("act", {"steps": "10"}, "steps: expected an integer, got '10'"),
    ("act", {"steps": 1.5}, "steps: expected an integer, got 1.5"),
    ("act", {"steps": True}, "steps: expected an integer, got True"),
    ("act", {"steps": 0}, "steps: must be positive, got 0"),
    ("act", {"lr": "1e-4"}, "lr: expected a number, got '1e-4'"),    # YAML reads 1e-4 as a string
    ("act", {"lr": True}, "lr: expected a number, got True"),
    ("act", {"lr_backbone": "x"}, "lr_backbone: expected a number, got 'x'"),
    ("act", {"augment": 1}, "augment: expected true/false, got 1"),
    ("act", {"cameras": "front"}, "cameras: expected a list, got 'front'"),
    ("act", {"cameras": ["front", 2]}, "cameras: item 1: expected a string, got 2"),
    ("act", {"backbone_norm": "layer"}, "backbone_norm: unknown 'layer'; known: group, batch"),
    ("act", {"crop_ratio": 0}, "crop_ratio: must be in (0, 1], got 0"),
    ("act", {"execute_steps": 11}, "execute_steps: must be in 1..chunk_size (10), got 11"),
    ("act", {"hidden_dim": 30, "nheads": 4}, "hidden_dim: 30 must be even and divisible by nheads (4)"),
    ("act", {"chunk_sise": 3}, "chunk_sise: unknown option for ACTConfig; known: augment, "),
    ("diffusion_policy", {"execute_steps": 40}, "execute_steps: must be in 1..horizon (16), got 40"),
    ("diffusion_policy", {"crop_ratio": 1.5}, "crop_ratio: must be in (0, 1], got 1.5"),
    ("diffusion_policy", {"horizon": 10}, "horizon: the U-Net with 3 levels needs a multiple of 4, got 10"),
    ("diffusion_policy", {"backbone": "mlp"}, "backbone: unknown 'mlp'; known: cnn, transformer"),
    ("diffusion_policy", {"inference_diffusion_steps": 200}, "inference_diffusion_steps: 200 exceeds"),
    ("diffusion_policy", {"betas": [0.9, "x"]}, "betas: item 1: expected a number, got 'x'"),
    ("diffusion_policy_transformer", {"n_emb": 30, "n_head": 4}, "n_emb: 30 must be divisible by n_head (4)"),
    ("voxact_b", {"voxel_size": 51}, "voxel_size: 51 is not a multiple of patch 5"),
    ("voxact_b", {"optimizer": "sgd"}, "optimizer: unknown 'sgd'; known: lamb, adam"),
    ("voxact_b", {"crop": "no"}, "crop: expected true/false, got 'no'"),
    ("voxact_b", {"alpha": "x"}, "alpha: expected a number, got 'x'"),
    ("voxact_b", {"keyframe_buffers": {"left": 1}}, "keyframe_buffers: a positive integer for each of left and right"),
    ("voxact_b", {"keyframe_buffers": {"left": 1, "right": True}}, "keyframe_buffers: a positive integer"),
    ("bimanual_peracts", {"detector_config": 3}, "detector_config: expected a mapping, got 3"),
    ("voxposer", {"map_size": 2}, "map_size: at least 8 voxels per side, got 2"),
    ("voxposer", {"map_centre": [1, 2]}, "map_centre: three numbers, got (1.0, 2.0)"),
    ("voxposer", {"lmp": "gpt"}, "lmp: unknown 'gpt'; known: scripted"),
    ("expert", {"skip": 3}, "skip: expected a string, got 3"),
    ("noop", {"steps": "x"}, "steps: expected an integer, got 'x'"),
])
def test_a_bad_option_is_one_line_that_names_its_field(method, options, message):
    """Pydantic checks the types (strictly: no "3" for an int, no 1 for true), the validators the
    ranges and the fields' consistency; each error is one ConfigError line beginning with the field
    (the harness prints it as ``error: ...``, and the spec check reads the field from it)."""
    got = _error(method, options)
    assert got.startswith(message) and "\n" not in got, got


def test_replace_and_create_validate():
    from methods.act.config import ACTConfig
    from methods.config import ConfigError
    cfg = ACTConfig.from_profile("cpu")
    assert cfg.replace(temporal_agg=True).temporal_agg is True and cfg.temporal_agg is False
    with pytest.raises(ConfigError, match="^temporal_agg: expected true/false, got 'yes'$"):
        cfg.replace(temporal_agg="yes")
    with pytest.raises(ConfigError, match="^temporal_aggr: unknown option for ACTConfig"):
        cfg.replace(temporal_aggr=True)
    # create: exactly the values given, the fields' defaults (not a profile's) for the rest
    made = ACTConfig.create(profile="paper", steps=7)
    assert made.steps == 7 and made.hidden_dim == ACTConfig().hidden_dim != ACTConfig.from_profile("paper").hidden_dim


def test_a_config_the_standard_dataclass_decorator_made_is_refused():
    """A subclass decorated with ``dataclasses.dataclass`` would skip pydantic's validation: it is
    refused when built, naming the decorator to use."""
    import dataclasses

    from methods.config import MethodConfig

    @dataclasses.dataclass
    class Plain(MethodConfig):
        steps: int = 3

    with pytest.raises(TypeError, match="Plain: a method config is a pydantic dataclass; decorate it with pydantic"):
        Plain.from_profile("smoke", steps="x")
