"""VoxPoser's 3-D value maps and its greedy voxel planner.

VoxPoser (Huang et al., CoRL 2023) has a language model compose four kinds of voxel maps over the
workspace, then plans the end effector's path over them:

- **affordance**: where the end effector should go (1 on the target's voxels, 0 elsewhere);
- **avoidance**: what it should stay away from (obstacle voxels, dilated and blurred to [0, 1]);
- **rotation**: the end-effector orientation (a quaternion per voxel);
- **gripper**: open (1) or closed (0) per voxel.

The planner (VoxPoser's ``planners.py``) turns affordance and avoidance into one cost map, the
normalised distance to the affordance target plus a weighted avoidance, and descends it greedily
from the gripper's voxel, one 26-neighbour step at a time; the path is then simplified and
down-sampled into waypoints, each carrying the rotation and gripper values of its voxel.

Here the distance is the *geodesic* distance through voxels that are not hard obstacles (a
wavefront from the target, computed inside the box that spans start and target plus a margin),
so that a greedy step that lowers it always exists and the descent cannot stall in front of an
obstacle; among the neighbours that lower it the step takes the one of lowest total cost
(distance + avoidance). Where the target cannot be reached through free voxels the distance falls
back to the Euclidean one (VoxPoser's distance transform).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from methods.perception.voxel import SceneBounds, as_bounds, point_to_voxel_index, voxel_index_to_point

__all__ = ["ValueMaps", "compose_value_maps", "geodesic_distance", "greedy_path", "simplify_path",
           "plan_waypoints", "Waypoint", "NEIGHBOURS"]

#: the 26 neighbour offsets of a voxel
NEIGHBOURS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                       if (i, j, k) != (0, 0, 0)], np.int64)


@dataclass
class ValueMaps:
    """The four maps on one V^3 grid over ``bounds`` (voxel [i, j, k] covers world x index i,
    y index j, z index k, as :mod:`methods.perception.voxel`)."""
    bounds: SceneBounds
    V: int
    affordance: np.ndarray   # (V, V, V) float32 in [0, 1]; the maximum marks the target
    avoidance: np.ndarray    # (V, V, V) float32 in [0, 1]
    obstacle: np.ndarray     # (V, V, V) bool, hard obstacles (occupied voxels, lightly dilated)
    rotation: np.ndarray     # (4,) xyzw where the whole map holds one rotation, else (V, V, V, 4)
    gripper: np.ndarray      # (V, V, V) float32, 1 open / 0 closed

    def index(self, p) -> np.ndarray:
        return point_to_voxel_index(np.asarray(p, float), self.bounds, self.V)

    def point(self, ijk) -> np.ndarray:
        return voxel_index_to_point(np.asarray(ijk), self.bounds, self.V)

    def rotation_at(self, ijk) -> np.ndarray:
        if self.rotation.ndim == 1:
            return self.rotation.copy()
        i, j, k = (int(x) for x in ijk)
        return self.rotation[i, j, k].copy()

    def gripper_at(self, ijk) -> bool:
        i, j, k = (int(x) for x in ijk)
        return bool(self.gripper[i, j, k] >= 0.5)

    @property
    def target_index(self) -> np.ndarray:
        return np.array(np.unravel_index(int(np.argmax(self.affordance)), self.affordance.shape))


def _ball(radius_vox: int) -> np.ndarray:
    r = max(int(radius_vox), 0)
    g = np.mgrid[-r:r + 1, -r:r + 1, -r:r + 1]
    return (g ** 2).sum(0) <= r * r


def compose_value_maps(bounds, V: int, target, obstacle_points=None, *, start_rotation,
                       target_rotation=None, start_open: bool = True, target_open: bool | None = None,
                       target_radius: float = 0.0, clear_radius: float = 0.04,
                       obstacle_dilation: float = 0.01, avoidance_dilation: float = 0.05,
                       avoidance_sigma: float = 0.02, gripper_radius: float = 0.03) -> ValueMaps:
    """The four value maps for one sub-goal, as VoxPoser's LMPs write them.

    ``target`` (3,) world point (or (N, 3) points) of the affordance; ``obstacle_points`` (M, 3)
    world points of everything to avoid. Obstacle voxels within ``clear_radius`` of the target are
    cleared (the target must stay reachable: VoxPoser's prompts leave the target object out of the
    avoidance map). The rotation map holds ``target_rotation`` everywhere (VoxPoser's
    ``rotation_map[:, :, :] = ...`` idiom) or, when None, ``start_rotation``; the gripper map is
    ``start_open`` everywhere and ``target_open`` within ``gripper_radius`` of the target.
    """
    b = as_bounds(bounds)
    res = float(np.max(b.resolution(V)))
    tgt = np.atleast_2d(np.asarray(target, float))
    aff = np.zeros((V, V, V), np.float32)
    ti = point_to_voxel_index(tgt, b, V)
    aff[ti[:, 0], ti[:, 1], ti[:, 2]] = 1.0
    if target_radius > 0:   # a soft affordance around the target points, maximal on them
        d = ndimage.distance_transform_edt(aff < 1) * res
        aff = np.maximum(aff, np.clip(1 - d / target_radius, 0, 1).astype(np.float32) * 0.99)

    occ = np.zeros((V, V, V), bool)
    if obstacle_points is not None and len(obstacle_points):
        op = np.asarray(obstacle_points, float)
        raw = point_to_voxel_index(op, b, V, clip=False)
        ok = np.all((raw >= 0) & (raw < V), axis=1)
        raw = raw[ok]
        occ[raw[:, 0], raw[:, 1], raw[:, 2]] = True
    # the neighbourhood of the target is free (a local box around it, to keep this cheap)
    centre = ti.mean(0)
    r = int(np.ceil(clear_radius / res))
    lo = np.maximum(np.floor(centre).astype(int) - r, 0)
    hi = np.minimum(np.floor(centre).astype(int) + r + 1, V)
    sub = np.indices(tuple(hi - lo)).reshape(3, -1).T + lo
    near = np.linalg.norm((sub - centre) * res, axis=1) <= clear_radius
    occ[tuple(sub[near].T)] = False

    hard = ndimage.binary_dilation(occ, _ball(int(round(obstacle_dilation / res)))) if occ.any() else occ
    hard[ti[:, 0], ti[:, 1], ti[:, 2]] = False
    if occ.any():
        soft = ndimage.binary_dilation(occ, _ball(int(round(avoidance_dilation / res)))).astype(np.float32)
        soft = ndimage.gaussian_filter(soft, avoidance_sigma / res)
        soft /= max(float(soft.max()), 1e-6)
    else:
        soft = np.zeros((V, V, V), np.float32)

    rot = np.asarray(target_rotation if target_rotation is not None else start_rotation, np.float32)
    rot = rot / np.linalg.norm(rot)
    grip = np.full((V, V, V), 1.0 if start_open else 0.0, np.float32)
    if target_open is not None:
        rg = int(np.ceil(gripper_radius / res))
        lo = np.maximum(np.floor(centre).astype(int) - rg, 0)
        hi = np.minimum(np.floor(centre).astype(int) + rg + 1, V)
        sub = np.indices(tuple(hi - lo)).reshape(3, -1).T + lo
        near = np.linalg.norm((sub - centre) * res, axis=1) <= gripper_radius
        grip[tuple(sub[near].T)] = 1.0 if target_open else 0.0
        grip[ti[:, 0], ti[:, 1], ti[:, 2]] = 1.0 if target_open else 0.0
    return ValueMaps(bounds=b, V=V, affordance=aff, avoidance=soft.astype(np.float32), obstacle=hard,
                     rotation=rot, gripper=grip)


def geodesic_distance(free: np.ndarray, targets: np.ndarray, max_iter: int | None = None) -> np.ndarray:
    """26-connected wavefront distance (in steps) from ``targets`` (bool) through ``free`` (bool);
    ``inf`` where unreachable."""
    dist = np.full(free.shape, np.inf, np.float32)
    front = targets.copy()
    dist[front] = 0
    seen = front.copy()
    struct = np.ones((3, 3, 3), bool)
    it, limit = 0, max_iter or int(sum(free.shape))
    while front.any() and it < limit:
        it += 1
        front = ndimage.binary_dilation(front, struct) & free & ~seen
        dist[front] = it
        seen |= front
    return dist


def greedy_path(maps: ValueMaps, start, *, avoid_weight: float = 2.0, margin: int = 12,
                max_steps: int | None = None) -> list[np.ndarray]:
    """Voxel path (list of (3,) int indices) from the voxel of world point ``start`` to the
    affordance maximum by greedy descent over ``distance + avoid_weight * avoidance``.

    The distance is geodesic inside the box spanning start and target plus ``margin`` voxels
    (see the module docstring); it is normalised by its largest finite value, as VoxPoser
    normalises its target distance map."""
    V = maps.V
    s = maps.index(start)
    tmask = maps.affordance >= maps.affordance.max() - 1e-6
    tidx = np.argwhere(tmask)
    for m in (margin, 3 * margin, V):   # widen the box until the start is reached
        lo = np.maximum(np.minimum(tidx.min(0), s) - m, 0)
        hi = np.minimum(np.maximum(tidx.max(0), s) + m + 1, V)
        box = tuple(slice(a, b) for a, b in zip(lo, hi))
        free = ~maps.obstacle[box]
        t_box = tmask[box]
        s_box = s - lo
        free[tuple(s_box)] = True   # the gripper's own voxel
        dist = geodesic_distance(free, t_box)
        if np.isfinite(dist[tuple(s_box)]):
            break
    else:   # unreachable through free voxels: the Euclidean distance (VoxPoser's)
        dist = ndimage.distance_transform_edt(~t_box).astype(np.float32)
    finite = np.isfinite(dist)
    dist = np.where(finite, dist / max(float(dist[finite].max()), 1.0), np.inf)
    cost = dist + avoid_weight * maps.avoidance[box]
    shape = np.array(dist.shape)
    cur = s_box.copy()
    path = [cur + lo]
    axis = tidx.mean(0) - lo - s_box
    axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
    limit = max_steps or int(3 * V)
    for _ in range(limit):
        if t_box[tuple(cur)]:
            break
        nb = cur + NEIGHBOURS
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        nb = nb[ok]
        d_nb = dist[tuple(nb.T)]
        lower = d_nb < dist[tuple(cur)]
        if not lower.any():
            break
        cand = nb[lower]
        c = cost[tuple(cand.T)]
        # ties (the step distance is 26-connected): the neighbour nearest the straight line from
        # the start to the target, so that free space gives a straight path
        best = np.flatnonzero(c <= c.min() + 1e-9)
        if len(best) > 1:
            rel = cand[best] - s_box
            off = rel - np.outer(rel @ axis, axis)
            best = best[np.argsort(np.linalg.norm(off, axis=1), kind="stable")]
        cur = cand[best[0]]
        path.append(cur + lo)
    return path


def simplify_path(points: np.ndarray, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker: the fewest points of the polyline within ``tol`` of it (keeps the
    corners where the path bends around an obstacle)."""
    pts = np.asarray(points, float)
    if len(pts) <= 2:
        return pts
    a, b = pts[0], pts[-1]
    ab = b - a
    L = np.linalg.norm(ab)
    if L < 1e-12:
        d = np.linalg.norm(pts - a, axis=1)
    else:
        d = np.linalg.norm(np.cross(pts - a, ab / L), axis=1)
    i = int(np.argmax(d))
    if d[i] <= tol:
        return np.stack([a, b])
    left = simplify_path(pts[:i + 1], tol)
    right = simplify_path(pts[i:], tol)
    return np.concatenate([left[:-1], right])


@dataclass
class Waypoint:
    position: np.ndarray
    quaternion: np.ndarray
    gripper_open: bool


def plan_waypoints(maps: ValueMaps, start, *, exact_target=None, avoid_weight: float = 2.0,
                   simplify_tol: float = 0.015, max_segment: float = 0.25,
                   max_waypoints: int = 6) -> tuple[list[Waypoint], list[np.ndarray]]:
    """Plan over ``maps`` from world point ``start``; return (waypoints, voxel path).

    The voxel path's centres are simplified (RDP, ``simplify_tol`` metres or one voxel if
    larger), segments longer than
    ``max_segment`` are split, and at most ``max_waypoints`` are kept (evenly, always the last).
    The last waypoint is ``exact_target`` when given (the perceived sub-voxel point; VoxPoser
    likewise executes the target's exact position once its voxel is reached). The start voxel is
    dropped (the gripper is there). Rotation and gripper come from the maps at each waypoint."""
    path = greedy_path(maps, start, avoid_weight=avoid_weight)
    pts = np.array([maps.point(p) for p in path])
    pts[0] = np.asarray(start, float)
    if exact_target is not None:
        pts[-1] = np.asarray(exact_target, float)
    res = float(np.max(maps.bounds.resolution(maps.V)))
    keep = simplify_path(pts, max(simplify_tol, res))[1:]   # a voxel staircase is a straight line
    out: list[np.ndarray] = []
    prev = np.asarray(start, float)
    for p in keep:
        n = int(np.ceil(np.linalg.norm(p - prev) / max_segment))
        for t in np.linspace(0, 1, max(n, 1) + 1)[1:]:
            out.append(prev + (p - prev) * t)
        prev = p
    if not out:
        out = [pts[-1]]
    if len(out) > max_waypoints:
        idx = np.unique(np.round(np.linspace(0, len(out) - 1, max_waypoints)).astype(int))
        out = [out[i] for i in idx]
    wps = []
    for p in out:
        ijk = maps.index(p)
        wps.append(Waypoint(np.asarray(p, float), maps.rotation_at(ijk), maps.gripper_at(ijk)))
    return wps, path
