"""Object detection for VoxAct-B's evaluation-time perception: query -> box / mask on the front
image -> world centroid (the crop centre) and front-face yaw (for the drawer tasks' role rule).

Paper, appendix "Additional Implementation Details": OWL-ViT finds the object's box from a text
query, Segment Anything turns the box into a mask, and the object's pose from the front camera
decides which arm acts. Detectors here (``make_detector(name, **config)``):

- ``owlvit_sam``: OWL-ViT text query -> best box; SAM box prompt -> mask.
- ``owlvit``: OWL-ViT box only; every point inside the box (the "w/o Segment Anything" ablation).
- ``sim_mask``: the renderer's instance mask of the object of interest (an oracle for OWL-ViT+SAM).
- ``sim_box``: the 2D bounding box of that mask, all points inside it (oracle box, no SAM).
- ``ground_truth``: the true position (through the env's ``StandIn`` channel).
- ``learned``: a segmentation network trained on renders of the training split's scenes, RGB-D
  pixels only at test time (:mod:`methods.perception.learned`; ``learned_path``); ``learned_box``
  the points inside its mask's bounding box (the w/o SAM ablation on it).

Centroid estimators (config ``centroid``): ``"bbox"`` the centre of the points' 3D extent, taken
in the frame of the estimated front-face yaw when there is one (axis-aligned otherwise), with
percentile trimming of 2% horizontally (the handles) and 0.5% vertically; ``"shape"`` (default)
the same box, corrected for what one camera cannot see: a round object (a vertical cylinder fits
the side surfaces' normals: the jar) takes its axis from that fit, since only its near half is
visible; a box-like one takes its near face from the dominant front plane rather than from the
extent, which the drawer handles protrude past (measured on 40 test seeds: open_drawer mean / max
error 1.65 / 3.71 cm with ``bbox``, 1.02 / 1.74 cm with ``shape``; open_jar 1.78 / 2.38 and
0.28 / 0.53 cm); ``"mean"`` the plain mean of the points (the paper's literal "mean of the masked
points"; biased towards the visible surfaces, ~9 cm for the cabinet).

Weights are read only from local directories (``owlvit_path``, ``sam_path``,
``local_files_only=True``); nothing is downloaded.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .pointcloud import _camera_matrix

__all__ = [
    "Detection", "Detector", "DetectorConfigError", "DETECTORS", "is_simulator_stand_in", "make_detector",
    "QUERY_TO_BODY", "target_body_ids", "front_points", "estimate_front_yaw", "estimate_centroid",
    "estimate_shape_centre", "fit_vertical_cylinder", "front_plane_offset", "front_yaw_from_normals",
    "oriented_normals",
    "OwlVitSamDetector", "OwlVitDetector", "SimMaskDetector", "SimBoxDetector", "GroundTruthDetector",
]

FRONT = "front"

#: query (lower case, substring match) -> body name among the stand-in's object ids.
QUERY_TO_BODY: dict[str, str] = {"drawer frame": "cabinet", "cabinet": "cabinet", "drawer": "cabinet",
                                 "jar": "jar", "cube": "block", "block": "block"}

#: the text query each task's evaluation uses (paper: the object of interest).
TASK_QUERY: dict[str, str] = {"open_drawer": "drawer frame", "put_item_in_drawer": "drawer frame",
                              "open_jar": "jar", "hand_over_item": "cube"}


class DetectorConfigError(ValueError):
    """A detector's configuration is unusable (e.g. a missing weight directory)."""


@dataclass
class Detection:
    box: tuple[float, float, float, float]  # (x0, y0, x1, y1) pixels on the front image
    mask: np.ndarray                         # (H, W) bool, the pixels whose points made the centroid
    centroid: np.ndarray                     # (3,) world
    orientation_yaw: float | None            # world yaw of the front face's outward normal (towards -x)
    score: float
    detector: str
    n_points: int = 0
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------ geometry
def front_points(cam) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) world points of every pixel of ``cam`` (float64) and the (H, W) valid-depth mask."""
    depth = np.asarray(cam.depth, np.float64)
    H, W = depth.shape
    M, t = _camera_matrix(cam.intrinsics, cam.extrinsics)
    v, u = np.mgrid[0:H, 0:W]
    pix = np.stack([u, v, np.ones_like(u)], -1).astype(np.float64) * depth[..., None]
    pts = pix @ M.T + t
    valid = np.isfinite(depth) & (depth > 0.0) & (depth < 4.0)
    return pts, valid


def _normals(pts: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel surface normals from the organised cloud (central differences)."""
    dx = np.zeros_like(pts)
    dy = np.zeros_like(pts)
    dx[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
    dy[1:-1] = pts[2:] - pts[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1)
    ok = valid.copy()
    ok[:, 1:-1] &= valid[:, 2:] & valid[:, :-2]
    ok[1:-1] &= valid[2:] & valid[:-2]
    ok[[0, -1], :] = False
    ok[:, [0, -1]] = False
    # reject depth discontinuities: neighbours farther than 2 cm apart
    ok &= (np.linalg.norm(dx, axis=-1) < 0.04) & (np.linalg.norm(dy, axis=-1) < 0.04) & (norm > 1e-12)
    n = n / np.maximum(norm, 1e-12)[..., None]
    return n, ok


def estimate_front_yaw(cam, mask: np.ndarray, *, min_points: int = 20, vertical_tol: float = 0.35
                       ) -> float | None:
    """World yaw of the dominant vertical plane among the masked pixels, its normal facing the
    camera (and so the robots, -x). None if too few vertical-surface pixels."""
    pts, valid = front_points(cam)
    return front_yaw_from_normals(oriented_normals(cam, pts, valid, mask)[1], min_points=min_points,
                                  vertical_tol=vertical_tol)


def front_yaw_from_normals(nn: np.ndarray, *, min_points: int = 20, vertical_tol: float = 0.35) -> float | None:
    """:func:`estimate_front_yaw` on already oriented normals (N, 3)."""
    if len(nn) < min_points:
        return None
    vert = np.abs(nn[:, 2]) < vertical_tol
    if vert.sum() < min_points:
        return None
    h = nn[vert, :2]
    yaw = np.arctan2(h[:, 1], h[:, 0])
    # dominant direction: mode of a 5-degree histogram, then the mean within +-20 degrees of it
    bins = np.linspace(-np.pi, np.pi, 73)
    hist, _ = np.histogram(yaw, bins)
    mode = 0.5 * (bins[hist.argmax()] + bins[hist.argmax() + 1])
    d = (yaw - mode + np.pi) % (2 * np.pi) - np.pi
    near = np.abs(d) < np.deg2rad(20)
    v = h[near].mean(0)
    if v[0] > 0:   # outward normal towards the robots (-x side)
        v = -v
    return float(np.arctan2(v[1], v[0]))


def estimate_centroid(points: np.ndarray, yaw: float | None = None, mode: str = "bbox",
                      trim: tuple[float, float, float] = (2.0, 2.0, 0.5)
                      ) -> np.ndarray:
    """World centroid of ``points`` (N, 3): "mean", or "bbox" (trimmed 3D extent centre, in the
    frame rotated by ``yaw`` when given)."""
    if len(points) == 0:
        return np.full(3, np.nan)
    if mode == "mean":
        return points.mean(0)
    if mode != "bbox":
        raise DetectorConfigError(f"centroid: unknown mode {mode!r} (use 'bbox' or 'mean')")
    c, s = (np.cos(yaw), np.sin(yaw)) if yaw is not None else (1.0, 0.0)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])   # local -> world
    loc = points @ R
    if len(points) >= 50:
        lo = np.array([np.percentile(loc[:, i], trim[i]) for i in range(3)])
        hi = np.array([np.percentile(loc[:, i], 100 - trim[i]) for i in range(3)])
    else:
        lo, hi = loc.min(0), loc.max(0)
    return R @ ((lo + hi) / 2)


def oriented_normals(cam, pts: np.ndarray, valid: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points and unit normals (facing the camera) of the masked pixels with a normal, from
    the camera's organised cloud ``pts`` / ``valid`` (:func:`front_points`)."""
    n, ok = _normals(pts, valid)
    sel = ok & mask
    nn, p = n[sel], pts[sel]
    cam_pos = np.asarray(cam.extrinsics, np.float64)[:3, 3]
    flip = np.einsum("ij,ij->i", nn, cam_pos - p) < 0
    nn[flip] *= -1
    return p, nn


def fit_vertical_cylinder(points: np.ndarray, normals: np.ndarray, min_points: int = 12,
                          max_rms: float = 0.004) -> tuple[np.ndarray, float] | None:
    """Axis (x, y) and radius of a vertical cylinder through side points p_i with horizontal
    normals n_i (p_i = c + r n_i, least squares), or None when the side normals do not span a
    round surface (a box's faces) or the fit's residual exceeds ``max_rms`` metres."""
    side = np.abs(normals[:, 2]) < 0.35
    if side.sum() < min_points:
        return None
    nh = normals[side, :2]
    nh = nh / np.linalg.norm(nh, axis=1, keepdims=True)
    ph = points[side, :2]
    if np.linalg.eigvalsh(nh.T @ nh / len(nh))[0] < 0.1:      # one dominant direction: a face
        return None
    A = np.zeros((2 * len(ph), 3))
    A[0::2, 0] = 1.0
    A[1::2, 1] = 1.0
    A[:, 2] = nh.reshape(-1)
    sol, *_ = np.linalg.lstsq(A, ph.reshape(-1), rcond=None)
    rms = float(np.sqrt(np.mean((A @ sol - ph.reshape(-1)) ** 2)))
    if sol[2] <= 0 or rms > max_rms:
        return None
    return sol[:2], float(sol[2])


def front_plane_offset(points: np.ndarray, normals: np.ndarray, yaw: float, tol_deg: float = 20.0,
                       min_points: int = 20) -> float | None:
    """Signed distance along the front normal (yaw) of the dominant front plane: the median of
    the points whose normals face within ``tol_deg`` of it."""
    u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    facing = normals @ u > np.cos(np.deg2rad(tol_deg))
    if facing.sum() < min_points:
        return None
    return float(np.median(points[facing] @ u))


def estimate_shape_centre(P: np.ndarray, p: np.ndarray, nn: np.ndarray, yaw: float | None) -> np.ndarray:
    """The ``"shape"`` centroid (see the module docstring) of the masked points ``P``, given the
    masked points ``p`` that have a normal and their oriented normals ``nn``."""
    if len(P) == 0:
        return np.full(3, np.nan)
    c = estimate_centroid(P, yaw, "bbox")
    cyl = fit_vertical_cylinder(p, nn)
    if cyl is not None:
        return np.array([cyl[0][0], cyl[0][1], c[2]])
    if yaw is None or len(P) < 50:
        return c
    front = front_plane_offset(p, nn, yaw)
    if front is None:
        return c
    u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    back = float(np.percentile(P @ u, 2.0))             # the far boundary, trimmed as in "bbox"
    return c + u * ((front + back) / 2 - float(c @ u))


def mask_to_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return (0.0, 0.0, 0.0, 0.0)
    return (float(cols.min()), float(rows.min()), float(cols.max()), float(rows.max()))


def box_to_mask(box, shape) -> np.ndarray:
    H, W = shape
    x0, y0, x1, y1 = box
    m = np.zeros((H, W), bool)
    c0, c1 = int(np.clip(np.floor(x0), 0, W - 1)), int(np.clip(np.ceil(x1), 0, W - 1))
    r0, r1 = int(np.clip(np.floor(y0), 0, H - 1)), int(np.clip(np.ceil(y1), 0, H - 1))
    m[r0:r1 + 1, c0:c1 + 1] = True
    return m


def target_body_ids(ids: dict[str, int], query: str, target: str | None = None) -> list[int]:
    """The seg ids of the object of interest among the simulator's ``ids`` (body name -> seg id):
    ``target`` (a body name) if given, else the body the query names (``QUERY_TO_BODY``), else the
    first of them."""
    if not ids:
        raise ValueError("the stand-in has no object ids")
    if target is not None:
        if target not in ids:
            raise KeyError(f"target {target!r} not in object_ids {sorted(ids)}")
        return [int(ids[target])]
    q = (query or "").lower()
    for key in sorted(QUERY_TO_BODY, key=len, reverse=True):
        if key in q and QUERY_TO_BODY[key] in ids:
            return [int(ids[QUERY_TO_BODY[key]])]
    return [int(next(iter(ids.values())))]


# ------------------------------------------------------------------------------------ detectors
class Detector:
    name: str = "base"

    #: whether it reads simulator ground truth (through ``tasks.types.StandIn``) in place of a VLM
    stand_in_fields: tuple[str, ...] = ()

    def __init__(self, noise_std: float = 0.0, seed: int = 0, centroid: str = "shape", orientation: bool = True,
                 camera: str = FRONT, stand_in=None):
        if self.stand_in_fields and stand_in is None:
            raise DetectorConfigError(f"{self.name}: a simulator stand-in detector needs the env's stand_in channel")
        self.stand_in = stand_in
        if centroid not in ("shape", "bbox", "mean"):
            raise DetectorConfigError(f"centroid: unknown mode {centroid!r} (use 'shape', 'bbox' or 'mean')")
        self.noise_std = float(noise_std)
        self.rng = np.random.default_rng(seed)
        self.centroid_mode = centroid
        self.orientation = orientation
        self.camera = camera

    def detect(self, obs, query: str, target: str | None = None) -> Detection:
        raise NotImplementedError

    def _noisy(self, c: np.ndarray) -> np.ndarray:
        c = np.asarray(c, np.float64).copy()
        if self.noise_std > 0:
            c += self.rng.normal(0.0, self.noise_std, 3)
        return c

    def _from_mask(self, obs, mask: np.ndarray, box, score: float, yaw_mask: np.ndarray | None = None,
                   extra: dict | None = None) -> Detection:
        """Centroid of the camera's world points under ``mask``; yaw from ``yaw_mask`` (default mask)."""
        cam = obs.cameras[self.camera]
        pts, valid = front_points(cam)
        sel = mask & valid
        p, nn = oriented_normals(cam, pts, valid, sel)
        yaw = None
        if self.orientation:
            yaw = front_yaw_from_normals(nn if yaw_mask is None else oriented_normals(cam, pts, valid, yaw_mask)[1])
        if self.centroid_mode == "shape":
            c = estimate_shape_centre(pts[sel], p, nn, yaw)
        else:
            c = estimate_centroid(pts[sel], yaw, self.centroid_mode)
        return Detection(box=tuple(float(b) for b in box), mask=sel, centroid=self._noisy(c),
                         orientation_yaw=yaw, score=float(score), detector=self.name, n_points=int(sel.sum()),
                         extra=extra or {})


class GroundTruthDetector(Detector):
    name = "ground_truth"
    stand_in_fields = ("object_position",)

    def detect(self, obs, query, target=None):
        cam = obs.cameras[self.camera]
        H, W = np.asarray(cam.depth).shape
        return Detection(box=(0.0, 0.0, 0.0, 0.0), mask=np.zeros((H, W), bool),
                         centroid=self._noisy(self.stand_in.object_position), orientation_yaw=None, score=1.0,
                         detector=self.name)


class SimMaskDetector(Detector):
    name = "sim_mask"
    stand_in_fields = ("object_ids",)

    def _sim_mask(self, obs, query, target):
        seg = np.asarray(obs.cameras[self.camera].seg)
        return np.isin(seg, target_body_ids(self.stand_in.object_ids, query, target))

    def detect(self, obs, query, target=None):
        m = self._sim_mask(obs, query, target)
        return self._from_mask(obs, m, mask_to_box(m), 1.0 if m.any() else 0.0)


class SimBoxDetector(SimMaskDetector):
    name = "sim_box"

    def detect(self, obs, query, target=None):
        m = self._sim_mask(obs, query, target)
        box = mask_to_box(m)
        bm = box_to_mask(box, m.shape) if m.any() else m
        return self._from_mask(obs, bm, box, 1.0 if m.any() else 0.0)


def _check_dir(key: str, path) -> str:
    if path is None:
        raise DetectorConfigError(f"{key}: no model directory given (set {key} to a local directory)")
    p = os.fspath(path)
    if not os.path.isdir(p):
        raise DetectorConfigError(f"{key}: no model directory at {p}")
    return p


class OwlVitDetector(Detector):
    """OWL-ViT text query -> highest-scoring box on the front image; points inside the box."""
    name = "owlvit"

    def __init__(self, owlvit_path=None, device: str = "cpu", **kw):
        super().__init__(**kw)
        self.owlvit_path = _check_dir("owlvit_path", owlvit_path)
        from transformers import OwlViTForObjectDetection, OwlViTProcessor
        self.device = device
        self.owl_processor = OwlViTProcessor.from_pretrained(self.owlvit_path, local_files_only=True)
        self.owl = OwlViTForObjectDetection.from_pretrained(self.owlvit_path, local_files_only=True).to(device).eval()

    def _box(self, obs, query) -> tuple[tuple[float, float, float, float], float]:
        import torch
        rgb = np.asarray(obs.cameras[self.camera].rgb, np.uint8)
        H, W = rgb.shape[:2]
        inputs = self.owl_processor(text=[[query]], images=rgb, return_tensors="pt")
        inputs = {k: v.to(self.device) for k, v in inputs.items()}
        with torch.no_grad():
            out = self.owl(**inputs)
        scores = torch.sigmoid(out.logits[0, :, 0]).float().cpu()
        i = int(scores.argmax())
        cx, cy, w, h = out.pred_boxes[0, i].float().cpu().tolist()   # normalised to the resized image
        box = (np.clip((cx - w / 2) * W, 0, W - 1), np.clip((cy - h / 2) * H, 0, H - 1),
               np.clip((cx + w / 2) * W, 0, W - 1), np.clip((cy + h / 2) * H, 0, H - 1))
        return tuple(float(b) for b in box), float(scores[i])

    def detect(self, obs, query, target=None):
        box, score = self._box(obs, query)
        shape = np.asarray(obs.cameras[self.camera].depth).shape
        return self._from_mask(obs, box_to_mask(box, shape), box, score)


class OwlVitSamDetector(OwlVitDetector):
    """OWL-ViT box -> SAM box prompt -> mask; centroid of the points under the mask."""
    name = "owlvit_sam"

    def __init__(self, owlvit_path=None, sam_path=None, device: str = "cpu", **kw):
        sam_dir = _check_dir("sam_path", sam_path)   # fail fast before loading OWL-ViT
        super().__init__(owlvit_path=owlvit_path, device=device, **kw)
        self.sam_path = sam_dir
        from transformers import SamModel, SamProcessor
        self.sam_processor = SamProcessor.from_pretrained(self.sam_path, local_files_only=True)
        self.sam = SamModel.from_pretrained(self.sam_path, local_files_only=True).to(device).eval()

    def _mask(self, obs, box) -> np.ndarray:
        import torch
        rgb = np.asarray(obs.cameras[self.camera].rgb, np.uint8)
        inputs = self.sam_processor(images=rgb, input_boxes=[[list(box)]], return_tensors="pt")
        original, reshaped = inputs["original_sizes"], inputs["reshaped_input_sizes"]
        model_in = {k: v.to(self.device) for k, v in inputs.items()
                    if k in ("pixel_values", "input_boxes")}
        with torch.no_grad():
            out = self.sam(**model_in, multimask_output=False)
        masks = self.sam_processor.image_processor.post_process_masks(out.pred_masks.cpu(), original.cpu(),
                                                                      reshaped.cpu())
        m = np.asarray(masks[0][0, 0].numpy(), bool)
        return m

    def detect(self, obs, query, target=None):
        box, score = self._box(obs, query)
        m = self._mask(obs, box)
        return self._from_mask(obs, m, box, score)


def _learned(**config: Any) -> Detector:
    """``learned``: the segmentation network trained on the training split's renders
    (:mod:`methods.perception.learned`; imported when asked for, it needs torch)."""
    from .learned import LearnedDetector
    return LearnedDetector(**config)


def _learned_box(**config: Any) -> Detector:
    """``learned_box``: the learned mask's bounding box, every point inside it (no SAM)."""
    from .learned import LearnedBoxDetector
    return LearnedBoxDetector(**config)


_learned.stand_in_fields = ()      # pixels only: it reads no simulator ground truth
_learned_box.stand_in_fields = ()

DETECTORS: dict[str, Callable[..., Detector]] = {
    "owlvit_sam": OwlVitSamDetector,
    "owlvit": OwlVitDetector,
    "sim_mask": SimMaskDetector,
    "sim_box": SimBoxDetector,
    "ground_truth": GroundTruthDetector,
    "learned": _learned,
    "learned_box": _learned_box,
}
#: the detectors that read a trained network's file (``learned_path``; a sweep's detector stage trains it)
LEARNED_NAMES = ("learned", "learned_box")


def is_simulator_stand_in(name: str) -> bool:
    """Whether detector ``name`` reads the simulator in place of the VLMs (sim_mask, sim_box,
    ground_truth: results name it as a stand-in); False for the VLM detectors and unknown names."""
    cls = DETECTORS.get(name)
    return cls is not None and bool(getattr(cls, "stand_in_fields", ()))


def make_detector(name: str, stand_in=None, **config: Any) -> Detector:
    """``stand_in``: the env's ``StandIn`` channel (``PolicyView.stand_in``), which the simulator
    stand-ins (sim_mask, sim_box, ground_truth) read; the VLM detectors ignore it."""
    if name not in DETECTORS:
        raise KeyError(f"unknown detector {name!r}; known: {', '.join(DETECTORS)}")
    return DETECTORS[name](stand_in=stand_in, **config)
