"""Sweep specs: errors name their YAML path (exit 2, one line); profiles and overrides; the plan;
every sweep file in sweeps/ validates and plans at every profile."""
from __future__ import annotations

import glob
import json
import os
import subprocess
import sys

import pytest
import yaml

from harness.cli.errors import InputError
from harness.sweep.plan import build_plan
from harness.sweep.load import load_spec

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BASE = {
    "name": "t",
    "grid": {"tasks": ["open_drawer"], "methods": [{"name": "expert"}, {"name": "noop"}], "demos": [10],
             "seeds": [0, 1]},
    "evaluation": {"val_episodes": 2, "test_episodes": 2, "image_size": 16},
}


def write(tmp_path, doc, name="s.yaml") -> str:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return str(p)


def err(tmp_path, doc, *overrides, profile=None) -> str:
    with pytest.raises(InputError) as e:
        load_spec(write(tmp_path, doc), profile, list(overrides))
    return str(e.value)


def with_(path: str, value):
    import copy
    d = copy.deepcopy(BASE)
    cur = d
    parts = path.split(".")
    for p in parts[:-1]:
        cur = cur[int(p)] if isinstance(cur, list) else cur[p]
    last = parts[-1]
    if isinstance(cur, list):
        cur[int(last)] = value
    else:
        cur[last] = value
    return d


@pytest.mark.parametrize("path, value, expect", [
    ("grid.methods.1.name", "vox_act", "grid.methods[1].name: unknown method 'vox_act'; known: "),
    ("grid.tasks.0", "open_drawr", "grid.tasks[0]: unknown task 'open_drawr'; known: open_jar"),
    ("grid.demos", [10, "many"], "grid.demos[1]: "),
    ("grid.seeds", "zero", "grid.seeds: "),
    ("evaluation.test_episodes", 0, "evaluation.test_episodes: "),
    ("evaluation.tset_episodes", 3, "evaluation.tset_episodes: unknown key 'tset_episodes'; known: val_episodes"),
    ("grid.methods.0.options", {"skip": "stabilizing", "colour": 1}, "grid.methods[0].options.colour: unknown option"),
    ("grid.variations", [{"cameras": ["top"]}], "grid.variations[0].cameras[0]: unknown camera 'top'"),
    ("grid.variations", [{"appearance": "purple"}], "grid.variations[0].appearance: 'purple' is not an appearance"),
    ("exclude", [{"method": "act2"}], "exclude[0].method: 'act2' is not a method of this grid"),
    ("table", "table-9", "table: unknown table 'table-9'"),
    ("resources", {"train": {"gpus": -1}}, "resources.train.gpus: "),
    ("grid.methods.0.selection", "smart", "grid.methods[0].selection: "),
    ("evaluation.shard_episodes", -1, "evaluation.shard_episodes: Input should be greater than or equal to 0"),
    ("evaluation.shard_episodes", True, "evaluation.shard_episodes: Input should be a valid integer"),
    ("evaluation.shard_episodes", "5", "evaluation.shard_episodes: Input should be a valid integer"),
    ("evaluation.video_every", 0, "evaluation.video_every: Input should be greater than or equal to 1"),
    ("sim", "mujoco", "sim: unknown simulator 'mujoco'; known: pybullet, sapien"),
    ("grid.sims", ["pybullet", "gazebo"], "grid.sims[1]: unknown simulator 'gazebo'"),
    ("grid.variations", [{"test_sim": "isaac"}], "grid.variations[0].test_sim: unknown simulator 'isaac'"),
])
def test_errors_name_the_yaml_path(tmp_path, path, value, expect):
    msg = err(tmp_path, with_(path, value))
    assert msg.startswith(expect), msg
    assert "\n" not in msg


def test_the_checks_of_a_whole_spec_name_the_path_they_concern(tmp_path):
    """The validators that look past one value (a method's options as its config, its sweep axes,
    its selection, its tuned options, the exclusions) still name the YAML path of what is wrong."""
    two = {"name": "tests.harness_helpers:ToyTwoPolicyRunner", "label": "toy2"}
    cases = [
        ({"grid.methods": [{**two, "sweep": {"steps": [2, "many"]}}]}, "grid.methods[0].sweep.steps: expected an integer"),
        ({"grid.methods": [{**two, "sweep": {"steps": []}}]}, "grid.methods[0].sweep.steps: at least one value"),
        ({"grid.methods": [{**two, "options": {"steps": 2}, "sweep": {"steps": [3]}}]},
         "grid.methods[0].sweep.steps: also set in options; pick one"),
        ({"grid.methods": [{**two, "selection": "best"}]}, "grid.methods[0].selection: 'best' is for single-policy"),
        ({"grid.methods": [two], "evaluation.val_episodes": 0},
         "evaluation.val_episodes: checkpoint selection 'auto' needs validation episodes"),
        ({"grid.methods": [{"name": "expert", "options_from": str(tmp_path / "none.yaml")}]},
         "grid.methods[0].options_from: no such file"),
        ({"grid.variations": [{"name": "a"}, {"name": "a"}]}, "grid.variations[1].name: variation 'a' is listed twice"),
        ({"grid.demos": [10, 10]}, "grid.demos: repeated values [10, 10]"),
        ({"grid.methods": [{"name": "expert", "demos": [5, -1]}]}, "grid.methods[0].demos[1]: demo counts are positive"),
        ({"grid.tasks": [["open_drawer", "open_drawr"]]}, "grid.tasks[0][1]: unknown task 'open_drawr'"),
        ({"exclude": [{"variation": "b"}]}, "exclude[0].variation: 'b' is not a variation of this grid"),
        ({"name": "a b"}, "name: 'a b' may hold only letters"),
    ]
    for change, expect in cases:
        doc = json.loads(json.dumps(BASE))
        for path, value in change.items():
            head, _, last = path.rpartition(".")
            (doc[head] if head else doc)[last] = value
        msg = err(tmp_path, doc)
        assert msg.startswith(expect), (change, msg)
        assert "\n" not in msg


def test_missing_and_wrong_top_level(tmp_path):
    assert err(tmp_path, {"name": "x"}).startswith("grid: required key is missing")
    assert "unknown key 'gird'" in err(tmp_path, {**BASE, "gird": {}})
    p = tmp_path / "bad.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_spec(str(p))


def test_profile_and_command_line_overrides(tmp_path):
    doc = {**BASE, "profiles": {"smoke": {"grid": {"seeds": [7]}, "evaluation.test_episodes": 3},
                                "paper": {"evaluation": {"test_episodes": 25}}}}
    s = load_spec(write(tmp_path, doc))
    assert s.profile == "smoke" and s.grid.seeds == [7] and s.evaluation.test_episodes == 3
    s = load_spec(write(tmp_path, doc), "paper", ["grid.seeds=[0,1,2]", "grid.methods.1.options.steps=5"])
    assert s.evaluation.test_episodes == 25 and s.grid.seeds == [0, 1, 2] and s.grid.methods[1].options == {"steps": 5}
    # an error inside a profile's override says where it came from
    bad = {**BASE, "profiles": {"cpu": {"evaluation": {"test_episodes": -4}}}}
    assert err(tmp_path, bad, profile="cpu").startswith("profiles.cpu.evaluation.test_episodes: ")
    assert err(tmp_path, BASE, "grid.methods.0.name=vox_act").startswith("command line: grid.methods[0].name: unknown")
    assert "expected key=value" in err(tmp_path, BASE, "grid.seeds")
    assert "has no item '5'" in err(tmp_path, BASE, "grid.methods.5.name=noop")
    assert err(tmp_path, {**BASE, "profiles": {"laptop": {}}}).startswith("profiles.laptop: unknown profile")


def test_plan_cells_exclusions_shared_demos_and_skips(tmp_path):
    methods = [{"name": "expert"}, {"name": "noop", "demos": [10]}]
    doc = {**BASE, "grid": {**BASE["grid"], "tasks": ["open_drawer", "open_jar"], "methods": methods,
                            "demos": [10, 100]},
           "exclude": [{"method": "noop", "task": "open_jar"}]}
    plan = build_plan(load_spec(write(tmp_path, doc)))
    ids = [c.id for c in plan.cells]
    assert "expert/open_jar/d100/s0" in ids and "noop/open_drawer/d10/s0" in ids
    # a method that trains nothing is one evaluation, not one per training seed (the seed changes nothing)
    assert not any(i.endswith("/s1") for i in ids)
    assert {c.n_seeds_asked for c in plan.cells} == {1}
    assert not any(i.startswith("noop/open_jar") for i in ids) and not any(i.startswith("noop/open_drawer/d100") for i in ids)
    by = {c.id: c for c in plan.cells}
    # a method that does not train runs the same evaluation at 10 and 100 demos: shared, run once
    assert by["expert/open_jar/d10/s0"].test_stages == by["expert/open_jar/d100/s0"].test_stages
    # where its first seed is excluded, it runs at the next one
    later = build_plan(load_spec(write(tmp_path, {**doc, "exclude": [{"method": "expert", "seed": 0}]}, "later.yaml")))
    assert {c.seed for c in later.cells if c.method == "expert"} == {1}
    # an override that narrows grid.methods leaves the spec's exclusions of the others harmless
    narrow = load_spec(write(tmp_path, doc, "narrow.yaml"), overrides=["grid.methods=[{name: expert}]"])
    assert {c.method for c in build_plan(narrow).cells} == {"expert"}
    # the same inputs -> the same stage ids (content addressing)
    again = build_plan(load_spec(write(tmp_path, doc)))
    assert [c.stage_ids() for c in again.cells] == [c.stage_ids() for c in plan.cells]


def test_alpha_axis_and_two_policy_datasets_are_shared(tmp_path):
    doc = {**BASE, "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0, 1],
                            "methods": [{"name": "tests.harness_helpers:ToyTwoPolicyRunner", "label": "toy2",
                                         "sweep": {"steps": [2, 3]}}]}}
    plan = build_plan(load_spec(write(tmp_path, doc)))
    assert [c.variant for c in plan.cells] == ["steps=2", "steps=2", "steps=3", "steps=3"]
    stages = plan.stages()
    demos = [s for s, v in stages.items() if v["kind"] == "demos"]
    assert len(demos) == 1 and len(stages[demos[0]]["cells"]) == 4      # one dataset for all four cells
    assert sum(v["kind"] == "train" for v in stages.values()) == 8       # two policies per cell
    from harness.sweep.plan import variant_name
    from harness.sweep.spec import Variation
    assert variant_name(Variation(), {"alpha": "auto"}) == "auto_alpha"
    assert variant_name(Variation(), {"alpha": 0.3}) == "alpha=0.3"
    assert variant_name(Variation(name="fas"), {}) == "fas"


def test_simulator_axis_and_cross_simulator_cells_share_training(tmp_path):
    """grid.sims multiplies the cells (demos per simulator, the simulator in the demo key and the
    cell id); a variation with test_sim shares demos, training and selection with the cell that
    tests where it trains, and only its test stage differs."""
    toy = {"name": "tests.harness_helpers:ToyTwoPolicyRunner", "label": "toy2"}
    doc = {**BASE, "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0], "methods": [toy],
                            "sims": ["pybullet", "sapien"]}}
    plan = build_plan(load_spec(write(tmp_path, doc)))
    assert [c.id for c in plan.cells] == ["toy2/open_drawer/d1/s0", "toy2/open_drawer/d1/s0/sim=sapien"]
    a, b = plan.cells
    assert a.demo_stages[0].spec["sim"] == "pybullet" and b.demo_stages[0].spec["sim"] == "sapien"
    assert a.demo_stages[0].id != b.demo_stages[0].id
    assert {s.id for s in a.train_stages}.isdisjoint(s.id for s in b.train_stages)
    doc["grid"] = {**doc["grid"], "sims": None,
                   "variations": [{"name": "same"}, {"name": "cross", "test_sim": "sapien"}]}
    same, cross = build_plan(load_spec(write(tmp_path, doc))).cells
    assert cross.variation["sim"] == "pybullet" and cross.variation["test_sim"] == "sapien"
    assert [s.id for s in same.demo_stages] == [s.id for s in cross.demo_stages]
    assert [s.id for s in same.train_stages] == [s.id for s in cross.train_stages]
    assert same.select_stage.id == cross.select_stage.id
    assert same.test_stages[0].id != cross.test_stages[0].id


def harness(*args, cwd=ROOT):
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run([sys.executable, "-m", "harness", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.integration
def test_cli_bad_spec_is_one_line_exit_2(tmp_path):
    r = harness("sweep", write(tmp_path, with_("grid.methods.1.name", "vox_act")), "--dry-run")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("error: grid.methods[1].name: unknown method 'vox_act'"), r.stderr
    assert not os.path.exists(tmp_path / "runs")
    r = harness("sweep", write(tmp_path, BASE), "evaluation.shard_episodes=-2", "--dry-run")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert r.returncode == 2 and lines == ["error: command line: evaluation.shard_episodes: Input should be greater "
                                           "than or equal to 0, got -2"], r.stderr


@pytest.mark.integration
def test_shards_slice_the_episodes_and_leave_evaluation_ids_alone(tmp_path):
    from harness.sweep.plan import shard_slices
    assert shard_slices(25, 5) == [(0, 5), (5, 10), (10, 15), (15, 20), (20, 25)]
    assert shard_slices(6, 5) == [(0, 3), (3, 6)]                  # near-equal, not 5 + 1
    assert shard_slices(7, 2) == [(0, 2), (2, 4), (4, 6), (6, 7)]
    assert shard_slices(4, 4) == shard_slices(4, 0) == [(0, 4)] and shard_slices(0, 5) == [(0, 0)]
    doc = {**BASE, "evaluation": {"val_episodes": 0, "test_episodes": 6, "image_size": 16}}
    default = build_plan(load_spec(write(tmp_path, doc)))         # default: at most 5 episodes a stage
    one = build_plan(load_spec(write(tmp_path, doc), None, ["evaluation.shard_episodes=0"]))
    three = build_plan(load_spec(write(tmp_path, doc), None, ["evaluation.shard_episodes=2"]))
    for a, b, c in zip(default.cells, one.cells, three.cells):
        assert a.key == b.key == c.key and [t.id for t in a.test_stages] == [t.id for t in b.test_stages] == \
            [t.id for t in c.test_stages]                       # the merged record is the evaluation's own
        assert [[s.episodes for s in t.shards] for t in a.test_stages] == [[(0, 3), (3, 6)]]
        assert [t.shards for t in b.test_stages] == [()] and b.stage_ids() == [b.test_stages[0].id]
        t = c.test_stages[0]
        assert [s.id for s in t.shards] == [f"shard-{t.id}-{i}-{i + 2}" for i in (0, 2, 4)]
        assert c.stage_ids() == [s.id for s in t.shards] + [t.id]
    kinds = {k: v["kind"] for k, v in three.stages().items()}
    assert list(kinds.values()).count("shard") == 3 * len(three.cells) and list(kinds.values()).count("test") == 2
    # --dry-run counts them, and says how evaluations are sharded
    r = harness("sweep", write(tmp_path, {**doc, "output": str(tmp_path / "run")}), "evaluation.shard_episodes=2",
                "--dry-run")
    assert r.returncode == 0, r.stderr
    assert "shard 0/6 done, test 0/2 done" in r.stdout, r.stdout
    assert "each test evaluation (6 episodes) runs as 3 shards, merged into one record" in r.stdout, r.stdout
    r = harness("sweep", write(tmp_path, {**doc, "output": str(tmp_path / "run")}), "--dry-run", "--json")
    d = json.loads(r.stdout)
    assert d["counts"]["stages"] == {"shard": {"total": 4, "done": 0, "failed": 0},
                                     "test": {"total": 2, "done": 0, "failed": 0}}


def test_every_sweep_file_plans_at_every_profile():
    files = sorted(f for f in glob.glob(os.path.join(ROOT, "sweeps", "*.yaml"))
                   if not os.path.basename(f).startswith("tune_"))    # tune files: tests/test_tune.py
    assert {os.path.basename(f) for f in files} >= {"table1.yaml", "ablations.yaml", "multitask.yaml",
                                                    "act_dp_ablation.yaml", "alpha.yaml", "appearance.yaml",
                                                    "single_camera.yaml"}
    for f in files:
        for prof in ("smoke", "cpu", "paper"):
            plan = build_plan(load_spec(f, prof))
            assert plan.cells, (f, prof)
    t1 = build_plan(load_spec(os.path.join(ROOT, "sweeps", "table1.yaml"), "paper"))
    paper = [c for c in t1.cells if c.label in ("diffusion_policy", "act", "voxposer", "bimanual_peracts", "voxact_b")]
    # PerActs has no 100-demo column; VoxPoser trains nothing and acts deterministically: one seed
    assert len(paper) == 3 * 4 * 5 * 2 + 4 * 5 + 4 * 2
    assert not any(c.label == "bimanual_peracts" and c.demos == 100 for c in paper)
    voxposer = [c for c in paper if c.label == "voxposer"]
    assert {c.seed for c in voxposer} == {0} and {c.n_seeds_asked for c in voxposer} == {1}
    assert {c.n_seeds_asked for c in paper if c.label != "voxposer"} == {5}
    # its 10- and 100-demo cells are one evaluation: the same test stage
    assert len({t.id for c in voxposer for t in c.test_stages}) == 4


@pytest.mark.integration
def test_dry_run_json_is_one_object(tmp_path):
    r = harness("sweep", write(tmp_path, {**BASE, "output": str(tmp_path / "run")}), "--dry-run", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["counts"]["cells"] == 2 and all(c["status"] == "queued" for c in d["cells"])   # expert, noop: one seed
    assert {s["kind"] for c in d["cells"] for s in c["stages"]} == {"test"}


def test_a_test_time_detector_evaluates_the_same_trainings(tmp_path):
    """VoxAct-B with ``test_detector`` (e.g. learned, beside sim_mask): the same demo and training
    stages, new selection and test stages; without it the ids are those of before the field."""
    from methods.perception.learned import SegNet, TrainSpec, save_detector
    save_detector(tmp_path / "det", SegNet(1, 8), TrainSpec(task="open_drawer", width=8), ["cabinet"],
                  {"images": 3, "frames": 1, "episodes": 1, "final_loss": 1.0})     # untrained: ids only
    methods = [{"name": "voxact_b"},
               {"name": "voxact_b", "label": "voxact_b_learned",
                "options": {"test_detector": "learned", "test_detector_config": {"learned_path": str(tmp_path / "det")}}}]
    doc = {**BASE, "grid": {**BASE["grid"], "methods": methods, "seeds": [0]}}
    by = {c.label: c for c in build_plan(load_spec(write(tmp_path, doc))).cells}
    plain, learned = by["voxact_b"], by["voxact_b_learned"]
    assert [s.id for s in plain.demo_stages] == [s.id for s in learned.demo_stages]
    assert [s.id for s in plain.train_stages] == [s.id for s in learned.train_stages]
    assert plain.select_stage.id != learned.select_stage.id
    assert [s.id for s in plain.test_stages] != [s.id for s in learned.test_stages]
    assert "test_detector" not in plain.config_identity and plain.config_training_identity == plain.config_identity
    assert learned.config_identity["test_detector"] == "learned"
    assert "test_detector" not in learned.config_training_identity
