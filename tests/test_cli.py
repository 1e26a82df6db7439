"""The harness CLI: subcommands, one-line errors with exit code 2, the eval JSON contract."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration      # every test runs `python -m harness` in a subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def harness(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run([sys.executable, "-m", "harness", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)


def test_help_lists_subcommands():
    r = harness("--help")
    assert r.returncode == 0
    for sub in ("demos", "eval", "bench", "report"):
        assert sub in r.stdout
    for sub in ("demos", "eval", "bench"):
        h = harness(sub, "--help")
        assert h.returncode == 0 and "usage" in h.stdout


@pytest.mark.parametrize("args, needle", [
    (("eval", "--task", "open_drawr", "--method", "expert"), "open_drawer"),
    (("eval", "--task", "open_drawer", "--method", "vox_act"), "noop"),
    (("eval", "--task", "open_drawer", "--method", "noop", "--episodes", "-1"), "--episodes"),
    (("demos", "--task", "open_drawer", "--num", "0"), "--num"),
    (("demos", "--task", "open_jar", "--num", "1", "--out", "/proc/forbidden/demos"), "--out"),
    (("eval", "--task", "open_jar", "--method", "noop", "--cameras", "top"), "--cameras"),
    (("demos", "--task", "open_jar"), "--num"),
    (("oracle", "--task", "open_drawer", "--method", "voxact_b", "--demos", "0"), "--demos"),
    (("oracle", "--task", "open_drawr", "--method", "voxact_b", "--demos", "1"), "--task"),
    (("oracle", "--task", "open_drawer", "--demos", "1"), "--method"),
    (("oracle", "--task", "open_drawer", "--method", "act", "--demos", "1"), "no keyframe action space"),
    (("oracle", "--task", "open_drawer", "--method", "voxact_b", "--demos", "1", "--out", "/proc/forbidden/o"),
     "--out"),
    (("bench", "detection", "--seeds", "2"), "--task"),
    (("bench", "detection", "--task", "open_drawer", "--seeds", "0"), "--seeds"),
    (("bench", "detection", "--task", "open_drawer", "--detector", "yolo"), "--detector"),
    (("bench", "sim", "--task", "open_drawer"), "--task"),
    (("bench", "sim", "--split", "test"), "--split"),
    (("bench", "detection", "--task", "open_drawer", "--appearance", "pink"), "--appearance: unknown appearance 'pink'"),
    (("bench", "sim", "--appearance", "random"), "--appearance: only bench detection"),
    (("bench", "detection", "--task", "open_drawer", "--detector-path", "d"), "--detector-path"),
    (("bench", "detection", "--task", "open_drawer", "--detector", "learned"), "--detector: learned_path"),
    (("bench", "detection", "--task", "open_drawer", "--detector", "learned", "--detector-path", "/nonexistent"),
     "learned_path: no trained detector at"),
    (("detector", "train", "--task", "open_drawr", "--out", "d"), "--task"),
    (("detector", "train", "--task", "open_drawer", "--steps", "0", "--out", "d"), "--steps"),
    (("detector", "train", "--task", "open_drawer", "--out", "/proc/forbidden/o"), "--out"),
    (("detector", "train", "--task", "open_drawer", "--factor", "0", "--out", "d"), "--factor: must be positive"),
    (("detector", "train", "--task", "open_drawer", "--factor", "3", "--out", "d"), "--image-size: a multiple of 8 x factor"),
    (("keyframe-error", "d.h5", "--method", "act", "--policy", "policy", "--checkpoint", "c.safetensors"),
     "predicts no keyframes"),
    (("layouts", "--task", "open_drawr"), "--task"),
    (("layouts", "--task", "open_drawer", "--episodes", "0"), "--episodes"),
    (("eval", "--task", "hand_over_item", "--method", "noop", "--appearance", "blue"), "--colours fixed"),
    (("eval", "--task", "open_jar", "--method", "noop", "--jar-replacement", "moved"), "--jar-replacement"),
    (("demos", "--task", "open_jar", "--num", "1", "--colours", "pastel"), "--colours"),
    (("render", "--task", "open_jar", "--seeds", "1,x", "--out", "x.png"), "--seeds"),
    (("export", "--format", "lerobot", "missing.h5", "--out", "/tmp/never"), "inputs: no such file"),
    (("export", "--format", "parquet", "missing.h5", "--out", "/tmp/never"), "--format"),
    (("demos", "--from-lerobot", "/nonexistent/dataset"), "--from-lerobot"),
    (("eval", "--task", "open_drawer", "--method", "noop", "--export-lerobot", "/tmp/never", "--video", "/tmp/v"),
     "--export-lerobot: not with --video"),
    (("train", "--task", "open_drawer", "--method", "act", "--dataset", "missing.h5"), "--dataset: no such file"),
    (("train", "--task", "open_drawer", "--method", "act"), "--demos is required"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle):
    r = harness(*args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr
    assert needle in lines[0]
    assert "Traceback" not in r.stderr


def test_eval_json_is_exactly_one_object():
    r = harness("eval", "--task", "hand_over_item", "--method", "noop", "--episodes", "2", "--json",
                "--image-size", "32")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)          # the whole of stdout is one JSON object
    assert d["task"] == "hand_over_item" and d["method"] == "noop" and d["episodes"] == 2
    assert d["success_rate"] == 0.0
    assert [p["acting_arm"] for p in d["per_episode"]] == ["left", "right"]
    assert {"seed", "acting_arm", "success", "steps"} <= set(d["per_episode"][0]) <= {"seed", "acting_arm", "success",
                                                                                     "steps", "failure", "keyframes",
                                                                                     "waypoint_miss"}
    # outcome counts per cause (episodes recorded without a cause count as "unknown")
    assert sum(d["failures"].values()) == 2 and "success" not in d["failures"]
    assert d["tags"] == {"stand_ins": {}}       # the no-op stands in for nothing


def test_eval_expert_json_counts_successes():
    r = harness("eval", "--task", "open_drawer", "--method", "expert", "--episodes", "1", "--json", "--image-size", "32")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["failures"] == {"success": 1}


@pytest.mark.slow
def test_oracle_replays_recorded_demos(tmp_path):
    """The action space comes from the method's paper profile: VoxAct-B's 50^3 crop, PerActs' 100^3
    over the whole scene; --exact replays the keyframes as recorded."""
    r = harness("oracle", "--task", "open_drawer", "--method", "voxact_b", "--demos", "1", "--out", str(tmp_path),
                "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["episodes"] == 1 and d["voxel_size"] == 50 and d["crop"] and d["rotation_resolution"] == 5
    assert d["successes"] == sum(p["success"] for p in d["per_episode"]) and os.path.isfile(d["dataset"])
    full = harness("oracle", "--task", "open_drawer", "--method", "bimanual_peracts", "--demos", "1",
                   "--out", str(tmp_path), "--json")
    assert full.returncode == 0, full.stderr
    assert (json.loads(full.stdout)["voxel_size"], json.loads(full.stdout)["crop"]) == (100, False)
    again = harness("oracle", "--task", "open_drawer", "--method", "voxact_b", "--exact", "--demos", "1",
                    "--out", str(tmp_path))
    assert again.returncode == 0, again.stderr
    assert "exact keyframes" in again.stdout and "demos succeed" in again.stdout


def test_bench_detection_json():
    r = harness("bench", "detection", "--task", "open_drawer", "--seeds", "2", "--detector", "sim_box", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["task"] == "open_drawer" and d["detector"] == "sim_box" and d["seeds"] == 2
    assert d["appearance"] is None and d["appearances"] == {"oak": 2}      # the training scenes' cabinet
    other = json.loads(harness("bench", "detection", "--task", "open_drawer", "--seeds", "2", "--appearance", "teal",
                               "--json").stdout)
    assert other["appearances"] == {"teal": 2} and other["command"].endswith("--appearance teal")
    assert 0 <= d["centroid_error_cm_mean"] <= d["centroid_error_cm_max"] and 0 <= d["roles_agree"] <= 2
    assert d["command"].startswith("python -m harness bench detection")


@pytest.mark.slow
def test_eval_expert_table():
    r = harness("eval", "--task", "hand_over_item", "--method", "expert", "--episodes", "2", "--image-size", "32")
    assert r.returncode == 0, r.stderr
    assert "100.0% over 2 episodes" in r.stdout


@pytest.mark.slow
def test_show_writes_the_three_pictures(tmp_path):
    r = harness("show", "--task", "open_jar", "--seed", "0", "--alpha", "0.3", "--voxel-size", "20",
                "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    for name in ("front.png", "voxels_full.png", "voxels_crop.png"):
        p = tmp_path / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = harness("show", "--task", "open_jar", "--alpha", "1.5", "--out", str(tmp_path))
    assert bad.returncode == 2 and "--alpha" in bad.stderr
