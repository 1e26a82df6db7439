"""The learned detector (``detector: learned``): trained on renders of the training split's scenes
with the renderer's masks as labels, it sees RGB-D pixels only at test time."""
from __future__ import annotations

import contextlib
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from methods.perception.detection import DETECTORS, DetectorConfigError, is_simulator_stand_in, make_detector
from methods.perception.learned import SegNet, TrainSpec, load_detector_file, train_detector

TINY = dict(episodes=1, every=1000, steps=25, image_size=64, width=8, batch_size=4)


def test_the_network_keeps_the_image_size():
    net = SegNet(2, width=8, factor=2)
    assert net(torch.zeros(1, 4, 64, 64)).shape == (1, 3, 64, 64)
    assert SegNet(1, width=8, factor=1)(torch.zeros(2, 4, 32, 32)).shape == (2, 2, 32, 32)


@pytest.mark.parametrize("field,value,why", [("task", "nope", "task: unknown task"), ("steps", 0, "steps: must be positive"),
                                             ("image_size", 100, "image_size: a multiple of 8 x factor"),
                                             ("width", 6, "width: a multiple of 4")])
def test_a_bad_spec_names_its_field(field, value, why):
    with pytest.raises(DetectorConfigError, match=why):
        TrainSpec(**{"task": "open_drawer", field: value})


def test_it_is_registered_as_no_stand_in(tmp_path):
    assert "learned" in DETECTORS and not is_simulator_stand_in("learned")
    with pytest.raises(DetectorConfigError, match="learned_path: the learned detector needs"):
        make_detector("learned")
    with pytest.raises(DetectorConfigError, match="learned_path: no trained detector at"):
        make_detector("learned", learned_path=str(tmp_path))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("detector")
    rec = train_detector(TrainSpec(task="open_jar", **TINY), out)
    return out, rec


@pytest.mark.integration
@pytest.mark.slow
def test_training_writes_the_file_and_its_record(trained):
    out, rec = trained
    ck = load_detector_file(out)
    assert ck["classes"] == ["jar", "lid"] == rec["classes"]
    assert rec["images"] == 3 * rec["frames"] and rec["episodes"] == 1 and rec["spec"]["task"] == "open_jar"
    assert json.loads((out / "record.json").read_text())["final_loss"] == rec["final_loss"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    again = train_detector(TrainSpec(task="open_jar", **TINY), out / "again")
    assert again["final_loss"] == rec["final_loss"]        # seeded: the same data and weights
    a, b = load_detector_file(out)["state_dict"], load_detector_file(out / "again")["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (out / "detector.pt").read_bytes() == (out / "again" / "detector.pt").read_bytes()   # the file's bytes too


@pytest.mark.integration
@pytest.mark.slow
@contextlib.contextmanager
def first_test_observation(i: int):
    """The first observation of Open Jar's test episode ``i`` (64 px), while its env is open (its
    cameras render when read)."""
    from tasks.base import episode_seed
    from tasks.env import BimanualEnv
    env = BimanualEnv("open_jar", image_size=64)
    try:
        yield env.reset(seed=episode_seed("test", i))[0]
    finally:
        env.close()


def test_it_reads_pixels_only(trained):
    """The same detection with the instance-mask image scrambled and the stand-in channel absent."""
    out, _ = trained
    with first_test_observation(0) as obs:
        det = make_detector("learned", learned_path=str(out))           # no stand_in given
        a = det.detect(obs, "jar")
        cams = {c: dataclasses.replace(cam, seg=np.random.default_rng(0).integers(-1, 9, np.shape(cam.seg)).astype(np.int32))
                for c, cam in obs.cameras.items()}
        b = det.detect(dataclasses.replace(obs, cameras=cams), "jar")
    assert np.array_equal(a.mask, b.mask) and a.score == b.score and a.detector == "learned"
    assert a.extra["training_images"] > 0


def test_the_cli_refuses_bad_input_with_one_line(tmp_path):
    for args, why in ((["--task", "nope"], "--task: unknown task"), (["--task", "open_jar", "--steps", "0"], "--steps: must be positive"),
                      (["--task", "open_drawer", "--appearance", "pink"], "--appearance: unknown appearance 'pink'")):
        r = subprocess.run([sys.executable, "-m", "harness", "detector", "train", *args, "--out", str(tmp_path / "d")],
                           capture_output=True, text=True)
        assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not (tmp_path / "d" / "detector.pt").exists()


@pytest.mark.integration
@pytest.mark.slow
def test_a_stopped_training_resumes_to_the_same_weights(trained, tmp_path):
    """Stopped after 10 of 25 steps (its resume file written), then resumed: the weights of the
    uninterrupted training, bit for bit; a resume file of another spec is refused."""
    from methods.checkpoint import CheckpointError
    out, rec = trained
    spec = TrainSpec(task="open_jar", **TINY)
    assert train_detector(spec, tmp_path, stop_after=10) is None
    assert (tmp_path / "detector_resume.pt").is_file() and not (tmp_path / "detector.pt").exists()
    with pytest.raises(CheckpointError, match="another configuration"):
        train_detector(dataclasses.replace(spec, lr=1e-3), tmp_path, resume=True)
    got = train_detector(spec, tmp_path, resume=True)
    assert got["resumed_at"] == [10] and got["trained_steps"] == 15 and got["final_loss"] == rec["final_loss"]
    a, b = load_detector_file(out)["state_dict"], load_detector_file(tmp_path)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not (tmp_path / "detector_resume.pt").exists()     # a finished training leaves none


@pytest.mark.integration
@pytest.mark.slow
def test_the_box_variant_takes_every_point_in_the_masks_box(trained):
    """``learned_box`` (w/o SAM on the learned detector): the same box as ``learned``, its mask that box filled."""
    from methods.perception.detection import box_to_mask
    out, _ = trained
    with first_test_observation(1) as obs:
        a = make_detector("learned", learned_path=str(out)).detect(obs, "jar")
        b = make_detector("learned_box", learned_path=str(out)).detect(obs, "jar")
    assert "learned_box" in DETECTORS and not is_simulator_stand_in("learned_box") and b.detector == "learned_box"
    assert a.box == b.box and a.score == b.score
    if a.mask.any():
        assert np.array_equal(b.mask, box_to_mask(a.box, a.mask.shape)) and b.mask.sum() >= a.mask.sum()


def test_a_sweeps_train_entry_is_checked_and_named_in_the_tags():
    from methods.perception.learned import slot_train_spec, trained_slots, training_tags, with_learned_path
    config = {"detector": "sim_mask", "detector_config": {}, "test_detector": "learned",
              "test_detector_config": {"train": {"episodes": 5}}}
    assert trained_slots(config) == ["test_detector"]
    spec = slot_train_spec(config, "test_detector", "open_jar", "sapien", 96)
    assert (spec["episodes"], spec["task"], spec["sim"], spec["image_size"]) == (5, "open_jar", "sapien", 96)
    assert training_tags(config["test_detector_config"]) == {"episodes": 5, "steps": 1000, "planned": True}
    given = with_learned_path(config, ["test_detector"], "/x")
    assert given["test_detector_config"] == {"train": {"episodes": 5}, "learned_path": "/x"} and trained_slots(given) == []
    with pytest.raises(DetectorConfigError, match="test_detector_config.train.task: not a training field"):
        slot_train_spec({**config, "test_detector_config": {"train": {"task": "x"}}}, "test_detector", "open_jar", "pybullet", 128)
    with pytest.raises(DetectorConfigError, match="its train entry is a sweep's detector stage"):
        make_detector("learned", train={})
