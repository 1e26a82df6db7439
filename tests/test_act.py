"""ACT on real demos (two open_drawer demos, front camera, 64x64, recorded once per module):
the loss falls, the policy reproduces its training actions (overfit check), checkpoints round
trip and reject other methods' files, training is deterministic, and a rollout runs through
Runner.run_episode on the real env. Runs with one torch thread (shared CPUs)."""
from __future__ import annotations

import csv
import os

import numpy as np
import pytest
import torch

from methods.act import ACTConfig, ACTRunner
from methods.joint_chunk.common import load_joint_demos
from methods.checkpoint import CheckpointError, read_header, save_checkpoint
from methods.config import ConfigError
from methods.runner import get_runner
from tasks.demos import DemoSpec, record_demos

SPEC = DemoSpec(task="open_drawer", num=2, image_size=64, cameras=("front",))
STEPS = 300
FIT = dict(steps=STEPS, checkpoint_every=150, dropout=0.0, chunk_size=10, image_size=32, batch_size=16, lr=1e-3,
           log_every=1, num_threads=1)
JOINTS = [*range(7), *range(8, 15)]
FRAMES = [0, 20, 40, 60, 80]


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory) -> str:
    return record_demos(SPEC, str(tmp_path_factory.mktemp("act_demos")), progress=False)


@pytest.fixture(scope="module")
def trained(demo_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("act_run")
    runner = ACTRunner(FIT, profile="smoke")
    ckpts = runner.train([demo_file], str(out), progress=False)
    return runner, ckpts, str(out)


def _log(out: str) -> list[dict]:
    with open(os.path.join(out, "policy_train_log.csv")) as f:
        return list(csv.DictReader(f))


def test_registered_and_profiles():
    assert get_runner("act") is ACTRunner
    p = ACTConfig.from_profile("paper")
    assert (p.lr, p.enc_layers, p.dec_layers, p.dim_feedforward, p.hidden_dim, p.nheads, p.chunk_size, p.kl_weight,
            p.dropout, p.batch_size, p.image_size, p.temporal_agg) == (3e-5, 4, 7, 3200, 512, 8, 100, 10.0, 0.1, 32,
                                                                        128, False)
    assert p.backbone_depths == [2, 2, 2, 2] and p.backbone_widths == [64, 128, 256, 512]
    assert set(ACTConfig.TABLE_ROWS.values()) <= set(p.to_dict())
    with pytest.raises(ConfigError, match="chunk_sise"):
        ACTConfig.from_profile("smoke", chunk_sise=3)
    with pytest.raises(ConfigError, match="backbone_path"):
        ACTRunner({"backbone_path": "/nonexistent/resnet18"}).build_model(1)


def test_search_space_gives_valid_configs():
    import optuna
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(3):
        over = ACTRunner.search_space(study.ask())
        cfg = ACTConfig.from_profile("cpu", **over)
        assert cfg.chunk_size == over["chunk_size"]


@pytest.mark.integration
@pytest.mark.slow
def test_loss_falls_and_logs(trained):
    runner, ckpts, out = trained
    rows = _log(out)
    assert [int(r["step"]) for r in rows] == list(range(1, STEPS + 1))
    l1 = np.array([float(r["l1"]) for r in rows])
    assert l1[-20:].mean() < 0.3 * l1[:20].mean(), (l1[:20].mean(), l1[-20:].mean())
    assert [c.step for c in ckpts["policy"]] == [150, 300]
    assert all(os.path.isfile(c.path) for c in ckpts["policy"])
    assert read_header(ckpts["policy"][-1].path)["method"] == "act"


@pytest.mark.integration
@pytest.mark.slow
def test_overfit_reproduces_training_actions(trained, demo_file):
    """Tolerance: the predicted chunk's mean joint error at five frames of a training episode is
    under 0.1 rad and under a quarter of the error of predicting the mean action."""
    runner, _, _ = trained
    d = load_joint_demos([demo_file], None, runner.config.image_size)
    idx = torch.tensor(FRAMES)
    pred = runner.predict_chunk(d.images[idx], d.qpos[idx])
    target, _ = d.chunk(idx, runner.config.chunk_size)
    err = np.abs(pred - target.numpy())[..., JOINTS].mean()
    base = np.abs(d.actions.mean(0).numpy() - target.numpy())[..., JOINTS].mean()
    assert err < 0.1 and err < 0.25 * base, (err, base)


@pytest.mark.integration
@pytest.mark.slow
def test_checkpoint_round_trip(trained, demo_file):
    runner, ckpts, _ = trained
    d = load_joint_demos([demo_file], None, runner.config.image_size)
    idx = torch.tensor(FRAMES)
    other = ACTRunner({}, profile="smoke")
    other.load({"policy": ckpts["policy"][-1].path})
    assert other.config.hidden_dim == runner.config.hidden_dim and other.cameras == ("front",)
    assert np.array_equal(other.predict_chunk(d.images[idx], d.qpos[idx]), runner.predict_chunk(d.images[idx], d.qpos[idx]))


@pytest.mark.integration
@pytest.mark.slow
def test_foreign_and_corrupt_checkpoints_rejected(trained, demo_file, tmp_path):
    from methods.diffusion_policy import DiffusionPolicyRunner
    dp = DiffusionPolicyRunner(dict(steps=2, checkpoint_every=2, num_threads=1), profile="smoke")
    dp_ckpt = dp.train([demo_file], str(tmp_path / "dp"), progress=False)["policy"][-1].path
    runner = ACTRunner({}, profile="smoke")
    with pytest.raises(CheckpointError, match="diffusion_policy"):
        runner.load({"policy": dp_ckpt})
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError):
        runner.load({"policy": str(bad)})
    wrong = save_checkpoint(str(tmp_path / "wrong.safetensors"), {"model.x": torch.zeros(2)}, method="act",
                            policy="policy", step=1, config=ACTConfig().to_dict())
    with pytest.raises(CheckpointError):
        runner.load({"policy": wrong.path})
    with pytest.raises(CheckpointError):
        runner.load(None)


@pytest.mark.integration
def test_training_is_deterministic(demo_file, tmp_path):
    cfg = dict(steps=5, checkpoint_every=5, num_threads=1)
    a = ACTRunner(cfg).train([demo_file], str(tmp_path / "a"), progress=False)["policy"][-1]
    b = ACTRunner(cfg).train([demo_file], str(tmp_path / "b"), progress=False)["policy"][-1]
    from safetensors.torch import load_file
    sa, sb = load_file(a.path), load_file(b.path)
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert _log(str(tmp_path / "a")) == _log(str(tmp_path / "b"))


@pytest.mark.integration
@pytest.mark.slow
def test_smoke_rollout_through_run_episode(trained):
    from tasks.env import BimanualEnv
    runner, _, _ = trained
    env = BimanualEnv("open_drawer", cameras=("front",), image_size=64)
    try:
        res = runner.run_episode(env, seed=88, max_steps=25)
    finally:
        env.close()
    assert res.steps == 25 and isinstance(res.success, bool)
    # temporal aggregation: a chunk every step, averaged
    agg = ACTRunner(runner.config.replace(temporal_agg=True))
    agg.model, agg.cameras, agg.qpos_norm, agg.action_norm = runner.model, runner.cameras, runner.qpos_norm, runner.action_norm
    from methods.joint_chunk.common import ChunkExecutor
    agg.executor = ChunkExecutor(agg.execute_steps, True)
    env = BimanualEnv("open_drawer", cameras=("front",), image_size=64)
    try:
        assert agg.run_episode(env, seed=88, max_steps=5).steps == 5
    finally:
        env.close()


def test_bench_train_smoke():
    r = ACTRunner.bench_train("smoke", iterations=2, cameras=1, overrides={"num_threads": 1})
    assert r["iterations_per_s"] > 0 and r["chunk_latency_ms"] > 0 and r["peak_rss_mb"] > 0
