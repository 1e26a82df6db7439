"""ACT's CVAE transformer (DETR-VAE of Zhao et al. 2023, as in the Mobile ALOHA repository).

- CVAE encoder (training only): a transformer encoder over [CLS, proprio, action chunk] with a
  sinusoid table; CLS -> (mu, logvar) of a ``latent_dim`` style variable; padded steps masked.
- Policy: a ResNet feature map per camera (shared backbone) -> 1x1 conv -> tokens with a 2-D sine
  position embedding; with a latent token and a proprioception token they form the input of a
  DETR transformer (post-norm, position embeddings added to queries and keys in every layer);
  ``chunk_size`` learned queries decode the action chunk.
- Loss: L1 over the non-padded steps + ``kl_weight`` * KL(q(z|a, s) || N(0, I)).
At inference z = 0.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from methods.joint_chunk.common import STATE_DIM, ResNetEncoder


def sinusoid_table(n: int, d: int) -> torch.Tensor:
    pos = torch.arange(n, dtype=torch.float64)[:, None]
    i = torch.arange(d, dtype=torch.float64)[None]
    angle = pos / torch.pow(10000.0, 2 * (i // 2) / d)
    table = torch.where(i % 2 == 0, torch.sin(angle), torch.cos(angle))
    return table.float()


def sine_pos_2d(h: int, w: int, d: int) -> torch.Tensor:
    """DETR's PositionEmbeddingSine (normalize=True) for an h x w map -> (h*w, d)."""
    npf = d // 2
    y = torch.arange(1, h + 1, dtype=torch.float32)[:, None].expand(h, w)
    x = torch.arange(1, w + 1, dtype=torch.float32)[None].expand(h, w)
    eps, scale = 1e-6, 2 * math.pi
    y, x = y / (h + eps) * scale, x / (w + eps) * scale
    dim_t = 10000.0 ** (2 * (torch.arange(npf) // 2).float() / npf)
    px, py = x[..., None] / dim_t, y[..., None] / dim_t
    px = torch.stack([px[..., 0::2].sin(), px[..., 1::2].cos()], -1).flatten(2)
    py = torch.stack([py[..., 0::2].sin(), py[..., 1::2].cos()], -1).flatten(2)
    return torch.cat([py, px], -1).reshape(h * w, d)


class EncoderLayer(nn.Module):
    def __init__(self, d: int, h: int, ff: int, dropout: float):
        super().__init__()
        self.attn = nn.MultiheadAttention(d, h, dropout=dropout, batch_first=True)
        self.lin1, self.lin2 = nn.Linear(d, ff), nn.Linear(ff, d)
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.drop, self.drop1, self.drop2 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, src, pos, key_padding_mask=None):
        q = k = src + pos
        src = self.norm1(src + self.drop1(self.attn(q, k, src, key_padding_mask=key_padding_mask, need_weights=False)[0]))
        return self.norm2(src + self.drop2(self.lin2(self.drop(F.relu(self.lin1(src))))))


class DecoderLayer(nn.Module):
    def __init__(self, d: int, h: int, ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, h, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, h, dropout=dropout, batch_first=True)
        self.lin1, self.lin2 = nn.Linear(d, ff), nn.Linear(ff, d)
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)
        self.drop1, self.drop2, self.drop3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, tgt, memory, pos, query_pos):
        q = k = tgt + query_pos
        tgt = self.norm1(tgt + self.drop1(self.self_attn(q, k, tgt, need_weights=False)[0]))
        tgt2 = self.cross_attn(tgt + query_pos, memory + pos, memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.drop2(tgt2))
        return self.norm3(tgt + self.drop3(self.lin2(self.drop(F.relu(self.lin1(tgt))))))


class Encoder(nn.Module):
    def __init__(self, n: int, d: int, h: int, ff: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(d, h, ff, dropout) for _ in range(n))

    def forward(self, src, pos, key_padding_mask=None):
        for layer in self.layers:
            src = layer(src, pos, key_padding_mask)
        return src


class Decoder(nn.Module):
    def __init__(self, n: int, d: int, h: int, ff: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(d, h, ff, dropout) for _ in range(n))
        self.norm = nn.LayerNorm(d)

    def forward(self, tgt, memory, pos, query_pos):
        for layer in self.layers:
            tgt = layer(tgt, memory, pos, query_pos)
        return self.norm(tgt)


def _xavier(module: nn.Module) -> None:
    for p in module.parameters():
        if p.dim() > 1:
            nn.init.xavier_uniform_(p)


class DETRVAE(nn.Module):
    def __init__(self, cfg, n_cameras: int):
        super().__init__()
        d = cfg.hidden_dim
        self.chunk, self.latent_dim, self.n_cameras = cfg.chunk_size, cfg.latent_dim, n_cameras
        self.backbone = ResNetEncoder(cfg.backbone_depths, cfg.backbone_widths, cfg.backbone_norm, cfg.backbone_path)
        self.input_proj = nn.Conv2d(self.backbone.out_channels, d, kernel_size=1)
        self.encoder = Encoder(cfg.enc_layers, d, cfg.nheads, cfg.dim_feedforward, cfg.dropout)
        self.decoder = Decoder(cfg.dec_layers, d, cfg.nheads, cfg.dim_feedforward, cfg.dropout)
        _xavier(self.encoder)
        _xavier(self.decoder)
        self.query_embed = nn.Embedding(cfg.chunk_size, d)
        self.input_proj_robot_state = nn.Linear(STATE_DIM, d)
        self.latent_out_proj = nn.Linear(cfg.latent_dim, d)
        self.additional_pos_embed = nn.Embedding(2, d)     # latent and proprio tokens
        self.action_head = nn.Linear(d, STATE_DIM)
        # CVAE encoder
        self.cvae_encoder = Encoder(cfg.enc_layers, d, cfg.nheads, cfg.dim_feedforward, cfg.dropout)
        _xavier(self.cvae_encoder)
        self.cls_embed = nn.Embedding(1, d)
        self.encoder_action_proj = nn.Linear(STATE_DIM, d)
        self.encoder_joint_proj = nn.Linear(STATE_DIM, d)
        self.latent_proj = nn.Linear(d, cfg.latent_dim * 2)
        self.register_buffer("pos_table", sinusoid_table(2 + cfg.chunk_size, d)[None], persistent=False)

    def encode_latent(self, qpos, actions, is_pad):
        B = qpos.shape[0]
        tokens = torch.cat([self.cls_embed.weight[None].expand(B, -1, -1), self.encoder_joint_proj(qpos)[:, None],
                            self.encoder_action_proj(actions)], 1)
        mask = torch.cat([torch.zeros(B, 2, dtype=torch.bool, device=qpos.device), is_pad], 1)
        out = self.cvae_encoder(tokens, self.pos_table.expand(B, -1, -1), key_padding_mask=mask)
        mu, logvar = self.latent_proj(out[:, 0]).chunk(2, -1)
        return mu, logvar

    def forward(self, images, qpos, actions=None, is_pad=None):
        """images (B, ncam, 3, S, S) normalised floats, qpos (B, 16) normalised; with actions
        (B, chunk, 16) and is_pad: training (returns a_hat, mu, logvar); without: z = 0."""
        B = qpos.shape[0]
        if actions is not None:
            mu, logvar = self.encode_latent(qpos, actions, is_pad)
            z = mu + torch.exp(logvar / 2) * torch.randn_like(mu)
        else:
            mu = logvar = None
            z = torch.zeros(B, self.latent_dim, device=qpos.device)
        feats = self.input_proj(self.backbone(images.flatten(0, 1)))          # (B*ncam, d, h, w)
        _, d, h, w = feats.shape
        img_tokens = feats.reshape(B, self.n_cameras, d, h * w).permute(0, 1, 3, 2).reshape(B, -1, d)
        img_pos = sine_pos_2d(h, w, d).to(feats.device).repeat(self.n_cameras, 1)
        src = torch.cat([self.latent_out_proj(z)[:, None], self.input_proj_robot_state(qpos)[:, None], img_tokens], 1)
        pos = torch.cat([self.additional_pos_embed.weight, img_pos], 0)[None].expand(B, -1, -1)
        memory = self.encoder(src, pos)
        query = self.query_embed.weight[None].expand(B, -1, -1)
        hs = self.decoder(torch.zeros_like(query), memory, pos, query)
        return self.action_head(hs), mu, logvar


def act_loss(a_hat, actions, is_pad, mu, logvar, kl_weight: float) -> dict[str, torch.Tensor]:
    l1 = (F.l1_loss(a_hat, actions, reduction="none") * (~is_pad)[..., None]).mean()
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(1).mean()
    return {"loss": l1 + kl_weight * kl, "l1": l1, "kl": kl}
