"""Diffusion Policy's networks (Chi et al., RSS 2023), written after the reference
implementation: the observation encoder (a ResNet per camera -> spatial softmax keypoints ->
linear, concatenated with proprioception), the 1-D temporal U-Net with FiLM conditioning
(``ConditionalUnet1D``) and the time-series diffusion transformer (``TransformerForDiffusion``:
an MLP over [time, observation] condition tokens and a causal pre-norm transformer decoder over the
noisy action sequence)."""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from methods.joint_chunk.common import STATE_DIM, ResNetEncoder


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        emb = math.log(10000) / (half - 1)
        emb = torch.exp(torch.arange(half, device=x.device) * -emb)
        emb = x.float()[:, None] * emb[None]
        return torch.cat([emb.sin(), emb.cos()], -1)


# ============================================================================ observations
class SpatialSoftmax(nn.Module):
    """Feature map (B, C, H, W) -> expected image coordinates of ``num_kp`` keypoints (B, 2 num_kp)."""

    def __init__(self, in_channels: int, num_kp: int):
        super().__init__()
        self.kp = nn.Conv2d(in_channels, num_kp, 1)
        self.num_kp = num_kp

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.kp(x)
        B, K, H, W = x.shape
        py, px = torch.meshgrid(torch.linspace(-1, 1, H, device=x.device), torch.linspace(-1, 1, W, device=x.device),
                                indexing="ij")
        att = F.softmax(x.reshape(B, K, H * W), -1)
        ex = (att * px.reshape(1, 1, -1)).sum(-1)
        ey = (att * py.reshape(1, 1, -1)).sum(-1)
        return torch.stack([ex, ey], -1).reshape(B, K * 2)


class ObsEncoder(nn.Module):
    """Images (B, ncam, 3, S, S) + normalised proprioception (B, 16) -> (B, ncam * feature_dim + 16)."""

    def __init__(self, cfg, n_cameras: int):
        super().__init__()
        self.backbones = nn.ModuleList(ResNetEncoder(cfg.backbone_depths, cfg.backbone_widths, cfg.backbone_norm,
                                                     cfg.backbone_path) for _ in range(n_cameras))
        self.pools = nn.ModuleList(SpatialSoftmax(b.out_channels, cfg.num_keypoints) for b in self.backbones)
        self.linears = nn.ModuleList(nn.Linear(2 * cfg.num_keypoints, cfg.feature_dim) for _ in range(n_cameras))
        self.out_dim = n_cameras * cfg.feature_dim + STATE_DIM

    def forward(self, images: torch.Tensor, qpos: torch.Tensor) -> torch.Tensor:
        feats = [lin(pool(bb(images[:, i]))) for i, (bb, pool, lin) in
                 enumerate(zip(self.backbones, self.pools, self.linears))]
        return torch.cat([*feats, qpos], -1)


# ============================================================================ U-Net
class Conv1dBlock(nn.Module):
    def __init__(self, inc: int, outc: int, k: int, n_groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(inc, outc, k, padding=k // 2), nn.GroupNorm(n_groups, outc), nn.Mish())

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; FiLM (per-channel scale and bias from the condition) between them."""

    def __init__(self, inc: int, outc: int, cond_dim: int, k: int = 3, n_groups: int = 8):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(inc, outc, k, n_groups), Conv1dBlock(outc, outc, k, n_groups)])
        self.out_channels = outc
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, outc * 2))
        self.residual_conv = nn.Conv1d(inc, outc, 1) if inc != outc else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        scale, bias = self.cond_encoder(cond).reshape(cond.shape[0], 2, self.out_channels, 1).unbind(1)
        out = self.blocks[1](scale * out + bias)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, input_dim: int, global_cond_dim: int, diffusion_step_embed_dim: int = 256,
                 down_dims=(256, 512, 1024), kernel_size: int = 5, n_groups: int = 8):
        super().__init__()
        all_dims = [input_dim, *down_dims]
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(),
                                                    nn.Linear(dsed * 4, dsed))
        cond_dim = dsed + global_cond_dim
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        mid = all_dims[-1]
        crb = lambda i, o: ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)  # noqa: E731
        self.mid_modules = nn.ModuleList([crb(mid, mid), crb(mid, mid)])
        self.down_modules = nn.ModuleList()
        for ind, (din, dout) in enumerate(in_out):
            last = ind >= len(in_out) - 1
            self.down_modules.append(nn.ModuleList([crb(din, dout), crb(dout, dout),
                                                    nn.Conv1d(dout, dout, 3, 2, 1) if not last else nn.Identity()]))
        self.up_modules = nn.ModuleList()
        for ind, (din, dout) in enumerate(reversed(in_out[1:])):
            last = ind >= len(in_out) - 1
            self.up_modules.append(nn.ModuleList([crb(dout * 2, din), crb(din, din),
                                                  nn.ConvTranspose1d(din, din, 4, 2, 1) if not last else nn.Identity()]))
        start = down_dims[0]
        self.final_conv = nn.Sequential(Conv1dBlock(start, start, kernel_size, n_groups), nn.Conv1d(start, input_dim, 1))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, input_dim), timestep (B,), cond (B, global_cond_dim) -> (B, T, input_dim)."""
        x = sample.moveaxis(-1, -2)
        g = torch.cat([self.diffusion_step_encoder(timestep.expand(sample.shape[0])), cond], -1)
        h = []
        for res, res2, down in self.down_modules:
            x = res2(res(x, g), g)
            h.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, g)
        for res, res2, up in self.up_modules:
            x = torch.cat([x, h.pop()], 1)
            x = up(res2(res(x, g), g))
        return self.final_conv(x).moveaxis(-1, -2)

    def param_groups(self, weight_decay: float):
        return [{"params": list(self.parameters()), "weight_decay": weight_decay}]


# ============================================================================ transformer
class TransformerForDiffusion(nn.Module):
    def __init__(self, input_dim: int, output_dim: int, horizon: int, n_obs_steps: int, cond_dim: int,
                 n_layer: int = 8, n_head: int = 4, n_emb: int = 256, p_drop_emb: float = 0.0,
                 p_drop_attn: float = 0.3, causal_attn: bool = True):
        super().__init__()
        T, T_cond = horizon, 1 + n_obs_steps
        self.input_emb = nn.Linear(input_dim, n_emb)
        self.pos_emb = nn.Parameter(torch.zeros(1, T, n_emb))
        self.drop = nn.Dropout(p_drop_emb)
        self.time_emb = SinusoidalPosEmb(n_emb)
        self.cond_obs_emb = nn.Linear(cond_dim, n_emb)
        self.cond_pos_emb = nn.Parameter(torch.zeros(1, T_cond, n_emb))
        self.encoder = nn.Sequential(nn.Linear(n_emb, 4 * n_emb), nn.Mish(), nn.Linear(4 * n_emb, n_emb))
        layer = nn.TransformerDecoderLayer(d_model=n_emb, nhead=n_head, dim_feedforward=4 * n_emb, dropout=p_drop_attn,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, num_layers=n_layer)
        if causal_attn:
            mask = torch.triu(torch.ones(T, T, dtype=torch.bool), diagonal=1)
            t, s = torch.meshgrid(torch.arange(T), torch.arange(T_cond), indexing="ij")
            mem = ~(t >= (s - 1))
            self.register_buffer("mask", torch.zeros(T, T).masked_fill(mask, float("-inf")), persistent=False)
            self.register_buffer("memory_mask", torch.zeros(T, T_cond).masked_fill(mem, float("-inf")), persistent=False)
        else:
            self.mask = self.memory_mask = None
        self.ln_f = nn.LayerNorm(n_emb)
        self.head = nn.Linear(n_emb, output_dim)
        self.apply(self._init_weights)
        nn.init.normal_(self.pos_emb, 0.0, 0.02)
        nn.init.normal_(self.cond_pos_emb, 0.0, 0.02)

    @staticmethod
    def _init_weights(m: nn.Module) -> None:
        if isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, 0.0, 0.02)
            if isinstance(m, nn.Linear) and m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.MultiheadAttention):
            for name in ("in_proj_weight", "q_proj_weight", "k_proj_weight", "v_proj_weight"):
                w = getattr(m, name)
                if w is not None:
                    nn.init.normal_(w, 0.0, 0.02)
            for name in ("in_proj_bias", "bias_k", "bias_v"):
                b = getattr(m, name)
                if b is not None:
                    nn.init.zeros_(b)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, input_dim), timestep (B,), cond (B, n_obs_steps, cond_dim)."""
        t_emb = self.time_emb(timestep.expand(sample.shape[0]))[:, None]
        c = torch.cat([t_emb, self.cond_obs_emb(cond)], 1)
        memory = self.encoder(self.drop(c + self.cond_pos_emb[:, : c.shape[1]]))
        x = self.drop(self.input_emb(sample) + self.pos_emb[:, : sample.shape[1]])
        x = self.decoder(tgt=x, memory=memory, tgt_mask=self.mask, memory_mask=self.memory_mask)
        return self.head(self.ln_f(x))

    def param_groups(self, weight_decay: float):
        """Chi et al.: decay the Linear / attention weights only (not biases, norms, position embeddings)."""
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            if p.dim() >= 2 and "pos_emb" not in name:
                decay.append(p)
            else:
                no_decay.append(p)
        return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


class DiffusionModel(nn.Module):
    """Observation encoder + noise-prediction network."""

    def __init__(self, cfg, n_cameras: int):
        super().__init__()
        self.obs_encoder = ObsEncoder(cfg, n_cameras)
        self.kind = cfg.backbone
        if cfg.backbone == "cnn":
            self.noise_net = ConditionalUnet1D(STATE_DIM, self.obs_encoder.out_dim, cfg.diffusion_step_embed_dim,
                                               cfg.down_dims, cfg.kernel_size, cfg.n_groups)
        else:
            self.noise_net = TransformerForDiffusion(STATE_DIM, STATE_DIM, cfg.horizon, 1, self.obs_encoder.out_dim,
                                                     cfg.n_layer, cfg.n_head, cfg.n_emb, cfg.p_drop_emb,
                                                     cfg.p_drop_attn, cfg.causal_attn)

    def condition(self, images: torch.Tensor, qpos: torch.Tensor) -> torch.Tensor:
        c = self.obs_encoder(images, qpos)
        return c if self.kind == "cnn" else c[:, None]

    def forward(self, sample, timestep, cond):
        return self.noise_net(sample, timestep, cond)
