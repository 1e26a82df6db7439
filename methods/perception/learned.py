"""A detector learned from the training scenes (``detector: learned``): no ground truth at test time.

The paper's OWL-ViT + SAM cannot be downloaded here, and the simulator stand-ins (``sim_mask``)
read the renderer's instance mask. This detector is a small segmentation network (a four-level
U-Net in plain torch) over a camera's RGB-D image, trained on renders of the *training split's*
scenes with the simulator's instance masks as labels (ground truth at training time only, as any
labelled data set): every camera at the episode's start and every ``every`` control steps while
the scripted expert runs, so the objects are seen under the arms, half-opened and lifted, in the
colours the split draws. At validation and test it sees pixels only (``rgb`` and ``depth``, never
``seg`` or the ``stand_in`` channel); the mask of the queried class's largest connected region
then goes through the same centroid and front-face estimates as every other detector
(:meth:`methods.perception.detection.Detector._from_mask`).

``python -m harness detector train --task T --episodes N --out DIR`` writes ``DIR/detector.pt``
(weights, classes, the training data's size and spec) and ``DIR/record.json``; the detector loads
it from ``learned_path``. Training is seeded (same data, seed and thread count -> the same weights).
"""
from __future__ import annotations

import functools
import json
import os
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage
from torch import nn
from torch.nn import functional as F

from .detection import LEARNED_NAMES, QUERY_TO_BODY, Detector, DetectorConfigError, box_to_mask, mask_to_box

__all__ = ["SegNet", "TrainSpec", "LearnedDetector", "LearnedBoxDetector", "LEARNED_NAMES", "detector_slots",
           "trained_slots", "slot_train_spec", "with_learned_path", "TRAIN_FIELDS", "render_scenes", "train_detector",
           "save_detector", "load_detector_file", "rgbd_input", "training_tags", "FORMAT"]

FORMAT = "learned_detector/1"
#: the code version of a trained detector (rendering, network, training): a sweep's detector stage
#: id holds it, so a change that alters the weights trains them again
VERSION = 1
CAMERAS = ("front", "left_wrist", "right_wrist")
#: depth (m) is scaled by this before it enters the network
DEPTH_SCALE = 1.0 / 3.0
#: the resume file's policy name (``detector_resume.pt``)
RESUME_POLICY = "detector"


def rgbd_input(cam) -> np.ndarray:
    """(4, H, W) float32: RGB in [0, 1] and the scaled depth (0 where invalid). Pixels only."""
    rgb = np.asarray(cam.rgb, np.float32)
    if rgb.max() > 1.5:
        rgb = rgb / 255.0
    d = np.asarray(cam.depth, np.float32)
    d = np.where(np.isfinite(d) & (d > 0) & (d < 4.0), d, 0.0) * DEPTH_SCALE
    return np.concatenate([rgb.transpose(2, 0, 1), d[None]], 0).astype(np.float32)


# ------------------------------------------------------------------ the network
def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.GroupNorm(4, cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.GroupNorm(4, cout), nn.ReLU(inplace=True))


class SegNet(nn.Module):
    """A four-level U-Net: RGB-D (4, H, W) -> logits (n_classes + 1, H, W), class 0 background.
    It runs on the image average-pooled by ``factor`` (CPU cost: 0.33 s a training step of 8 at
    64 px, 1.27 s at 128 px, one thread) and its logits are upsampled back; H / factor and
    W / factor must be multiples of 8."""

    def __init__(self, n_classes: int, width: int = 16, factor: int = 2):
        super().__init__()
        self.factor = int(factor)
        w = width
        self.enc = nn.ModuleList([_block(4, w), _block(w, 2 * w), _block(2 * w, 4 * w), _block(4 * w, 8 * w)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(8 * w, 4 * w, 2, stride=2), nn.ConvTranspose2d(4 * w, 2 * w, 2, stride=2),
                                 nn.ConvTranspose2d(2 * w, w, 2, stride=2)])
        self.dec = nn.ModuleList([_block(8 * w, 4 * w), _block(4 * w, 2 * w), _block(2 * w, w)])
        self.head = nn.Conv2d(w, n_classes + 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        if self.factor > 1:
            x = F.avg_pool2d(x, self.factor)
        skips = []
        for i, enc in enumerate(self.enc):
            x = enc(x)
            if i < len(self.enc) - 1:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for up, dec in zip(self.up, self.dec):
            x = dec(torch.cat([up(x), skips.pop()], 1))
        x = self.head(x)
        return F.interpolate(x, size=size, mode="bilinear", align_corners=False) if self.factor > 1 else x


# ------------------------------------------------------------------ the training data
@dataclass
class TrainSpec:
    """What a detector is trained on and how (its identity: the file's ``spec``)."""
    task: str
    episodes: int = 20            # training-split episodes rendered (seeds episode_seed("train", i))
    every: int = 60               # a frame every this many control steps while the expert runs
    image_size: int = 128
    factor: int = 2               # the network sees the image average-pooled by this
    steps: int = 1000
    batch_size: int = 8
    lr: float = 2e-3
    width: int = 16
    seed: int = 0
    sim: str = "pybullet"
    # the scenes' appearance: None the task's default (the training split's scenes), "random" each
    # episode's own draw over the task's appearances (the new-appearances variation), or one name
    appearance: str | None = None

    def __post_init__(self):
        from tasks.registry import TASK_NAMES
        if self.task not in TASK_NAMES:
            raise DetectorConfigError(f"task: unknown task {self.task!r}; known: {', '.join(TASK_NAMES)}")
        for k in ("episodes", "every", "steps", "batch_size", "width", "factor"):
            if int(getattr(self, k)) <= 0:
                raise DetectorConfigError(f"{k}: must be positive, got {getattr(self, k)}")
        if self.image_size % (8 * self.factor):
            raise DetectorConfigError(f"image_size: a multiple of 8 x factor ({8 * self.factor}), got {self.image_size}")
        if self.width % 4:
            raise DetectorConfigError(f"width: a multiple of 4, got {self.width}")
        if self.appearance is not None:
            from tasks.registry import get_task
            known = get_task(self.task).appearances
            if self.appearance not in (*known, "random"):
                raise DetectorConfigError(f"appearance: unknown appearance {self.appearance!r} for {self.task}; known: "
                                          f"{', '.join(known)}, random")


def render_scenes(spec: TrainSpec, progress=None) -> dict:
    """Renders of the training split's scenes: ``{"x": (N, 4, H, W) float32, "y": (N, H, W) uint8,
    "classes": [body names], "frames", "episodes"}``; the labels are the renderer's instance masks
    (training data only)."""
    from tasks.base import episode_seed
    from tasks.env import BimanualEnv, run_expert
    xs, ys, classes, frames = [], [], None, 0
    for i in range(spec.episodes):
        env = BimanualEnv(spec.task, image_size=spec.image_size, sim=spec.sim,
                          **({"appearance": spec.appearance} if spec.appearance else {}))
        try:
            obs, _ = env.reset(seed=episode_seed("train", i))
            ids = dict(env.stand_in.object_ids)        # labels: the training data's ground truth
            if classes is None:
                classes = sorted(ids)
            lut = [(k + 1, ids[name]) for k, name in enumerate(classes)]

            def grab(o):
                nonlocal frames
                frames += 1
                for c in CAMERAS:
                    cam = o.cameras[c]
                    seg = np.asarray(cam.seg)
                    y = np.zeros(seg.shape, np.uint8)
                    for k, sid in lut:
                        y[seg == sid] = k
                    xs.append(rgbd_input(cam))
                    ys.append(y)

            grab(obs)
            count = [0]

            def on_step(scene, targets):
                count[0] += 1
                if count[0] % spec.every == 0:
                    grab(env.observe())

            if env.pending_replacement:
                env.replace_after_roles()
            run_expert(env, on_step=on_step)
        finally:
            env.close()
        if progress:
            progress(f"rendered episode {i + 1}/{spec.episodes}: {frames} frames, {len(xs)} images")
    return {"x": np.stack(xs), "y": np.stack(ys), "classes": classes, "frames": frames, "episodes": spec.episodes}


def train_detector(spec: TrainSpec, out_dir: str | os.PathLike, progress=None, resume: bool = False,
                   stop_after: int | None = None) -> dict | None:
    """Renders, trains and writes ``out_dir/detector.pt`` and ``out_dir/record.json`` (written to
    a temporary name, then renamed). Returns the record.

    ``resume``: a training of this spec stopped in ``out_dir`` goes on from its resume file
    (``detector_resume.pt``, :mod:`methods.resume`'s format: written every ``RESUME_EVERY_S`` and
    when ``stop_after`` stops it); the scenes are rendered again (seeded: the same images), and the
    steps after the resume point are those an uninterrupted training takes, so the weights are the
    same bit for bit. ``stop_after`` N: stop after step N with a resume file written, returning
    None (what a stopped sweep leaves behind)."""
    from methods import resume as resuming
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = render_scenes(spec, progress)
    t_render = time.perf_counter() - t0
    x, y, classes = torch.from_numpy(data["x"]), torch.from_numpy(data["y"].astype(np.int64)), data["classes"]
    torch.manual_seed(spec.seed)
    rng = np.random.default_rng(spec.seed)
    torch.set_num_threads(1)                          # one thread: the same weights on every machine of a kind
    net = SegNet(len(classes), spec.width, spec.factor)
    opt = torch.optim.AdamW(net.parameters(), lr=spec.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=spec.lr, total_steps=spec.steps, pct_start=0.1)
    freq = torch.bincount(y.flatten(), minlength=len(classes) + 1).double()
    weight = (freq.sum() / freq.clamp(min=1)).sqrt()
    weight = (weight / weight[0]).float()             # background 1; rare classes up to sqrt(1/share)
    objects = {"net": net, "opt": opt, "sched": sched}
    start, resumed_at, losses = 0, [], []
    doc = resuming.load(str(out), RESUME_POLICY, asdict(spec)) if resume else None
    if doc is not None:
        start, _, resumed_at = resuming.restore(doc, objects, {"rng": rng})
        losses = [float(v) for v in doc["states"]["losses"]]
        if progress:
            progress(f"resumed after step {start}/{spec.steps}")
    schedule = resuming.Schedule(spec.steps)
    t1 = time.perf_counter()
    net.train()
    for step in range(start, spec.steps):
        idx = torch.from_numpy(rng.integers(0, len(x), spec.batch_size))
        xb, yb = x[idx].clone(), y[idx]
        gain = torch.from_numpy(rng.uniform(0.75, 1.25, (spec.batch_size, 1, 1, 1)).astype(np.float32))
        shift = torch.from_numpy(rng.uniform(-0.1, 0.1, (spec.batch_size, 3, 1, 1)).astype(np.float32))
        xb[:, :3] = (xb[:, :3] * gain + shift).clamp(0, 1)       # lighting and colour jitter
        if rng.random() < 0.5:
            xb, yb = xb.flip(-1), yb.flip(-1)
        loss = F.cross_entropy(net(xb), yb, weight=weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if progress and ((step + 1) % 100 == 0 or step + 1 == spec.steps):
            progress(f"step {step + 1}/{spec.steps}: loss {np.mean(losses[-100:]):.4f}")
        stopping = stop_after is not None and step + 1 >= stop_after and step + 1 < spec.steps
        if stopping or (resume and schedule.due(step + 1, False)):
            states = {k: o.state_dict() for k, o in objects.items()}
            states["losses"] = torch.tensor(losses, dtype=torch.float64)
            resuming.save(str(out), RESUME_POLICY, step + 1, config=asdict(spec), states=states,
                          generators={"rng": rng}, checkpoints=[], resumed_at=resumed_at)
        if stopping:
            return None
    t_train = time.perf_counter() - t1
    net.eval()
    with torch.no_grad():
        pred = torch.cat([net(x[i:i + 32]).argmax(1) for i in range(0, len(x), 32)])
    iou = {}
    for k, name in enumerate(classes, 1):
        inter = int(((pred == k) & (y == k)).sum())
        union = int(((pred == k) | (y == k)).sum())
        iou[name] = inter / union if union else float("nan")
    record = {"format": FORMAT, "spec": asdict(spec), "classes": classes, "images": int(len(x)),
              "frames": int(data["frames"]), "episodes": int(data["episodes"]), "cameras": list(CAMERAS),
              "parameters": int(sum(p.numel() for p in net.parameters())),
              "final_loss": float(np.mean(losses[-100:])), "train_iou": iou,
              "render_s": round(t_render, 1), "train_s": round(t_train, 1), "trained_steps": spec.steps - start,
              "resumed_at": resumed_at, "torch_threads": torch.get_num_threads(), "torch": torch.__version__}
    save_detector(out, net, spec, classes, {k: record[k] for k in ("images", "frames", "episodes", "final_loss")})
    tmp = out / f".record.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, out / "record.json")
    resuming.finish(str(out), RESUME_POLICY)
    return record


def save_detector(out_dir, net: SegNet, spec: TrainSpec, classes: list[str], training: dict) -> Path:
    """``out_dir/detector.pt`` (written to a temporary name, then renamed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".detector.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:      # a file object: the archive's inner name never holds the temporary name
        torch.save({"format": FORMAT, "spec": asdict(spec), "classes": list(classes), "width": spec.width,
                    "factor": spec.factor, "training": dict(training), "state_dict": net.state_dict()}, f)
    os.replace(tmp, out / "detector.pt")
    return out / "detector.pt"


def load_detector_file(path) -> dict:
    """The trained detector's file (``path``: it or its folder), read once per file version."""
    p = Path(os.fspath(path))
    if p.is_dir():
        p = p / "detector.pt"
    if not p.is_file():
        raise DetectorConfigError(f"learned_path: no trained detector at {path} (train one: python -m harness "
                                  f"detector train --task TASK --out DIR)")
    st = p.stat()
    return _read_detector_file(str(p.resolve()), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _read_detector_file(p: str, mtime_ns: int, size: int) -> dict:
    """(``mtime_ns`` and ``size`` key the cache: a file trained again is read again.)"""
    p = Path(p)
    ck = torch.load(p, map_location="cpu", weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise DetectorConfigError(f"learned_path: {p} is not a {FORMAT} file")
    return ck


def training_tags(detector_config: dict) -> dict:
    """What a record's tags say about a learned detector: its training data's size and spec (a
    config that names its training by ``train`` and no file yet, as a sweep's plan does before its
    detector stage has run: the spec it asks for)."""
    if detector_config.get("learned_path") is None:
        spec = {**{f.name: f.default for f in fields(TrainSpec)}, **dict(detector_config.get("train") or {})}
        return {"episodes": int(spec["episodes"]), "steps": int(spec["steps"]), "planned": True}
    ck = load_detector_file(detector_config.get("learned_path"))
    t, spec = ck["training"], ck["spec"]
    return {"task": spec["task"], "episodes": int(t["episodes"]), "frames": int(t["frames"]), "images": int(t["images"]),
            "steps": int(spec["steps"]), "image_size": int(spec["image_size"])}


#: the fields of a ``train`` entry (a sweep's detector stage: the TrainSpec less the task and the
#: simulator, which come from the cell)
TRAIN_FIELDS = tuple(k for k in TrainSpec.__dataclass_fields__ if k not in ("task", "sim"))


def detector_slots(config: dict) -> list[tuple[str, str]]:
    """The (name field, config field) pairs of a method config that name a detector:
    ``detector`` / ``detector_config``, ``test_detector`` / ``test_detector_config``, ..."""
    return [(k, f"{k}_config") for k in sorted(config)
            if k.endswith("detector") and isinstance(config.get(f"{k}_config"), dict)]


def trained_slots(config: dict) -> list[str]:
    """The name fields of ``config`` whose detector is a learned one to be trained by a sweep's
    detector stage: ``learned`` or ``learned_box`` with no ``learned_path`` in its config."""
    out = []
    for name, conf in detector_slots(config):
        if config.get(name) in LEARNED_NAMES and (config.get(conf) or {}).get("learned_path") is None:
            out.append(name)
    return out


def slot_train_spec(config: dict, slot: str, task: str, sim: str, image_size: int,
                    appearance: str | None = None) -> dict:
    """The TrainSpec (as a dict) the detector of ``slot`` asks for on ``task``: its config's
    ``train`` entry over the defaults, at the cell's simulator, image size and appearance (the
    training demos': a new-appearances cell's detector sees every appearance) unless it says."""
    train = dict((config.get(f"{slot}_config") or {}).get("train") or {})
    bad = sorted(set(train) - set(TRAIN_FIELDS))
    if bad:
        raise DetectorConfigError(f"{slot}_config.train.{bad[0]}: not a training field of the learned detector "
                                  f"(known: {', '.join(TRAIN_FIELDS)})")
    try:
        spec = TrainSpec(**{"image_size": int(image_size), "appearance": appearance, **train, "task": task, "sim": sim})
    except DetectorConfigError as e:
        field, _, msg = str(e).partition(": ")
        raise DetectorConfigError(f"{slot}_config.train.{field}: {msg}") from None
    except TypeError as e:
        raise DetectorConfigError(f"{slot}_config.train: {e}") from None
    return asdict(spec)


def with_learned_path(config: dict, slots: list[str], path: str) -> dict:
    """``config`` with ``learned_path`` set in the detector config of each slot."""
    out = dict(config)
    for slot in slots:
        out[f"{slot}_config"] = {**(out.get(f"{slot}_config") or {}), "learned_path": str(path)}
    return out


# ------------------------------------------------------------------ the detector
class LearnedDetector(Detector):
    """The trained network's mask of the queried object on this camera's RGB-D image."""
    name = "learned"

    box = False                 # learned_box: the points inside the mask's bounding box (no SAM)

    def __init__(self, learned_path=None, device: str = "cpu", train=None, **kw):
        super().__init__(**kw)
        if learned_path is None:
            why = (" (its train entry is a sweep's detector stage: run it through harness sweep, or train one "
                   "with python -m harness detector train and give its folder)" if train is not None else "")
            raise DetectorConfigError(f"learned_path: the learned detector needs its trained file (learned_path){why}")
        ck = load_detector_file(learned_path)
        self.classes = list(ck["classes"])
        self.spec = dict(ck["spec"])
        self.training = dict(ck["training"])
        self.net = SegNet(len(self.classes), int(ck["width"]), int(ck["factor"]))
        self.net.load_state_dict(ck["state_dict"])
        self.net.eval().to(device)
        self.device = device

    def _class(self, query: str, target: str | None) -> int:
        if target is not None and target in self.classes:
            return self.classes.index(target) + 1
        q = (query or "").lower()
        for key in sorted(QUERY_TO_BODY, key=len, reverse=True):
            if key in q and QUERY_TO_BODY[key] in self.classes:
                return self.classes.index(QUERY_TO_BODY[key]) + 1
        for name in self.classes:
            if name in q:
                return self.classes.index(name) + 1
        raise DetectorConfigError(f"learned: the detector knows {self.classes}, not {query!r}")

    def detect(self, obs, query, target=None):
        k = self._class(query, target)
        cam = obs.cameras[self.camera]
        x = torch.from_numpy(rgbd_input(cam))[None].to(self.device)
        with torch.no_grad():
            prob = torch.softmax(self.net(x)[0], 0).cpu().numpy()
        m = prob.argmax(0) == k
        if m.any():                                    # the largest connected region
            lab, n = ndimage.label(m)
            if n > 1:
                sizes = ndimage.sum(m, lab, range(1, n + 1))
                m = lab == (1 + int(np.argmax(sizes)))
        score = float(prob[k][m].mean()) if m.any() else 0.0
        box = mask_to_box(m)
        if self.box and m.any():
            m = box_to_mask(box, m.shape)
        return self._from_mask(obs, m, box, score,
                               extra={"training_images": self.training.get("images"),
                                      "training_episodes": self.training.get("episodes")})


class LearnedBoxDetector(LearnedDetector):
    """``learned_box``: the learned mask's bounding box, every point inside it (the w/o Segment
    Anything ablation on the learned detector, as ``sim_box`` is on ``sim_mask``)."""
    name = "learned_box"
    box = True

