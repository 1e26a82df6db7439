"""The learned detector (``detector: learned``): trained on renders of the training split's scenes
with the renderer's masks as labels, it sees RGB-D pixels only at test time."""
from __future__ import annotations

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


@pytest.mark.integration
@pytest.mark.slow
def test_it_reads_pixels_only(trained):
    """The same detection with the instance-mask image scrambled and the stand-in channel absent."""
    from tasks.base import episode_seed
    from tasks.env import BimanualEnv
    out, _ = trained
    env = BimanualEnv("open_jar", image_size=64)
    try:
        obs, _ = env.reset(seed=episode_seed("test", 0))
        det = make_detector("learned", learned_path=str(out))           # no stand_in given
        a = det.detect(obs, "jar")
        cams = {c: dataclasses.replace(cam, seg=np.random.default_rng(0).integers(-1, 9, np.shape(cam.seg)).astype(np.int32))
                for c, cam in obs.cameras.items()}
        b = det.detect(dataclasses.replace(obs, cameras=cams), "jar")
    finally:
        env.close()
    assert np.array_equal(a.mask, b.mask) and a.score == b.score and a.detector == "learned"
    assert a.extra["training_images"] > 0


def test_the_cli_refuses_bad_input_with_one_line(tmp_path):
    for args, why in ((["--task", "nope"], "--task: unknown task"), (["--task", "open_jar", "--steps", "0"], "--steps: must be positive")):
        r = subprocess.run([sys.executable, "-m", "harness", "detector", "train", *args, "--out", str(tmp_path / "d")],
                           capture_output=True, text=True)
        assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not (tmp_path / "d" / "detector.pt").exists()
