"""The Diffusion Policy runners: ``diffusion_policy`` (``backbone: cnn`` by default, the 1-D
temporal U-Net with FiLM; ``backbone: transformer`` selects the time-series diffusion transformer)
and ``diffusion_policy_transformer`` (the same code with the transformer as default)."""
from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from methods.joint_chunk.runner import JointChunkRunner
from methods.diffusion_policy.config import DiffusionPolicyConfig, DiffusionTransformerConfig
from methods.diffusion_policy.networks import DiffusionModel
from methods.runner import BenchRow, register


def make_noise_scheduler(cfg, kind: str | None = None):
    """The diffusers scheduler: DDPM (the paper: 100 train and 100 test steps) or DDIM, with
    Chi et al.'s squared-cosine betas, epsilon prediction and clipping of the predicted sample to
    the normalised range [-1, 1]."""
    from diffusers import DDIMScheduler, DDPMScheduler
    kind = kind or cfg.scheduler
    common = dict(num_train_timesteps=cfg.train_diffusion_steps, beta_schedule=cfg.beta_schedule, clip_sample=True,
                  prediction_type="epsilon")
    if kind == "ddim":
        return DDIMScheduler(**common, set_alpha_to_one=True, steps_offset=0)
    return DDPMScheduler(**common, variance_type="fixed_small")


@register
class DiffusionPolicyRunner(JointChunkRunner):
    """Diffusion Policy over both arms' joint positions: denoises a ``horizon``-step chunk of
    normalised joint targets conditioned on the cameras' features and proprioception, executes
    ``execute_steps`` of them (default the whole horizon), re-plans. Checkpoints hold the EMA
    weights (power 0.75), which is what Chi et al. evaluate."""
    name = "diffusion_policy"
    label = "Diffusion Policy"
    config_cls = DiffusionPolicyConfig
    norm_kind = "minmax"
    log_fields = ["loss"]

    @classmethod
    def bench_rows(cls) -> list[BenchRow]:
        return [BenchRow("Diffusion Policy (CNN) cpu", kwargs={"profile": "cpu"})]

    def __init__(self, config=None, profile: str = "smoke"):
        super().__init__(config, profile)
        self.noise_scheduler = make_noise_scheduler(self.config)
        self.sample_gen = torch.Generator().manual_seed(self.config.seed)

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def execute_steps(self) -> int:
        return self.config.execute_steps or self.config.horizon

    def build_model(self, n_cameras: int):
        self.noise_scheduler = make_noise_scheduler(self.config)
        return DiffusionModel(self.config, n_cameras)

    def make_training(self, model) -> dict[str, Any]:
        from diffusers.optimization import get_scheduler
        from diffusers.training_utils import EMAModel
        c = self.config
        if c.backbone == "transformer":
            groups = model.noise_net.param_groups(c.transformer_weight_decay)
            betas = tuple(c.betas or (0.9, 0.95))
        else:
            groups = model.noise_net.param_groups(c.weight_decay)
            betas = tuple(c.betas or (0.95, 0.999))
        groups.append({"params": list(model.obs_encoder.parameters()), "weight_decay": c.obs_encoder_weight_decay})
        opt = torch.optim.AdamW(groups, lr=c.lr, betas=betas)
        sched = get_scheduler("cosine", optimizer=opt, num_warmup_steps=c.warmup_steps, num_training_steps=c.steps)
        ema = EMAModel(model.parameters(), decay=c.ema_max_decay, min_decay=0.0, update_after_step=0,
                       use_ema_warmup=True, inv_gamma=1.0, power=c.ema_power)
        return {"optimizer": opt, "scheduler": sched, "ema": ema}

    def inference_state(self, tr: dict[str, Any]) -> dict[str, torch.Tensor]:
        """The model's state with the EMA's parameters in place of the trained ones."""
        ema = tr.get("ema")
        state = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        if ema is None:
            return state
        names = [n for n, _ in self.model.named_parameters()]
        for n, p in zip(names, ema.shadow_params):
            state[n] = p.detach().clone()
        return state

    def loss(self, model, images, qpos, actions, is_pad):
        cond = model.condition(images, qpos)
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.noise_scheduler.config.num_train_timesteps, (actions.shape[0],),
                          device=actions.device)
        noisy = self.noise_scheduler.add_noise(actions, noise, t)
        pred = model(noisy, t, cond)
        return {"loss": F.mse_loss(pred, noise)}

    def predict_normalised(self, images, qpos, generator: torch.Generator | None = None):
        """Reverse diffusion with the library's scheduler (``inference_diffusion_steps`` steps)."""
        c = self.config
        gen = generator or self.sample_gen
        sched = make_noise_scheduler(c)
        sched.set_timesteps(c.inference_diffusion_steps)
        cond = self.model.condition(images, qpos)
        x = torch.randn((qpos.shape[0], c.horizon, qpos.shape[1]), generator=gen).to(qpos.device)
        for t in sched.timesteps:
            eps = self.model(x, t.reshape(1).to(x.device), cond)
            x = sched.step(eps, t, x, generator=gen).prev_sample
        return x

    def load(self, checkpoints) -> None:
        super().load(checkpoints)
        self.sample_gen = torch.Generator().manual_seed(self.config.seed)

    def reset(self, env, obs, info) -> None:
        """The sampling noise restarts per episode from (seed, episode seed): an episode's actions
        do not depend on which episodes ran before it in the same process (sharded evaluations)."""
        super().reset(env, obs, info)
        ep = getattr(env, "episode_seed", None) or 0
        self.sample_gen = torch.Generator().manual_seed(self.config.seed * 1_000_003 + int(ep))

    @staticmethod
    def search_space(trial) -> dict[str, Any]:
        """Overrides for one Optuna trial (the paper tuned the action horizon among others)."""
        return {"lr": trial.suggest_float("lr", 3e-5, 3e-4, log=True),
                "horizon": trial.suggest_categorical("horizon", [16, 32, 64, 100]),
                "execute_steps": None,
                "ema_power": trial.suggest_categorical("ema_power", [0.666, 0.75]),
                "p_drop_attn": trial.suggest_categorical("p_drop_attn", [0.1, 0.3]),
                "crop_ratio": trial.suggest_categorical("crop_ratio", [0.9, 0.95, 1.0])}


@register
class DiffusionTransformerRunner(DiffusionPolicyRunner):
    """Diffusion Policy with the time-series diffusion transformer (``backbone: transformer``)."""
    name = "diffusion_policy_transformer"
    label = "Diffusion Policy (transformer)"
    config_cls = DiffusionTransformerConfig

    @classmethod
    def bench_rows(cls) -> list[BenchRow]:
        return [BenchRow("Diffusion Policy (transformer) cpu", kwargs={"profile": "cpu"})]
