"""The ACT runner (registered as ``act``)."""
from __future__ import annotations

from typing import Any

import torch

from methods.joint_chunk.runner import JointChunkRunner
from methods.act.config import ACTConfig
from methods.act.model import DETRVAE, act_loss
from methods.runner import BenchRow, register


@register
class ACTRunner(JointChunkRunner):
    """Action Chunking with Transformers over both arms' joint positions (7 joints + gripper each):
    predicts ``chunk_size`` joint targets, executes ``execute_steps`` of them (default the whole
    chunk: temporal aggregation off, as the paper found best), re-plans."""
    name = "act"
    label = "ACT w/Transformers"
    config_cls = ACTConfig
    norm_kind = "gaussian"
    log_fields = ["loss", "l1", "kl"]

    @classmethod
    def bench_rows(cls) -> list[BenchRow]:
        return [BenchRow("ACT cpu", kwargs={"profile": "cpu"}),
                BenchRow("ACT paper", kwargs={"profile": "paper", "iterations": 2}, paper_size=True),
                BenchRow("ACT", kind="video", kwargs={"image_size": 32, "max_steps": 100})]

    @property
    def horizon(self) -> int:
        return self.config.chunk_size

    @property
    def execute_steps(self) -> int:
        return self.config.execute_steps or self.config.chunk_size

    def build_model(self, n_cameras: int) -> torch.nn.Module:
        return DETRVAE(self.config, n_cameras)

    def make_training(self, model) -> dict[str, Any]:
        c = self.config
        bb = [p for n, p in model.named_parameters() if n.startswith("backbone.") and p.requires_grad]
        rest = [p for n, p in model.named_parameters() if not n.startswith("backbone.") and p.requires_grad]
        opt = torch.optim.AdamW([{"params": rest}, {"params": bb, "lr": c.lr_backbone or c.lr}], lr=c.lr,
                                weight_decay=c.weight_decay)
        return {"optimizer": opt, "scheduler": None, "ema": None}

    def loss(self, model, images, qpos, actions, is_pad):
        a_hat, mu, logvar = model(images, qpos, actions, is_pad)
        return act_loss(a_hat, actions, is_pad, mu, logvar, self.config.kl_weight)

    def predict_normalised(self, images, qpos):
        return self.model(images, qpos)[0]

    @staticmethod
    def search_space(trial) -> dict[str, Any]:
        """Overrides for one Optuna trial (the paper tuned chunk size among others)."""
        return {"lr": trial.suggest_float("lr", 1e-5, 3e-4, log=True),
                "chunk_size": trial.suggest_categorical("chunk_size", [20, 50, 100]),
                "kl_weight": trial.suggest_categorical("kl_weight", [1.0, 10.0, 100.0]),
                "dropout": trial.suggest_categorical("dropout", [0.0, 0.1]),
                "temporal_agg": trial.suggest_categorical("temporal_agg", [False, True])}
