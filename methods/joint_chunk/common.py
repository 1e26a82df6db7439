"""What the joint-space baselines (ACT and Diffusion Policy) share: the demo dataset over joint
positions, normalisation with dataset statistics, the ResNet-18 image encoder (transformers'
``ResNetModel``; no torchvision), the image augmentation of the Mobile ALOHA repository (random
crop + resize, small rotation, colour jitter), chunked execution and the training loop
(checkpoints, CSV log, progress bar).

Vector layout of both the proprioception and the action (16 dims)::

    [left joint_positions (7), left gripper_open, right joint_positions (7), right gripper_open]

Both import these from here (the paper gives Diffusion Policy "the same image augmentation as ACT").
"""
from __future__ import annotations

import csv
import json
import math
import os
import resource
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from methods.checkpoint import Checkpoint
from methods.config import ConfigError
from tasks.demos import check_schema

ARMS = ("left", "right")
STATE_DIM = 16
RESNET18_DEPTHS = [2, 2, 2, 2]      # the image encoder both baselines use (ResNet-18)
RESNET18_WIDTHS = [64, 128, 256, 512]
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# ============================================================================ data
@dataclass
class JointDemos:
    """All frames of all episodes, in memory. ``images`` (N, ncam, 3, S, S) uint8; ``qpos`` and
    ``actions`` (N, 16) float32; ``ep_end[i]`` is one past the last frame of frame i's episode."""
    images: torch.Tensor
    qpos: torch.Tensor
    actions: torch.Tensor
    ep_start: torch.Tensor
    ep_end: torch.Tensor
    cameras: tuple[str, ...]
    episodes: int

    def __len__(self) -> int:
        return int(self.qpos.shape[0])

    def chunk(self, idx: torch.Tensor, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions idx .. idx+size-1 of each frame's episode, the last action repeated past the
        episode's end, and ``is_pad`` (B, size) marking those repeated steps."""
        offs = idx[:, None] + torch.arange(size)[None]
        last = (self.ep_end[idx] - 1)[:, None]
        is_pad = offs > last
        return self.actions[torch.minimum(offs, last)], is_pad


def state_vector(arms: dict) -> np.ndarray:
    """16-dim vector from an observation's ``arms`` (``ArmObs`` objects)."""
    out = []
    for a in ARMS:
        out.extend(np.asarray(arms[a].joint_positions, dtype=np.float64).tolist())
        out.append(float(arms[a].gripper_open))
    return np.asarray(out, dtype=np.float32)


def resize_images(x: torch.Tensor, size: int) -> torch.Tensor:
    """(..., 3, H, W) uint8 -> (..., 3, size, size) uint8 (bilinear, antialiased)."""
    if x.shape[-1] == size and x.shape[-2] == size:
        return x
    lead = x.shape[:-3]
    y = F.interpolate(x.reshape(-1, *x.shape[-3:]).float(), size=(size, size), mode="bilinear",
                      align_corners=False, antialias=True)
    return y.round().clamp(0, 255).to(torch.uint8).reshape(*lead, 3, size, size)


def load_joint_demos(paths: list[str], cameras: tuple[str, ...] | None, image_size: int) -> JointDemos:
    """Reads every episode of every HDF5 file (``tasks.demos`` layout). ``cameras`` None: the
    cameras of the first file."""
    import h5py
    if not paths:
        raise ValueError("no demo files given")
    imgs, qpos, acts, starts, ends = [], [], [], [], []
    n = 0
    episodes = 0
    for p in paths:
        if not os.path.isfile(p):
            raise FileNotFoundError(f"demo file {p!r} does not exist")
        with h5py.File(p, "r") as f:
            check_schema(f, p)
            file_cams = tuple(json.loads(f.attrs["cameras"])) if "cameras" in f.attrs else ()
            if cameras is None:
                cameras = file_cams
            for key in sorted(k for k in f.keys() if k.startswith("episode_")):
                g = f[key]
                missing = [c for c in cameras if f"cameras/{c}/rgb" not in g]
                if missing:
                    raise ValueError(f"cameras: {p!r} {key} has no camera {missing[0]!r} (it has {', '.join(g['cameras'].keys())})")
                T = g[f"arms/{ARMS[0]}/joint_positions"].shape[0]
                cam = [torch.from_numpy(g[f"cameras/{c}/rgb"][()]).permute(0, 3, 1, 2) for c in cameras]
                imgs.append(resize_images(torch.stack(cam, 1), image_size))
                q = np.concatenate([np.concatenate([g[f"arms/{a}/joint_positions"][()],
                                                    g[f"arms/{a}/gripper_open"][()][:, None]], 1) for a in ARMS], 1)
                u = np.concatenate([np.concatenate([g[f"actions/{a}/joint_positions"][()],
                                                    g[f"actions/{a}/gripper_open"][()][:, None]], 1) for a in ARMS], 1)
                qpos.append(torch.from_numpy(q.astype(np.float32)))
                acts.append(torch.from_numpy(u.astype(np.float32)))
                starts.append(torch.full((T,), n, dtype=torch.long))
                ends.append(torch.full((T,), n + T, dtype=torch.long))
                n += T
                episodes += 1
    if episodes == 0:
        raise ValueError(f"no episodes in {', '.join(paths)}")
    return JointDemos(torch.cat(imgs), torch.cat(qpos), torch.cat(acts), torch.cat(starts), torch.cat(ends),
                      tuple(cameras), episodes)


class Normalizer:
    """x_n = (x - offset) / scale. ``gaussian``: mean / std (ACT); ``minmax``: to [-1, 1]
    (Diffusion Policy). Scales below 1e-2 are raised to 1e-2 (constant dimensions)."""

    def __init__(self, offset: torch.Tensor, scale: torch.Tensor):
        self.offset, self.scale = offset.float(), scale.float()

    @classmethod
    def fit(cls, x: torch.Tensor, kind: str) -> "Normalizer":
        if kind == "gaussian":
            off, sc = x.mean(0), x.std(0)
        elif kind == "minmax":
            lo, hi = x.min(0).values, x.max(0).values
            off, sc = (hi + lo) / 2, (hi - lo) / 2
        else:
            raise ConfigError(f"normalization: unknown kind {kind!r}; known: gaussian, minmax")
        return cls(off, sc.clamp_min(1e-2))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset

    def state(self, prefix: str) -> dict[str, torch.Tensor]:
        return {f"{prefix}.offset": self.offset, f"{prefix}.scale": self.scale}

    @classmethod
    def from_state(cls, state: dict[str, torch.Tensor], prefix: str) -> "Normalizer":
        return cls(state[f"{prefix}.offset"], state[f"{prefix}.scale"])


# ============================================================================ images
def augment_images(x: torch.Tensor, gen: torch.Generator | None, *, train: bool, crop_ratio: float,
                   rotate_deg: float = 0.0, color_jitter: bool = False) -> torch.Tensor:
    """(B, ncam, 3, S, S) float in [0, 1] -> same shape. Training: a random crop of side
    ``crop_ratio * S`` resized back to S, a rotation in +-``rotate_deg`` and colour jitter
    (brightness 0.3, contrast 0.4, saturation 0.5), each image on its own (Mobile ALOHA's
    torchvision list, written with ``affine_grid``). Evaluation: the centre crop, resized."""
    if crop_ratio >= 1.0 and not (train and (rotate_deg or color_jitter)):
        return x
    B, C = x.shape[:2]
    flat = x.reshape(B * C, *x.shape[2:])
    n = flat.shape[0]
    r = torch.full((n,), float(crop_ratio))
    if train:
        u = torch.rand(n, 3, generator=gen)
        tx, ty = (u[:, 0] * 2 - 1) * (1 - r), (u[:, 1] * 2 - 1) * (1 - r)
        ang = (u[:, 2] * 2 - 1) * math.radians(rotate_deg)
    else:
        tx = ty = ang = torch.zeros(n)
    cos, sin = torch.cos(ang) * r, torch.sin(ang) * r
    theta = torch.stack([torch.stack([cos, -sin, tx], 1), torch.stack([sin, cos, ty], 1)], 1)
    grid = F.affine_grid(theta, list(flat.shape), align_corners=False)
    out = F.grid_sample(flat, grid, mode="bilinear", padding_mode="border", align_corners=False)
    if train and color_jitter:
        f = torch.rand(n, 3, generator=gen)
        b = (0.7 + 0.6 * f[:, 0]).view(n, 1, 1, 1)
        c = (0.6 + 0.8 * f[:, 1]).view(n, 1, 1, 1)
        s = (0.5 + 1.0 * f[:, 2]).view(n, 1, 1, 1)
        out = (out * b).clamp(0, 1)
        gray = (0.299 * out[:, 0:1] + 0.587 * out[:, 1:2] + 0.114 * out[:, 2:3])
        out = ((out - gray.mean((2, 3), keepdim=True)) * c + gray.mean((2, 3), keepdim=True)).clamp(0, 1)
        gray = (0.299 * out[:, 0:1] + 0.587 * out[:, 1:2] + 0.114 * out[:, 2:3])
        out = (gray + (out - gray) * s).clamp(0, 1)
    return out.reshape(x.shape)


def imagenet_normalize(x: torch.Tensor) -> torch.Tensor:
    m = torch.tensor(IMAGENET_MEAN, dtype=x.dtype).view(3, 1, 1)
    s = torch.tensor(IMAGENET_STD, dtype=x.dtype).view(3, 1, 1)
    return (x - m) / s


def _replace_batchnorm(module: nn.Module) -> None:
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            c = child.num_features
            setattr(module, name, nn.GroupNorm(max(1, c // 16), c))
        else:
            _replace_batchnorm(child)


class ResNetEncoder(nn.Module):
    """transformers' ResNet (ResNet-18 with the paper profile: depths [2,2,2,2], widths
    [64,128,256,512], basic blocks) -> the last feature map (B, widths[-1], S/32, S/32).
    ``norm="group"`` swaps BatchNorm for GroupNorm (Diffusion Policy's choice; with random
    initialisation and EMA it trains more stably). ``pretrained_path``: a local directory loaded
    with ``from_pretrained(local_files_only=True)``."""

    def __init__(self, depths: list[int], widths: list[int], norm: str = "group",
                 pretrained_path: str | None = None, key: str = "backbone_path"):
        super().__init__()
        from transformers import ResNetConfig, ResNetModel
        if norm not in ("group", "batch"):
            raise ConfigError(f"backbone_norm: unknown norm {norm!r}; known: group, batch")
        if pretrained_path:
            if not os.path.isdir(pretrained_path):
                raise ConfigError(f"{key}: {pretrained_path!r} is not a directory holding a pretrained ResNet")
            self.net = ResNetModel.from_pretrained(pretrained_path, local_files_only=True)
        else:
            if len(depths) != len(widths):
                raise ConfigError("backbone_depths: needs as many entries as backbone_widths")
            cfg = ResNetConfig(num_channels=3, embedding_size=widths[0], hidden_sizes=list(widths), depths=list(depths),
                               layer_type="basic", hidden_act="relu", downsample_in_first_stage=False)
            self.net = ResNetModel(cfg)
        self.net.pooler = nn.Identity()
        if norm == "group":
            _replace_batchnorm(self.net)
        self.out_channels = int(self.net.config.hidden_sizes[-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(pixel_values=x).last_hidden_state


# ============================================================================ acting
def joint_action(vec: np.ndarray) -> dict:
    from tasks.types import JointAction
    v = np.asarray(vec, dtype=np.float64)
    return {"left": JointAction(v[0:7].copy(), float(np.clip(v[7], 0.0, 1.0))),
            "right": JointAction(v[8:15].copy(), float(np.clip(v[15], 0.0, 1.0)))}


def observation_tensors(obs, cameras: tuple[str, ...], image_size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """An ``Observation`` -> images (1, ncam, 3, S, S) uint8 and state (1, 16) float32."""
    missing = [c for c in cameras if c not in obs.cameras]
    if missing:
        raise ValueError(f"the policy was trained on camera {missing[0]!r}, which this env does not render "
                         f"(it has {', '.join(obs.cameras)})")
    img = torch.stack([torch.from_numpy(np.ascontiguousarray(obs.cameras[c].rgb)).permute(2, 0, 1) for c in cameras])
    return resize_images(img, image_size)[None], torch.from_numpy(state_vector(obs.arms))[None]


class ChunkExecutor:
    """Chunked execution: run the first ``execute_steps`` actions of a predicted chunk, then
    re-plan. With ``temporal_agg`` (ACT's temporal ensembling) a chunk is predicted every step
    and the actions for the current step are averaged with weights exp(-k i), i = age."""

    def __init__(self, execute_steps: int, temporal_agg: bool = False, k: float = 0.01):
        self.execute_steps, self.temporal_agg, self.k = int(execute_steps), bool(temporal_agg), k
        self.reset()

    def reset(self) -> None:
        self.queue: list[np.ndarray] = []
        self.history: list[tuple[int, np.ndarray]] = []
        self.t = 0

    def next(self, predict: Callable[[], np.ndarray]) -> np.ndarray:
        if self.temporal_agg:
            chunk = predict()
            self.history.append((self.t, chunk))
            self.history = [(t0, c) for t0, c in self.history if self.t - t0 < len(c)]
            acts = np.stack([c[self.t - t0] for t0, c in self.history])       # oldest first
            w = np.exp(-self.k * np.arange(len(acts)))
            out = (acts * (w / w.sum())[:, None]).sum(0)
        else:
            if not self.queue:
                chunk = predict()
                self.queue = list(chunk[: max(1, self.execute_steps)])
            out = self.queue.pop(0)
        self.t += 1
        return out


# ============================================================================ training
def seed_everything(seed: int) -> torch.Generator:
    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))
    g = torch.Generator()
    g.manual_seed(seed)
    return g


class TrainLog:
    """CSV training log (step + loss terms), flushed as it goes."""

    def __init__(self, path: str, fields: list[str], append: bool = False):
        self.f = open(path, "a" if append else "w", newline="")
        self.w = csv.writer(self.f)
        self.fields = fields
        if not append:
            self.w.writerow(["step", *fields])
            self.f.flush()

    def row(self, step: int, values: dict[str, float]) -> None:
        self.w.writerow([step, *[f"{values.get(k, float('nan')):.6g}" for k in self.fields]])
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def train_loop(*, steps: int, checkpoint_every: int, log_every: int, out_dir: str, log_path: str, desc: str,
               step_fn: Callable[[int], dict[str, float]], save_fn: Callable[[int], Checkpoint],
               fields: list[str], progress: bool = True, policy: str = "policy", start_step: int = 0,
               checkpoints: list[Checkpoint] | None = None,
               after_step: Callable[[int, list[Checkpoint], bool], None] | None = None) -> list[Checkpoint]:
    """Runs ``step_fn(step)`` for steps ``start_step`` + 1..``steps`` (it returns the step's loss
    terms), writes them to the CSV ``log_path`` (``Runner.train_log_path``) and the same values as TensorBoard scalars
    (``out_dir/tensorboard/<policy>/``), and saves via ``save_fn`` every ``checkpoint_every`` steps
    and at the end; after each step it calls ``after_step(step, checkpoints so far, whether this
    step saved one)`` (where the resume file is written, ``methods/resume.py``). A
    resumed loop (``start_step`` > 0, ``checkpoints`` those saved before it) keeps the log's rows
    up to ``start_step`` and appends to them."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    from methods.resume import trim_csv_log
    os.makedirs(out_dir, exist_ok=True)
    log = TrainLog(log_path, fields, append=start_step > 0 and trim_csv_log(log_path, start_step))
    tb = SummaryWriter(os.path.join(out_dir, "tensorboard", policy), purge_step=start_step + 1 if start_step else None)
    ckpts: list[Checkpoint] = list(checkpoints or [])
    bar = tqdm(range(start_step + 1, steps + 1), desc=desc, unit="step", disable=not progress, file=sys.stderr,
               initial=start_step, total=steps)
    try:
        for step in bar:
            vals = step_fn(step)
            if step % max(1, log_every) == 0 or step == 1 or step == steps:
                log.row(step, vals)
                for k in fields:
                    if k in vals:
                        tb.add_scalar(k if k == "lr" else f"loss/{k}", float(vals[k]), step)
                bar.set_postfix(loss=f"{vals['loss']:.4f}")
            saved = False
            if (checkpoint_every > 0 and step % checkpoint_every == 0) or step == steps:
                if not ckpts or ckpts[-1].step != step:
                    ckpts.append(save_fn(step))
                    saved = True
            if after_step is not None:
                after_step(step, ckpts, saved)
    finally:
        log.close()
        tb.close()
        bar.close()
    return ckpts


def peak_rss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024.0 if sys.platform != "darwin" else r / 2**20


def synthetic_demos(n_frames: int, cameras: int, image_size: int, episode_len: int = 100, seed: int = 0) -> JointDemos:
    """Random frames of the right shapes, for timing (``bench_train``) without a simulator."""
    g = torch.Generator().manual_seed(seed)
    imgs = torch.randint(0, 256, (n_frames, cameras, 3, image_size, image_size), generator=g, dtype=torch.uint8)
    q = torch.randn(n_frames, STATE_DIM, generator=g)
    a = torch.randn(n_frames, STATE_DIM, generator=g)
    idx = torch.arange(n_frames)
    start = (idx // episode_len) * episode_len
    end = torch.clamp(start + episode_len, max=n_frames)
    return JointDemos(imgs, q, a, start, end, tuple(f"cam{i}" for i in range(cameras)), int(math.ceil(n_frames / episode_len)))


def timed(fn: Callable[[], Any], n: int, warmup: int = 1) -> float:
    """Seconds per call, the mean of ``n`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / max(1, n)
