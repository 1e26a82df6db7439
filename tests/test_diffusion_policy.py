"""Diffusion Policy (both variants) on real demos (two open_drawer demos, front camera, 64x64,
recorded once per module): the losses fall, the transformer variant reproduces its training
actions (overfit check), DDPM (and DDIM) sampling with diffusers' schedulers stays in the
normalised range, checkpoints round trip and reject other methods' files, and a rollout runs
through Runner.run_episode on the real env. Runs with one torch thread (shared CPUs)."""
from __future__ import annotations

import csv
import os

import numpy as np
import pytest
import torch

from methods.joint_chunk.common import load_joint_demos
from methods.checkpoint import CheckpointError, read_header
from methods.config import ConfigError
from methods.diffusion_policy import (DiffusionPolicyConfig, DiffusionPolicyRunner, DiffusionTransformerRunner,
                                      make_noise_scheduler)
from methods.runner import get_runner
from tasks.demos import DemoSpec, record_demos

SPEC = DemoSpec(task="open_drawer", num=2, image_size=64, cameras=("front",))
STEPS = 400
FIT = dict(steps=STEPS, checkpoint_every=200, horizon=8, image_size=16, batch_size=64, n_emb=64, lr=1e-3,
           warmup_steps=10, augment=False, log_every=1, num_threads=1)
JOINTS = [*range(7), *range(8, 15)]
FRAMES = [20, 40, 60, 80]


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> str:
    return record_demos(SPEC, str(tmp_path_factory.mktemp("dp_demos")), progress=False)


@pytest.fixture(scope="module")
def trained(demo_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("dp_run")
    runner = DiffusionTransformerRunner(FIT, profile="smoke")
    ckpts = runner.train([demo_file], str(out), progress=False)
    return runner, ckpts, str(out)


def _log(out: str) -> list[dict]:
    with open(os.path.join(out, "policy_train_log.csv")) as f:
        return list(csv.DictReader(f))


def test_registered_and_profiles():
    assert get_runner("diffusion_policy") is DiffusionPolicyRunner
    assert get_runner("diffusion_policy_transformer") is DiffusionTransformerRunner
    p = DiffusionPolicyConfig.from_profile("paper")
    assert (p.lr, p.transformer_weight_decay, p.n_layer, p.n_emb, p.n_head, p.horizon, p.p_drop_attn,
            p.train_diffusion_steps, p.inference_diffusion_steps, p.ema_power, p.batch_size, p.image_size,
            p.scheduler, p.augment) == (1e-4, 1e-3, 8, 256, 4, 100, 0.3, 100, 100, 0.75, 32, 128, "ddpm", True)
    assert DiffusionTransformerRunner({}, "paper").config.backbone == "transformer"
    assert set(DiffusionPolicyConfig.TABLE_ROWS.values()) <= set(p.to_dict())
    with pytest.raises(ConfigError, match="horizon"):
        DiffusionPolicyConfig.from_profile("smoke", horizon=10)     # the 3-level U-Net needs a multiple of 4
    with pytest.raises(ConfigError, match="backbone"):
        DiffusionPolicyConfig.from_profile("smoke", backbone="mlp")
    with pytest.raises(ConfigError, match="backbone_path"):
        DiffusionPolicyRunner({"backbone_path": "/nonexistent/resnet18"}).build_model(1)


def test_search_space_gives_valid_configs():
    import optuna
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(3):
        over = DiffusionPolicyRunner.search_space(study.ask())
        for backbone in ("cnn", "transformer"):
            assert DiffusionPolicyConfig.from_profile("cpu", backbone=backbone, **over).horizon == over["horizon"]


@pytest.mark.integration
@pytest.mark.slow
def test_transformer_loss_falls(trained):
    _, ckpts, out = trained
    loss = np.array([float(r["loss"]) for r in _log(out)])
    assert len(loss) == STEPS and loss[-40:].mean() < 0.4 * loss[:20].mean(), (loss[:20].mean(), loss[-40:].mean())
    assert [c.step for c in ckpts["policy"]] == [200, 400]
    assert read_header(ckpts["policy"][-1].path)["method"] == "diffusion_policy_transformer"


@pytest.mark.integration
@pytest.mark.slow
def test_cnn_unet_loss_falls(demo_file, tmp_path):
    cfg = dict(steps=200, checkpoint_every=200, horizon=8, image_size=16, batch_size=32, lr=1e-3, warmup_steps=5,
               augment=True, log_every=1, num_threads=1)
    DiffusionPolicyRunner(cfg).train([demo_file], str(tmp_path), progress=False)
    loss = np.array([float(r["loss"]) for r in _log(str(tmp_path))])
    assert loss[-30:].mean() < 0.95 * loss[:20].mean(), (loss[:20].mean(), loss[-30:].mean())


@pytest.mark.integration
@pytest.mark.slow
def test_overfit_reproduces_training_actions(trained, demo_file):
    """Tolerance: the sampled chunk's (DDPM, 100 steps) mean joint error at four frames of a
    training episode is under 0.3 rad and under half the error of predicting the mean action."""
    runner, _, _ = trained
    d = load_joint_demos([demo_file], None, runner.config.image_size)
    idx = torch.tensor(FRAMES)
    pred = runner.predict_chunk(d.images[idx], d.qpos[idx])
    target, _ = d.chunk(idx, runner.config.horizon)
    err = np.abs(pred - target.numpy())[..., JOINTS].mean()
    base = np.abs(d.actions.mean(0).numpy() - target.numpy())[..., JOINTS].mean()
    assert err < 0.3 and err < 0.5 * base, (err, base)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.parametrize("scheduler", ["ddpm", "ddim"])
def test_sampling_stays_in_normalised_range(trained, demo_file, scheduler):
    from diffusers import DDIMScheduler, DDPMScheduler
    runner, _, _ = trained
    runner.config = runner.config.replace(scheduler=scheduler, inference_diffusion_steps=100 if scheduler == "ddpm" else 10)
    assert isinstance(make_noise_scheduler(runner.config), DDPMScheduler if scheduler == "ddpm" else DDIMScheduler)
    d = load_joint_demos([demo_file], None, runner.config.image_size)
    idx = torch.tensor(FRAMES)
    try:
        with torch.no_grad():
            x = runner.preprocess(d.images[idx], None, train=False)
            out = runner.predict_normalised(x, runner.qpos_norm(d.qpos[idx]), torch.Generator().manual_seed(1))
            # an untrained network too: the library's clipping keeps samples in range
            fresh = DiffusionPolicyRunner(dict(horizon=8, image_size=16, scheduler=scheduler,
                                               inference_diffusion_steps=runner.config.inference_diffusion_steps))
            fresh.model = fresh.build_model(1).eval()
            raw = fresh.predict_normalised(x, runner.qpos_norm(d.qpos[idx]), torch.Generator().manual_seed(1))
    finally:
        runner.config = runner.config.replace(scheduler="ddpm", inference_diffusion_steps=100)
    for o in (out, raw):
        assert o.shape == (len(FRAMES), 8, 16) and torch.isfinite(o).all()
        assert o.min() >= -1.0 - 1e-6 and o.max() <= 1.0 + 1e-6


@pytest.mark.integration
@pytest.mark.slow
def test_checkpoint_round_trip(trained, demo_file):
    runner, ckpts, _ = trained
    d = load_joint_demos([demo_file], None, runner.config.image_size)
    idx = torch.tensor(FRAMES)
    a = DiffusionTransformerRunner({}, profile="smoke")
    a.load({"policy": ckpts["policy"][-1].path})
    b = DiffusionTransformerRunner({}, profile="smoke")
    b.load({"policy": ckpts["policy"][-1].path})
    assert a.config.n_emb == 64 and a.config.backbone == "transformer"
    pa, pb = a.predict_chunk(d.images[idx], d.qpos[idx]), b.predict_chunk(d.images[idx], d.qpos[idx])
    assert np.array_equal(pa, pb)
    # the trained runner acts with the EMA weights its last checkpoint holds
    sd = runner.model.state_dict()
    assert all(torch.equal(sd[k], v) for k, v in a.model.state_dict().items())


@pytest.mark.integration
@pytest.mark.slow
def test_foreign_and_corrupt_checkpoints_rejected(trained, demo_file, tmp_path):
    from methods.act import ACTRunner
    act = ACTRunner(dict(steps=2, checkpoint_every=2, num_threads=1))
    act_ckpt = act.train([demo_file], str(tmp_path / "act"), progress=False)["policy"][-1].path
    with pytest.raises(CheckpointError, match="'act'"):
        DiffusionPolicyRunner({}).load({"policy": act_ckpt})
    _, ckpts, _ = trained
    with pytest.raises(CheckpointError, match="diffusion_policy_transformer"):
        DiffusionPolicyRunner({}).load({"policy": ckpts["policy"][-1].path})
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError):
        DiffusionPolicyRunner({}).load({"policy": str(bad)})


@pytest.mark.integration
@pytest.mark.slow
def test_smoke_rollout_through_run_episode(trained):
    from tasks.env import BimanualEnv
    runner, _, _ = trained
    runner.config = runner.config.replace(execute_steps=4, inference_diffusion_steps=20)
    runner.executor.execute_steps = 4
    env = BimanualEnv("open_drawer", cameras=("front",), image_size=64)
    actions: list = []
    act = runner.act

    def recording_act(obs):
        a = act(obs)
        actions.append({k: np.append(v.joint_positions, v.gripper_open) for k, v in (a or {}).items()})
        return a
    runner.act = recording_act
    try:
        res = runner.run_episode(env, seed=88, max_steps=20)
        first = list(actions)
        runner.run_episode(env, seed=89, max_steps=8)
        actions.clear()
        runner.run_episode(env, seed=88, max_steps=20)      # the same episode after another one
    finally:
        del runner.act
        env.close()
        runner.config = runner.config.replace(execute_steps=None, inference_diffusion_steps=100)
        runner.executor.execute_steps = runner.config.horizon
    assert res.steps == 20 and isinstance(res.success, bool)
    # the sampling noise restarts per episode: an episode's actions do not depend on what ran before
    assert len(actions) == len(first) == 20
    assert all(a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a) for a, b in zip(first, actions))


@pytest.mark.parametrize("backbone", ["cnn", "transformer"])
def test_bench_train_smoke(backbone):
    cls = DiffusionTransformerRunner if backbone == "transformer" else DiffusionPolicyRunner
    r = cls.bench_train("smoke", iterations=2, cameras=1,
                        overrides={"num_threads": 1, "inference_diffusion_steps": 10})
    assert r["iterations_per_s"] > 0 and r["chunk_latency_ms"] > 0
