"""Checkpoints: weights in safetensors (loading never executes pickled code) and a JSON header
with the method's name, the policy, the training step and the configuration.

A checkpoint's bytes are a function of its contents: safetensors writes the header's metadata in
an order that changes from process to process, so ``save_checkpoint`` writes it in sorted key
order (``canonical_bytes``); the same weights and header give the same file, and its SHA-256
(in a train record) shows that a rerun trained the same policy."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save

FORMAT = "voxactb-bench-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used here (another method's, corrupt, missing)."""


@dataclass(frozen=True)
class Checkpoint:
    policy: str     # "policy" for single-policy methods; "acting" / "stabilizing" / "left" / "right"
    step: int
    path: str


def save_checkpoint(path: str, state: dict[str, torch.Tensor], *, method: str, policy: str, step: int,
                    config: dict, training: dict | None = None) -> Checkpoint:
    """Atomic write (temporary file, then rename). ``training``: facts of the training a reader
    should see (its ``parameters``, :func:`trainable_parameters`; VoxAct-B: each demo's crop
    alpha), kept in the header and copied into the train stage's record."""
    from tasks.atomic import atomic_path
    meta = {"format": FORMAT, "method": method, "policy": policy, "step": str(step),
            "config": json.dumps(config, sort_keys=True, default=str),
            "training": json.dumps(training or {}, sort_keys=True, default=str)}
    blob = canonical_bytes(save({k: v.detach().contiguous().cpu() for k, v in state.items()}, metadata=meta))
    with atomic_path(path, suffix=".safetensors") as tmp:
        with open(tmp, "wb") as f:
            f.write(blob)
    return Checkpoint(policy=policy, step=step, path=path)


def trainable_parameters(module: torch.nn.Module) -> int:
    """The parameters a training updates (``requires_grad``): the figure a checkpoint's header
    states as ``training["parameters"]`` and the report's captions print beside the profile."""
    return int(sum(p.numel() for p in module.parameters() if p.requires_grad))


def canonical_bytes(blob: bytes) -> bytes:
    """Safetensors bytes with the header rewritten in one order: the metadata's keys sorted, the
    tensors' entries by their data offsets, padded to 8 bytes as safetensors pads; the data as it is."""
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8:8 + n])
    meta = header.pop("__metadata__", None)
    canon = {} if meta is None else {"__metadata__": dict(sorted(meta.items()))}
    canon.update(sorted(header.items(), key=lambda kv: (kv[1]["data_offsets"], kv[0])))
    text = json.dumps(canon, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + blob[8 + n:]


def read_header(path: str) -> dict:
    from safetensors import safe_open
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path!r} does not exist")
    try:
        with safe_open(path, framework="pt") as f:
            meta = f.metadata() or {}
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path!r} is not a readable safetensors file ({e})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path!r} was not written by this project")
    meta = dict(meta)
    meta["step"] = int(meta["step"])
    meta["config"] = json.loads(meta["config"])
    meta["training"] = json.loads(meta.get("training", "{}"))
    return meta


def saved_checkpoints(out_dir: str, policy: str, headers: dict[str, dict] | None = None) -> dict[int, str]:
    """{step: path} of the checkpoints of ``policy`` a training (perhaps still running) has saved in
    ``out_dir`` so far, read from their headers; a file being written (not yet renamed into place)
    or not a checkpoint is passed over. ``headers``: a cache {path: header} kept between calls."""
    headers = {} if headers is None else headers
    out = {}
    for f in sorted(os.listdir(out_dir)) if os.path.isdir(out_dir) else []:
        if not f.endswith(".safetensors") or f.startswith("."):
            continue
        p = os.path.join(out_dir, f)
        if p not in headers:
            try:
                headers[p] = read_header(p)
            except CheckpointError:
                continue
        if headers[p]["policy"] == policy:
            out[int(headers[p]["step"])] = p
    return out


def load_checkpoint(path: str, *, method: str, policy: str | None = None) -> tuple[dict[str, torch.Tensor], dict]:
    meta = read_header(path)
    if meta["method"] != method:
        raise CheckpointError(f"checkpoint {path!r} belongs to method {meta['method']!r}, not {method!r}")
    if policy is not None and meta["policy"] != policy:
        raise CheckpointError(f"checkpoint {path!r} holds the {meta['policy']!r} policy, not {policy!r}")
    try:
        state = load_file(path)
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path!r} is corrupt ({e})") from None
    return state, meta
