"""VoxPoser: the value maps, the greedy planner, the scripted language-model programs, the
runner's registration and config, and one short episode per task in the real simulator."""
from __future__ import annotations

import numpy as np
import pytest

from methods.config import ConfigError
from methods.perception.voxel import bounds_for, point_to_voxel_index
from methods.runner import EpisodeResult, get_runner, known_methods
from methods.voxposer import VoxPoserConfig, VoxPoserRunner
from methods.voxposer.lmp import PROGRAMS, LMPError, SubGoal, make_lmp
from methods.voxposer.valuemap import ValueMaps, compose_value_maps, greedy_path, plan_waypoints

TASKS = ("open_drawer", "put_item_in_drawer", "open_jar", "hand_over_item")
Q = np.array([0.0, 0.0, 0.0, 1.0])


def _bounds():
    return bounds_for(1.0, centre=(0.0, 0.0, 0.5), x=1.0)   # 1 m cube, x/y in [-0.5, 0.5], z in [0, 1]


def _wall_maps(V=40):
    """A wall at x = 0 (|y| < 0.3, all z) between start (-0.3, 0, 0.5) and target (0.3, 0, 0.5)."""
    b = _bounds()
    ys, zs = np.meshgrid(np.linspace(-0.3, 0.3, 61), np.linspace(0.0, 1.0, 101), indexing="ij")
    wall = np.stack([np.zeros(ys.size), ys.ravel(), zs.ravel()], 1)
    target = np.array([0.3, 0.0, 0.5])
    maps = compose_value_maps(b, V, target, wall, start_rotation=Q, target_rotation=Q, start_open=True,
                              target_open=False, clear_radius=0.02, obstacle_dilation=0.02,
                              avoidance_dilation=0.04, avoidance_sigma=0.02)
    return b, V, maps, target, wall


def test_value_map_composition_puts_affordance_maximum_at_target():
    b, V, maps, target, wall = _wall_maps()
    ti = point_to_voxel_index(target, b, V)
    assert tuple(maps.target_index) == tuple(ti)
    assert maps.affordance[tuple(ti)] == maps.affordance.max() == 1.0
    wi = point_to_voxel_index(np.array([0.0, 0.0, 0.5]), b, V)
    assert maps.obstacle[tuple(wi)] and maps.avoidance[tuple(wi)] > 0.9
    assert not maps.obstacle[tuple(ti)] and maps.avoidance[tuple(ti)] < 0.05
    assert not maps.gripper_at(ti) and maps.gripper_at(point_to_voxel_index([-0.3, 0, 0.5], b, V))
    assert np.allclose(maps.rotation_at(ti), Q)


def test_planner_reaches_target_around_an_obstacle():
    b, V, maps, target, wall = _wall_maps()
    start = np.array([-0.3, 0.0, 0.5])
    path = greedy_path(maps, start)
    ti = point_to_voxel_index(target, b, V)
    assert tuple(path[-1]) == tuple(ti)
    assert not any(maps.obstacle[tuple(p)] for p in path)
    ys = np.array([maps.point(p)[1] for p in path])
    assert np.abs(ys).max() > 0.3          # it went around the wall's edge
    steps = np.abs(np.diff(np.array(path), axis=0)).max(1)
    assert (steps == 1).all()              # 26-neighbour steps
    wps, _ = plan_waypoints(maps, start, exact_target=target)
    assert np.allclose(wps[-1].position, target) and not wps[-1].gripper_open
    assert all(w.gripper_open for w in wps[:-1]) and 2 <= len(wps) <= 6


def test_planner_goes_straight_in_free_space():
    b = _bounds()
    maps = compose_value_maps(b, 20, [0.2, 0.1, 0.4], None, start_rotation=Q)
    assert isinstance(maps, ValueMaps) and not maps.obstacle.any()
    wps, path = plan_waypoints(maps, np.array([-0.2, -0.1, 0.6]), exact_target=[0.2, 0.1, 0.4])
    assert len(wps) <= 2 and np.allclose(wps[-1].position, [0.2, 0.1, 0.4])


class _FakeScene:
    """A perceived scene with fixed parts (the programs only call these)."""

    def front_normal(self):
        return np.array([-1.0, 0.0, 0.0])

    def handle(self, which="bottom"):
        return np.array([0.05, 0.0, 0.15 if which == "bottom" else 0.39])

    def top_centre(self):
        return np.array([0.2, 0.0, 0.45])

    def handle_standoff(self):
        return 0.04

    def object_centre(self, q, body=None):
        return np.array([0.0, 0.1, 0.05])

    def object_top(self, q, body=None):
        return 0.1

    def object_yaw(self, q, body=None):
        return 0.3

    def cabinet_extent(self):
        return {"face_u": -0.1, "w_lo": -0.18, "w_hi": 0.18, "z_top": 0.47, "u_back": -0.4}

    def drawer_height(self):
        return 0.12

    def _world(self, u, w, z):
        return np.array([-u, -w, z])


@pytest.mark.parametrize("task", TASKS)
def test_scripted_lmp_yields_subgoals_for_both_arms(task):
    lmp = make_lmp("scripted")
    for acting in ("left", "right"):
        phases = lmp.program(task, acting, _FakeScene())
        goals = [g for ph in phases for g in ph]
        assert goals and all(isinstance(g, SubGoal) and g.instruction for g in goals)
        assert {g.arm for g in goals} == {"left", "right"}
        assert all(len({g.arm for g in ph}) == len(ph) for ph in phases)   # one sub-goal per arm per phase
        assert any(g.plan for g in goals)                                   # some go through the value maps
        assert any(g.gripper_open is False for g in goals if g.arm == acting)   # the acting arm grasps
    assert lmp.source.startswith("scripted:") and set(PROGRAMS) == set(TASKS)


def test_registry_config_and_tags():
    assert "voxposer" in known_methods()
    cls = get_runner("voxposer")
    assert cls is VoxPoserRunner and cls.policies == () and not cls.trains()
    from harness.sweep.spec import method_status
    assert method_status("voxposer")[0] == "available"
    for p in ("smoke", "cpu", "paper"):
        assert VoxPoserConfig.from_profile(p).profile == p
    assert VoxPoserConfig.from_profile("paper").map_size == 100
    tags = VoxPoserRunner(profile="cpu").tags()
    assert tags["detector"] == "sim_mask" and tags["lmp"] == "scripted" and tags["lmp_source"].startswith("scripted:")
    with pytest.raises(ConfigError, match="map_size"):
        VoxPoserConfig.from_profile("smoke", map_size=2)
    with pytest.raises(ConfigError, match="lmp"):
        VoxPoserRunner({"lmp": "gpt-4"})
    assert cls().train([], "unused") == {}


def test_lmp_path_without_backend_is_a_clear_error(tmp_path):
    with pytest.raises(LMPError, match="lmp_path: no language model directory at"):
        VoxPoserRunner({"lmp_path": str(tmp_path / "missing")})
    with pytest.raises(LMPError, match="no backend runs a model"):
        make_lmp("scripted", path=str(tmp_path))
    assert issubclass(LMPError, ConfigError)


@pytest.mark.integration
@pytest.mark.parametrize("task", TASKS)
def test_smoke_episode_completes(task):
    from tasks.env import BimanualEnv
    runner = VoxPoserRunner(profile="smoke")
    env = BimanualEnv(task, image_size=runner.config.image_size)
    try:
        r = runner.run_episode(env, 8_800_000, acting_arm="left")
        assert isinstance(r, EpisodeResult) and r.steps > 0
        assert runner.acting == "left"        # the role rule on the detection agrees with the layout
        subgoals = [t for t in runner.trace if t["event"] == "subgoal"]
        assert subgoals and any(t["path_voxels"] > 1 for t in subgoals)
        assert env.max_keyframes == runner.config.max_keyframes
    finally:
        env.close()


def test_report_shows_the_single_run_in_both_demo_columns(tmp_path):
    """The smoke sweep runs VoxPoser's 10-demo cell only; Table 1 shows it under 10 and 100
    (VoxPoser's runner says it does not train)."""
    import pandas as pd

    from reports.build import build_report
    from reports.results import REPORT_SCHEMA_VERSION, load_results
    rows = [dict(schema_version=REPORT_SCHEMA_VERSION, table="sim-results", method=m, task="open_drawer",
                 demos=10, variant="", seed=0, success=s, detector="sim_mask", n_seeds_asked=1, split="test",
                 trains=get_runner(m).trains())        # the store writes Runner.trains() with every row
            for m, s in (("voxposer", 80.0), ("voxact_b", 40.0))]
    (tmp_path / "run" / "results").mkdir(parents=True)
    pd.DataFrame(rows).to_parquet(tmp_path / "run" / "results" / "results.parquet")
    df = load_results(tmp_path / "run")
    vp = df[df["method"] == "voxposer"]
    assert sorted(vp["demos"]) == [10, 100] and set(vp["success"]) == {80.0}
    assert sorted(df[df["method"] == "voxact_b"]["demos"]) == [10]      # trained methods: untouched
    build_report(df, tmp_path / "out", compile_latex=False, labels={"voxposer": "VoxPoser"})
    tex = (tmp_path / "out" / "sim-results.tex").read_text()
    line = next(ln for ln in tex.splitlines() if ln.strip().startswith("VoxPoser"))
    assert line.count("80.0") == 2
