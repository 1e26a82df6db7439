"""``JointChunkRunner``: the Runner plumbing ACT and Diffusion Policy share (one trained policy
named "policy", joint-space observations and actions, chunked execution, checkpoints holding the
normalisation statistics, the training loop). A subclass supplies the model, the loss and the
chunk prediction."""
from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn as nn

from methods.joint_chunk.common import (ChunkExecutor, JointDemos, Normalizer, augment_images,
                                imagenet_normalize, joint_action, load_joint_demos, observation_tensors,
                                peak_rss_mb, seed_everything, synthetic_demos, timed, train_loop)
from methods.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint, trainable_parameters
from methods.config import ConfigError
from methods.runner import Runner

POLICY = "policy"


class JointChunkRunner(Runner):
    policies: ClassVar[tuple[str, ...]] = (POLICY,)
    resumable_training = True
    norm_kind: ClassVar[str] = "gaussian"
    log_fields: ClassVar[list[str]] = ["loss"]

    def __init__(self, config=None, profile: str = "smoke"):
        super().__init__(config, profile)
        self.model: nn.Module | None = None
        self.cameras: tuple[str, ...] = ()
        self.qpos_norm: Normalizer | None = None
        self.action_norm: Normalizer | None = None
        self.executor: ChunkExecutor | None = None

    def tags(self) -> dict:
        """The stand-in: a randomly initialised ResNet where no ``backbone_path`` gives pretrained
        weights (the paper's ResNet-18 starts from ImageNet's)."""
        return {"stand_ins": {"image_backbone": "random_init"} if self.config.backbone_path is None else {}}

    # ------------------------------------------------------------ what a subclass supplies
    @property
    def horizon(self) -> int:
        raise NotImplementedError

    @property
    def execute_steps(self) -> int:
        raise NotImplementedError

    def build_model(self, n_cameras: int) -> nn.Module:
        raise NotImplementedError

    def make_training(self, model: nn.Module) -> dict[str, Any]:
        """{"optimizer", "scheduler" (or None), "ema" (or None)}."""
        raise NotImplementedError

    def loss(self, model: nn.Module, images: torch.Tensor, qpos: torch.Tensor, actions: torch.Tensor,
             is_pad: torch.Tensor) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def predict_normalised(self, images: torch.Tensor, qpos: torch.Tensor) -> torch.Tensor:
        """(B, horizon, 16) normalised actions from model-ready images and normalised qpos."""
        raise NotImplementedError

    def inference_state(self, train_state: dict[str, Any]) -> dict[str, torch.Tensor]:
        """The weights a checkpoint stores (Diffusion Policy: the EMA copy)."""
        return self.model.state_dict()

    # ------------------------------------------------------------ images
    def preprocess(self, images_u8: torch.Tensor, gen: torch.Generator | None, train: bool) -> torch.Tensor:
        c = self.config
        x = images_u8.float() / 255.0
        if c.augment:
            x = augment_images(x, gen, train=train, crop_ratio=c.crop_ratio, rotate_deg=c.rotate_deg,
                               color_jitter=c.color_jitter)
        return imagenet_normalize(x)

    # ------------------------------------------------------------ training
    def _setup(self, demos: JointDemos) -> None:
        self.cameras = demos.cameras
        self.qpos_norm = Normalizer.fit(demos.qpos, self.norm_kind)
        self.action_norm = Normalizer.fit(demos.actions, self.norm_kind)
        self.model = self.build_model(len(self.cameras)).to(self.config.device)

    def _batch(self, demos: JointDemos, gen: torch.Generator, train: bool = True):
        c = self.config
        idx = torch.randint(0, len(demos), (c.batch_size,), generator=gen)
        acts, is_pad = demos.chunk(idx, self.horizon)
        dev = c.device
        return (self.preprocess(demos.images[idx], gen, train).to(dev), self.qpos_norm(demos.qpos[idx]).to(dev),
                self.action_norm(acts).to(dev), is_pad.to(dev))

    def _state(self, weights: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        st = {f"model.{k}": v for k, v in weights.items()}
        st.update(self.qpos_norm.state("norm.qpos"))
        st.update(self.action_norm.state("norm.action"))
        return st

    def _header_config(self) -> dict:
        d = self.config.to_dict()
        d["cameras"] = list(self.cameras)
        return d

    def _optimise(self, model, tr: dict, batch) -> dict:
        """One optimisation step (loss, backward, optimiser, scheduler, EMA); returns the loss terms."""
        terms = self.loss(model, *batch)
        tr["optimizer"].zero_grad(set_to_none=True)
        terms["loss"].backward()
        tr["optimizer"].step()
        if tr.get("scheduler") is not None:
            tr["scheduler"].step()
        if tr.get("ema") is not None:
            tr["ema"].step(model.parameters())
        return terms

    def train(self, datasets: list[str], out_dir: str, policy: str | None = None,
              progress: bool = True, resume: bool = False) -> dict[str, list[Checkpoint]]:
        """Trains the policy; ``resume``: go on from the resume file in ``out_dir`` where a stopped
        training left one (``methods/resume.py``)."""
        from methods import resume as resuming
        if policy not in (None, POLICY):
            raise ConfigError(f"policy: {self.name} trains one policy named {POLICY!r}, not {policy!r}")
        c = self.config
        self._threads()
        gen = seed_everything(c.seed)
        cams = tuple(c.cameras) if c.cameras else None
        demos = load_joint_demos(list(datasets), cams, c.image_size)
        self._setup(demos)
        model = self.model
        tr = self.make_training(model)
        opt = tr["optimizer"]
        parts = [k for k in ("optimizer", "scheduler", "ema") if tr.get(k) is not None]
        start, prior, resumed_at = 0, [], []
        got = resuming.load(out_dir, POLICY, self._header_config(), type(self.config).ADDED_FIELDS) if resume else None
        if got is not None:                     # a stopped training: go on after its step
            start, prior, resumed_at = resuming.restore(got, {"model": model, **{k: tr[k] for k in parts}},
                                                        {"batches": gen})
        model.train()

        schedule = resuming.Schedule(c.steps)

        def after_step(step: int, ckpts: list[Checkpoint], checkpointed: bool) -> None:
            if resume and schedule.due(step, checkpointed):
                resuming.save(out_dir, POLICY, step, config=self._header_config(), generators={"batches": gen},
                              states={"model": model.state_dict(), **{k: tr[k].state_dict() for k in parts}},
                              checkpoints=ckpts, resumed_at=resumed_at)

        def step_fn(step: int) -> dict[str, float]:
            terms = self._optimise(model, tr, self._batch(demos, gen))
            out = {k: float(v.detach()) for k, v in terms.items()}
            out["lr"] = opt.param_groups[0]["lr"]
            return out

        def save_fn(step: int) -> Checkpoint:
            return save_checkpoint(self.checkpoint_path(out_dir, POLICY, step), self._state(self.inference_state(tr)),
                                   method=self.name, policy=POLICY, step=step, config=self._header_config(),
                                   training={"parameters": trainable_parameters(model),
                                             **({"resumed_at": resumed_at} if resumed_at else {})})

        ckpts = train_loop(steps=c.steps, checkpoint_every=c.checkpoint_every, log_every=c.log_every, out_dir=out_dir,
                           log_path=self.train_log_path(out_dir, POLICY),
                           desc=f"train {self.name}", step_fn=step_fn, save_fn=save_fn,
                           fields=[*self.log_fields, "lr"], progress=progress, start_step=start, checkpoints=prior,
                           after_step=after_step)
        resuming.finish(out_dir, POLICY)
        self._finish_training(tr)
        return {POLICY: ckpts}

    def _finish_training(self, tr: dict[str, Any]) -> None:
        """After training the runner acts with the weights its last checkpoint holds."""
        self.model.load_state_dict(self.inference_state(tr))
        self.model.eval()
        self.executor = ChunkExecutor(self.execute_steps, getattr(self.config, "temporal_agg", False),
                                      getattr(self.config, "temporal_agg_k", 0.01))

    def _threads(self) -> None:
        if getattr(self.config, "num_threads", 0) > 0:
            torch.set_num_threads(self.config.num_threads)

    # ------------------------------------------------------------ loading
    def load(self, checkpoints: dict[str, str] | str | None) -> None:
        if isinstance(checkpoints, str):
            checkpoints = {POLICY: checkpoints}
        if not checkpoints or POLICY not in checkpoints:
            raise CheckpointError(f"{self.name} needs a trained checkpoint ({{'{POLICY}': path}}); got {checkpoints!r}")
        state, meta = load_checkpoint(checkpoints[POLICY], method=self.name, policy=POLICY)
        saved = dict(meta["config"])
        known = {f.name for f in dataclasses.fields(self.config_cls)}
        runtime = {k: getattr(self.config, k) for k in self.config_cls.RUNTIME_FIELDS}
        values = {k: v for k, v in saved.items() if k in known}
        values.update(runtime)
        try:
            self.config = self.config_cls.create(**values)
        except ConfigError as e:
            raise CheckpointError(f"checkpoint {checkpoints[POLICY]!r} holds a configuration this code cannot use ({e})") from None
        self.cameras = tuple(saved.get("cameras") or ())
        try:
            self.qpos_norm = Normalizer.from_state(state, "norm.qpos")
            self.action_norm = Normalizer.from_state(state, "norm.action")
            self.model = self.build_model(len(self.cameras)).to(self.config.device)
            weights = {k[len("model."):]: v for k, v in state.items() if k.startswith("model.")}
            self.model.load_state_dict(weights, strict=True)
        except (KeyError, RuntimeError) as e:
            raise CheckpointError(f"checkpoint {checkpoints[POLICY]!r} does not fit {self.name}'s model ({e})") from None
        self.model.eval()
        self._threads()
        self.executor = ChunkExecutor(self.execute_steps, getattr(self.config, "temporal_agg", False),
                                      getattr(self.config, "temporal_agg_k", 0.01))

    # ------------------------------------------------------------ acting
    @torch.no_grad()
    def predict_chunk(self, images_u8: torch.Tensor, qpos: torch.Tensor) -> np.ndarray:
        """images (B, ncam, 3, S, S) uint8 (already at ``image_size``), qpos (B, 16) raw ->
        (B, horizon, 16) joint targets in radians / gripper command."""
        if self.model is None:
            raise RuntimeError(f"{self.name}: train() or load() first")
        self.model.eval()
        dev = self.config.device
        x = self.preprocess(images_u8, None, train=False).to(dev)
        out = self.predict_normalised(x, self.qpos_norm(qpos).to(dev))
        return self.action_norm.inverse(out.cpu()).numpy()

    def reset(self, env, obs, info) -> None:
        if self.model is None:
            raise RuntimeError(f"{self.name}: train() or load() before acting")
        self.executor.reset()

    def act(self, obs) -> dict | None:
        def predict():
            img, q = observation_tensors(obs, self.cameras, self.config.image_size)
            return self.predict_chunk(img, q)[0]
        return joint_action(self.executor.next(predict))

    # ------------------------------------------------------------ benchmark
    @classmethod
    def bench_train(cls, profile: str = "smoke", iterations: int | None = None, cameras: int = 3,
                    overrides: dict | None = None) -> dict[str, Any]:
        """Training iterations/s, peak memory and the latency of one action-chunk prediction
        (batch 1) at ``profile``'s sizes, on synthetic frames (no simulator)."""
        runner = cls(overrides or {}, profile=profile)
        c = runner.config
        runner._threads()
        n = iterations or {"smoke": 20, "cpu": 10, "paper": 3}.get(profile, 5)
        demos = synthetic_demos(max(4 * c.batch_size, 200), cameras, c.image_size, seed=c.seed)
        gen = seed_everything(c.seed)
        rss0 = peak_rss_mb()
        runner._setup(demos)
        model = runner.model
        tr = runner.make_training(model)
        is_cuda = str(c.device).startswith("cuda")
        if is_cuda:
            torch.cuda.reset_peak_memory_stats()

        def it():
            model.train()
            runner._optimise(model, tr, runner._batch(demos, gen))
            if is_cuda:
                torch.cuda.synchronize()

        sec = timed(it, n, warmup=1)
        runner._finish_training(tr)
        img, q = demos.images[:1], demos.qpos[:1]
        lat = timed(lambda: runner.predict_chunk(img, q), max(1, min(5, n)), warmup=1)
        out = {"method": cls.name, "profile": profile, "iterations": n, "batch_size": c.batch_size,
               "cameras": cameras, "image_size": c.image_size, "device": str(c.device),
               "threads": torch.get_num_threads(),
               "parameters": int(sum(p.numel() for p in model.parameters())),
               "iterations_per_s": 1.0 / sec, "peak_rss_mb": peak_rss_mb(), "rss_growth_mb": peak_rss_mb() - rss0,
               "chunk_latency_ms": lat * 1e3, "horizon": runner.horizon}
        if is_cuda:
            out["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
        return out
