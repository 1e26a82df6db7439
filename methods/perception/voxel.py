"""Voxel grids and crop bounds of VoxAct-B / PerAct (the discretised action space built on them:
``methods/perception/actions.py``).

Paper recap (VoxAct-B, Sec. "Voxel Representations and PerAct for Bimanual Manipulation" and
appendix "Additional Implementation Details"):

* The observation is a voxel grid ``v`` of ``V^3`` voxels (``V = 50`` for VoxAct-B, ``V = 100``
  for the Bimanual PerActs baseline) reconstructed from RGB-D cameras.
* Without VLMs the grid spans the full workspace, a cube of side ``x = 2`` m (``x^3`` m^3).
* With VLMs the grid is "cropped" around the detected object of interest: a cube of side
  ``alpha * x`` centred on the object's position, so the resolution rises from ``V / x`` to
  ``V / (alpha x)`` voxels per metre. ``alpha = 0.3`` for Open Jar and ``0.4`` for the drawer
  tasks and Hand Over Item (:data:`PAPER_ALPHA`).
* Rotations are discretised into ``R = 5`` degree Euler bins, ``360 / R = 72`` per axis.

Voxel features (channels-first ``(B, 10, V, V, V)``, voxel ``[b, :, i, j, k]`` covering world
``x`` index ``i``, ``y`` index ``j``, ``z`` index ``k``) follow PerAct's ``VoxelGrid`` exactly
(peract/voxel/voxel_grid.py, ``coords_to_bounding_voxel_grid``, which returns channels-last
``[coords(3), features(3), index_grid / V (3), occupied(1)]``; the agent permutes it to
channels-first):

======== ============ =========================================================
channels name         meaning
======== ============ =========================================================
0:3      ``XYZ``      mean world xyz (m) of the points in the voxel
3:6      ``RGB``      mean colour of the points in the voxel (as given, [0, 1] here)
6:9      ``INDEX``    voxel index ``(i, j, k) / V`` (PerAct divides by ``V``, not ``V - 1``)
9        ``OCCUPANCY`` 1 if at least one point fell in the voxel, else 0
======== ============ =========================================================

Empty voxels are zero in every channel except ``INDEX``. Points outside the bounds (half-open
``[lo, hi)`` per axis) and non-finite points are dropped. (PerAct feeds RGB normalised to
[-1, 1]; here colours are kept as given - :func:`methods.perception.pointcloud.backproject`
yields [0, 1] - so a policy wanting PerAct's range maps ``2 * rgb - 1`` itself.)

Voxel index of a world point ``p``: ``floor((p - lo) / res)`` with ``res = (hi - lo) / V``, as in
PerAct's ``point_to_voxel_index``; the way back returns the voxel *centre* ``lo + (i + 0.5) res``
(as PerAct's agent does when it turns the predicted voxel into a translation).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Union

import numpy as np
import torch

from .pointcloud import PointCloud

ArrayLike = Union[np.ndarray, torch.Tensor]

# --------------------------------------------------------------------------------------------
# Paper constants
# --------------------------------------------------------------------------------------------

#: Side length x (m) of the full-workspace cube the un-cropped grid spans (paper: "2^3 meters").
SCENE_SIZE_X: float = 2.0
#: Default centre (m, world frame) of the full-workspace cube. z is the table-top height assumed
#: until ``tasks.scene`` fixes it (``tasks.scene.TABLE_Z``); callers that know the real table
#: height should pass ``scene_centre=`` explicitly. NB: with an even V the grid's mid-plane
#: z = SCENE_CENTRE[2] is a voxel face, so a table top exactly at that height straddles two layers.
SCENE_CENTRE: tuple[float, float, float] = (0.0, 0.0, 0.75)  # = tasks.scene.SCENE_CENTRE
#: Voxels per axis used by VoxAct-B (and its "w/o VLMs" ablation).
VOXEL_SIZE: int = 50
#: Voxels per axis used by the Bimanual PerActs baseline (as in the original PerAct).
PERACT_VOXEL_SIZE: int = 100
#: Per-task crop fraction alpha (appendix "Additional Implementation Details").
PAPER_ALPHA: dict[str, float] = {
    "open_jar": 0.3,
    "open_drawer": 0.4,
    "put_item_in_drawer": 0.4,
    "hand_over_item": 0.4,
}
#: Euler rotation bin width R in degrees, and bins per axis 360 / R.
ROTATION_RESOLUTION: int = 5
NUM_ROTATION_BINS: int = 360 // ROTATION_RESOLUTION
#: Padding (m) added to the object's largest dimension by :func:`auto_alpha`.
AUTO_ALPHA_PADDING: float = 0.05

#: Feature channels of a voxel grid (PerAct order).
NUM_VOXEL_FEATURES: int = 10
XYZ = slice(0, 3)
RGB = slice(3, 6)
INDEX = slice(6, 9)
OCCUPANCY: int = 9

__all__ = [
    "SCENE_SIZE_X", "SCENE_CENTRE", "VOXEL_SIZE", "PERACT_VOXEL_SIZE", "PAPER_ALPHA",
    "ROTATION_RESOLUTION", "NUM_ROTATION_BINS", "AUTO_ALPHA_PADDING", "NUM_VOXEL_FEATURES",
    "XYZ", "RGB", "INDEX", "OCCUPANCY",
    "SceneBounds", "BoundsLike", "as_bounds", "scene_bounds", "bounds_for",
    "voxelize", "voxelize_cloud", "bounds_arrays", "voxel_index_grid",
    "point_to_voxel_index", "voxel_index_to_point",
    "object_extent", "auto_alpha", "required_alpha", "crop_contains",
]

# --------------------------------------------------------------------------------------------
# Bounds
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneBounds:
    """An axis-aligned box ``[lo, hi)`` in world coordinates (metres)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in self.lo)
        hi = tuple(float(v) for v in self.hi)
        if len(lo) != 3 or len(hi) != 3:
            raise ValueError(f"bounds need 3 coordinates each, got lo={lo} hi={hi}")
        if not all(h > l for l, h in zip(lo, hi)):
            raise ValueError(f"empty bounds: lo={lo} hi={hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def cube(cls, centre: ArrayLike | Sequence[float], side: float) -> "SceneBounds":
        """A cube of edge ``side`` centred on ``centre``."""
        c = np.asarray(as_float64(centre), np.float64).reshape(3)
        h = 0.5 * float(side)
        return cls(tuple(c - h), tuple(c + h))

    @classmethod
    def from_array(cls, coord_bounds: ArrayLike | Sequence[float]) -> "SceneBounds":
        """From PerAct's ``coord_bounds`` layout ``[x0, y0, z0, x1, y1, z1]``."""
        a = np.asarray(as_float64(coord_bounds), np.float64).reshape(6)
        return cls(tuple(a[:3]), tuple(a[3:]))

    def as_array(self) -> np.ndarray:
        """PerAct's ``coord_bounds`` layout ``[x0, y0, z0, x1, y1, z1]`` (float64)."""
        return np.array(self.lo + self.hi, np.float64)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (np.array(self.lo) + np.array(self.hi))

    @property
    def size(self) -> np.ndarray:
        return np.array(self.hi) - np.array(self.lo)

    def resolution(self, V: int) -> np.ndarray:
        """Voxel edge lengths (m) per axis for ``V`` voxels per axis."""
        return self.size / V

    def contains(self, points: ArrayLike) -> np.ndarray:
        """Boolean mask (...,) of points inside ``[lo, hi)`` on every axis."""
        p = as_float64(points)
        return np.all((p >= np.array(self.lo)) & (p < np.array(self.hi)), axis=-1)


BoundsLike = Union[SceneBounds, Sequence[float], np.ndarray, torch.Tensor]


def as_float64(x: ArrayLike | Sequence[float]) -> np.ndarray:
    """``x`` (an array, a tensor on any device, a sequence) as a float64 numpy array."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, np.float64)


def as_bounds(bounds: BoundsLike) -> SceneBounds:
    """A :class:`SceneBounds` from itself or a PerAct ``[x0, y0, z0, x1, y1, z1]`` array."""
    return bounds if isinstance(bounds, SceneBounds) else SceneBounds.from_array(bounds)


def scene_bounds(x: float = SCENE_SIZE_X, scene_centre: Sequence[float] = SCENE_CENTRE) -> SceneBounds:
    """The full-workspace cube of side ``x`` (paper: 2 m) centred on ``scene_centre``."""
    return SceneBounds.cube(scene_centre, x)


def bounds_for(
    alpha: float = 1.0,
    centre: ArrayLike | Sequence[float] | None = None,
    *,
    x: float = SCENE_SIZE_X,
    scene_centre: Sequence[float] = SCENE_CENTRE,
) -> SceneBounds:
    """The grid bounds for crop fraction ``alpha``: a cube of side ``alpha * x`` on ``centre``.

    ``alpha = 1`` with ``centre=None`` is the un-cropped workspace (the "w/o VLMs" ablation and
    Bimanual PerActs); VoxAct-B passes the detected object position as ``centre`` and the task's
    :data:`PAPER_ALPHA` (or :func:`auto_alpha`). ``centre=None`` means ``scene_centre``.
    """
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    return SceneBounds.cube(scene_centre if centre is None else centre, alpha * x)


def bounds_arrays(
    bounds: BoundsLike | Sequence[BoundsLike], V: int, batch: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, res)`` as float64 (B, 3) arrays for one bounds or a per-sample sequence of them.

    Both :func:`voxelize` and the numpy reference cast these to the points' dtype, so that the
    two compute the same voxel index ``floor((p - lo) / res)`` bit for bit.
    """
    if isinstance(bounds, SceneBounds):
        items = [bounds]
    elif isinstance(bounds, (np.ndarray, torch.Tensor)) and as_float64(bounds).ndim == 2:
        items = [SceneBounds.from_array(b) for b in as_float64(bounds)]
    elif isinstance(bounds, Sequence) and len(bounds) > 0 and not np.isscalar(bounds[0]):
        items = [as_bounds(b) for b in bounds]
    else:
        items = [as_bounds(bounds)]
    if batch is not None and len(items) not in (1, batch):
        raise ValueError(f"got {len(items)} bounds for a batch of {batch}")
    lo = np.array([b.lo for b in items], np.float64)
    res = np.array([b.resolution(V) for b in items], np.float64)
    return lo, res


# --------------------------------------------------------------------------------------------
# Voxelisation
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=8)
def voxel_index_grid(V: int, device: str = "cpu", dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The constant ``INDEX`` channels: (3, V, V, V) with ``[c, i, j, k] = (i, j, k)[c] / V``.

    Cached and shared between calls: treat as read-only."""
    a = torch.arange(V, device=device, dtype=dtype) / V
    return torch.stack(torch.meshgrid(a, a, a, indexing="ij"), 0).contiguous()


def _to_tensor(x: ArrayLike, device: torch.device | None, dtype: torch.dtype | None) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        x = torch.from_numpy(np.ascontiguousarray(np.asarray(x)))
    return x.to(device=device if device is not None else x.device, dtype=dtype if dtype is not None else x.dtype)


def _colours_tensor(c: ArrayLike, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    t = _to_tensor(c, device, None)
    return t.to(dtype) / 255.0 if not torch.is_floating_point(t) else t.to(dtype)


def _scatter_features(
    points: torch.Tensor,
    colours: torch.Tensor,
    batch_index: torch.Tensor | None,
    lo: np.ndarray,
    res: np.ndarray,
    B: int,
    V: int,
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """Core: (P,3) points/colours with optional (P,) batch ids -> (B, 10, V, V, V).

    Sparse: the P points' flat voxel ids are made unique (a sort of P ids, independent of V),
    the 7 sums (xyz, rgb, count) are accumulated per *occupied* voxel with ``index_add_``, and
    only those voxels are written into the dense output. The dense work is one pass that zeroes
    the feature channels and copies the constant index channels.
    """
    device, dtype = points.device, points.dtype
    M = V * V * V
    trash = B * M  # flat id given to dropped points
    lo_t = torch.as_tensor(lo, dtype=dtype, device=device)
    res_t = torch.as_tensor(res, dtype=dtype, device=device)
    if lo_t.shape[0] > 1:  # per-sample bounds
        assert batch_index is not None
        lo_t, res_t = lo_t[batch_index], res_t[batch_index]
    q = torch.floor((points - lo_t) / res_t)  # (P, 3) voxel index, as float
    q_min, q_max = torch.aminmax(q, dim=1)
    inside = (q_min >= 0) & (q_max < V)  # NaN / inf compare false -> dropped
    id_dtype = torch.int32 if trash < 2**31 - 1 else torch.int64
    exact_in_float = M <= (2**24 if dtype == torch.float32 else 2**53)
    if exact_in_float:  # integer-valued q: the dot product is exact in floating point
        strides = torch.tensor([V * V, V, 1], dtype=dtype, device=device)
        lin_f = q @ strides
        if batch_index is None or B == 1:
            lin = torch.where(inside, lin_f, float(trash)).to(id_dtype)
        else:
            lin = torch.where(inside, lin_f.to(torch.int64) + batch_index * M, trash).to(id_dtype)
    else:
        qi = torch.where(inside.unsqueeze(1), q, 0.0).to(torch.int64)
        lin = (qi[:, 0] * V + qi[:, 1]) * V + qi[:, 2]
        if batch_index is not None and B > 1:
            lin = lin + batch_index * M
        lin = torch.where(inside, lin, trash).to(id_dtype)

    voxel_ids, inverse = torch.unique(lin, sorted=True, return_inverse=True)
    n = points.shape[0]
    vals = torch.empty(7, n, dtype=dtype, device=device)
    vals[0:3] = points.T
    vals[3:6] = colours.T
    vals[6] = 1.0
    sums = torch.zeros(7, voxel_ids.shape[0], dtype=dtype, device=device)
    sums.index_add_(1, inverse, vals)
    if voxel_ids.shape[0] > 0 and int(voxel_ids[-1]) == trash:  # sorted: the trash id is last
        voxel_ids, sums = voxel_ids[:-1], sums[:, :-1]
    means = sums[:6] / sums[6:7]

    shape = (B, NUM_VOXEL_FEATURES, V, V, V)
    if out is None:
        out = torch.empty(shape, dtype=dtype, device=device)
    elif tuple(out.shape) != shape or out.dtype != dtype or out.device != device or not out.is_contiguous():
        raise ValueError(f"out must be a contiguous {shape} {dtype} tensor on {device}")
    flat = out.view(B, NUM_VOXEL_FEATURES, M)
    flat[:, :6].zero_()
    flat[:, OCCUPANCY].zero_()
    flat[:, INDEX] = voxel_index_grid(V, str(device), dtype).view(1, 3, M)
    ids = voxel_ids.to(torch.int64)
    b, m = ids // M, ids % M
    per_voxel = flat.permute(0, 2, 1)  # (B, M, 10) view
    per_voxel[b, m, 0:6] = means.T
    per_voxel[b, m, OCCUPANCY] = 1.0
    return out


def voxelize(
    points: ArrayLike | Sequence[ArrayLike],
    colours: ArrayLike | Sequence[ArrayLike],
    bounds: BoundsLike | Sequence[BoundsLike],
    V: int = VOXEL_SIZE,
    *,
    mask: ArrayLike | None = None,
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """PerAct's 10-channel voxel grid of coloured point clouds (see module docstring).

    Accepted inputs (device and float dtype follow ``points``; numpy becomes CPU float32):

    * one cloud: ``points`` (N, 3), ``colours`` (N, 3) -> (10, V, V, V);
    * a padded batch: ``points`` (B, N, 3), ``colours`` (B, N, 3), optional ``mask`` (B, N) bool
      of the real points -> (B, 10, V, V, V);
    * a ragged batch: lists of (N_b, 3) arrays -> (B, 10, V, V, V).

    Colours may be floats (kept as given) or uint8 (divided by 255).

    Args:
        bounds: one :class:`SceneBounds` (or PerAct ``[x0,y0,z0,x1,y1,z1]``) for all samples, or
            one per sample (a sequence, or a (B, 6) array) - e.g. per-sample crops.
        V: voxels per axis.
        out: optional preallocated contiguous (B, 10, V, V, V) tensor (of the points' dtype and
            device; B = 1 for a single cloud) to write into, avoiding a fresh allocation per call
            (for V = 100 the 40 MB output's page faults are a sizeable part of the time).
    """
    if isinstance(points, (list, tuple)):
        if not isinstance(colours, (list, tuple)) or len(colours) != len(points):
            raise ValueError("a ragged batch needs a list of colours of the same length")
        if mask is not None:
            raise ValueError("mask is for padded batches; drop points from the lists instead")
        B = len(points)
        if B == 0:
            raise ValueError("empty batch")
        pts = [_to_tensor(p, None, None) for p in points]
        device = pts[0].device
        first_is_float_tensor = isinstance(points[0], torch.Tensor) and pts[0].dtype in (torch.float32, torch.float64)
        dtype = pts[0].dtype if first_is_float_tensor else torch.float32
        pts = [p.to(device=device, dtype=dtype).reshape(-1, 3) for p in pts]
        cols = [_colours_tensor(c, device, dtype).reshape(-1, 3) for c in colours]
        lengths = torch.tensor([p.shape[0] for p in pts], device=device)
        batch_index = torch.repeat_interleave(torch.arange(B, device=device), lengths)
        flat_p, flat_c = torch.cat(pts, 0), torch.cat(cols, 0)
        squeeze = False
    else:
        p = _to_tensor(points, None, None)
        if not (isinstance(points, torch.Tensor) and p.dtype in (torch.float32, torch.float64)):
            p = p.to(torch.float32)
        device, dtype = p.device, p.dtype
        c = _colours_tensor(colours, device, dtype)
        if p.ndim == 2:
            p, c = p.unsqueeze(0), c.unsqueeze(0)
            if mask is not None:
                mask = _to_tensor(mask, device, torch.bool).reshape(1, -1)
            squeeze = True
        elif p.ndim == 3:
            squeeze = False
        else:
            raise ValueError(f"points must be (N,3) or (B,N,3), got {tuple(p.shape)}")
        if p.shape != c.shape or p.shape[-1] != 3:
            raise ValueError(f"points {tuple(p.shape)} and colours {tuple(c.shape)} differ")
        B, N = p.shape[0], p.shape[1]
        flat_p, flat_c = p.reshape(-1, 3), c.reshape(-1, 3)
        batch_index = torch.arange(B, device=device).repeat_interleave(N) if B > 1 else None
        if mask is not None:
            m = _to_tensor(mask, device, torch.bool).reshape(-1)
            if m.shape[0] != flat_p.shape[0]:
                raise ValueError("mask must be (B, N)")
            keep = m.nonzero().squeeze(1)
            flat_p, flat_c = flat_p[keep], flat_c[keep]
            if batch_index is not None:
                batch_index = batch_index[keep]
    lo, res = bounds_arrays(bounds, V, batch=B)
    if out is not None and squeeze:
        out = out.unsqueeze(0) if out.dim() == 4 else out
    grid = _scatter_features(flat_p, flat_c, batch_index, lo, res, B, V, out)
    return grid[0] if squeeze else grid


def voxelize_cloud(
    cloud: PointCloud | Sequence[PointCloud],
    bounds: BoundsLike | Sequence[BoundsLike],
    V: int = VOXEL_SIZE,
) -> torch.Tensor:
    """:func:`voxelize` of a :class:`PointCloud` (-> (10,V,V,V)) or a list of them (-> (B,...))."""
    if isinstance(cloud, PointCloud):
        return voxelize(cloud.points, cloud.colours, bounds, V)
    return voxelize([c.points for c in cloud], [c.colours for c in cloud], bounds, V)


# --------------------------------------------------------------------------------------------
# Translation: world point <-> voxel index
# --------------------------------------------------------------------------------------------


def point_to_voxel_index(
    points: ArrayLike, bounds: BoundsLike, V: int = VOXEL_SIZE, *, clip: bool = True
) -> np.ndarray:
    """Voxel index ``(i, j, k) = floor((p - lo) / res)`` (int64, shape (..., 3)).

    ``clip=True`` clamps to ``[0, V-1]`` (a target just outside the crop maps to the border
    voxel; PerAct clamps the upper side only); ``clip=False`` returns the raw, possibly
    out-of-range index. Computed in float64: :func:`voxelize` uses the points' dtype (float32),
    so the two can disagree for points within ~1e-7 m of a voxel face.
    """
    b = as_bounds(bounds)
    lo, res = np.array(b.lo), b.resolution(V)
    idx = np.floor((as_float64(points) - lo) / res).astype(np.int64)
    return np.clip(idx, 0, V - 1) if clip else idx


def voxel_index_to_point(index: ArrayLike, bounds: BoundsLike, V: int = VOXEL_SIZE) -> np.ndarray:
    """World position (float64, (..., 3)) of the centre of voxel ``(i, j, k)``."""
    b = as_bounds(bounds)
    return np.array(b.lo) + (as_float64(index) + 0.5) * b.resolution(V)


# --------------------------------------------------------------------------------------------
# Crop size: automatic alpha (appendix "Automatic Selection of alpha") and containment checks
# --------------------------------------------------------------------------------------------


def object_extent(object_points: ArrayLike) -> float:
    """The object's largest dimension: ``max`` over x, y, z of ``max(p) - min(p)`` (m)."""
    p = as_float64(object_points).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if p.shape[0] == 0:
        raise ValueError("no (finite) object points")
    return float((p.max(0) - p.min(0)).max())


def auto_alpha(object_points: ArrayLike, x: float = SCENE_SIZE_X, padding: float = AUTO_ALPHA_PADDING) -> float:
    """alpha from the object's largest dimension plus ``padding``: ``(extent + padding) / x``.

    Clipped to (0, 1]. Note the crop is centred on the detected object position (mask
    centroid), not on its bounding box, so this alpha alone does not guarantee containment;
    see :func:`required_alpha` / :func:`crop_contains`.
    """
    a = (object_extent(object_points) + padding) / x
    return float(min(max(a, 1e-6), 1.0))


def required_alpha(points: ArrayLike, centre: ArrayLike | Sequence[float], x: float = SCENE_SIZE_X) -> float:
    """Smallest alpha whose cube on ``centre`` contains ``points``: ``2 max|p - centre|_inf / x``.

    (Containment is half-open, so choose anything strictly larger to keep the farthest point.)
    """
    p = as_float64(points).reshape(-1, 3)
    return float(2.0 * np.abs(p - as_float64(centre).reshape(3)).max() / x)


def crop_contains(bounds: BoundsLike, points: ArrayLike) -> bool:
    """True if every (finite) point lies inside the bounds ``[lo, hi)`` - the paper's check that
    "the object remains entirely contained in the voxel grid after cropping"."""
    p = as_float64(points).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    return bool(as_bounds(bounds).contains(p).all())
