"""What VoxPoser's LMPs ``detect()``: entities from the perception stage, and their parts derived
geometrically from the detected points (never from the simulator's ground truth).

Every entity comes from the configured detector (``methods.perception.detection``; the default
``sim_mask`` is the renderer's instance-mask stand-in for OWL-ViT + SAM) run on each selected
camera; the masked pixels of all cameras are back-projected and fused into the entity's world
points. Parts:

- ``handle(which)``: the cabinet's points that protrude farthest along the front normal (the
  normal from the detector's front-face orientation estimate): points more than
  ``HANDLE_PROTRUSION`` in front of the front face (the 90th percentile of the points' offsets
  along the normal), clustered by height; ``"bottom"`` is the lowest cluster, ``"top"`` the
  highest. The bar's visible face is moved ``HANDLE_RADIUS`` back along the normal (its centre).
  When no protruding points are seen (a small image), the front face's centre line at a third
  of the cabinet's height, ``HANDLE_PROTRUSION`` out, stands in (what a language model would
  guess: the bottom drawer's handle is low on the front).
- ``top_plate()``: the highest points of the cabinet (within 1.5 cm of the maximum height).
- ``top_centre()``: the middle of the top plate's extent (where the stabilizing arm presses).
- ``handle_standoff()``: how far the handle bars stand in front of the drawer fronts.
- ``drawer_height()``: the spacing of the handle clusters (one drawer's height).
- objects (jar, lid, block, item): centroid, top height, horizontal principal axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from methods.perception.detection import front_points, make_detector

__all__ = ["Entity", "PerceivedScene", "HANDLE_PROTRUSION", "HANDLE_RADIUS"]

HANDLE_PROTRUSION = 0.02   # metres in front of the front face that count as the handle
HANDLE_RADIUS = 0.005      # the handle bar's half thickness
TOP_BAND = 0.015


@dataclass
class Entity:
    name: str
    points: np.ndarray              # (N, 3) fused world points of the detection masks
    centroid: np.ndarray            # (3,) the front camera's detection centroid
    orientation_yaw: float | None   # the front camera's front-face estimate (cabinet)
    score: float


class PerceivedScene:
    """The entities of one observation, by name, with their geometric parts."""

    def __init__(self, obs, detector: str = "sim_mask", detector_config: dict | None = None,
                 cameras=("front", "left_wrist", "right_wrist"), stand_in=None):
        self.obs = obs
        self.stand_in = stand_in
        self.detector_name = detector
        cfg = dict(detector_config or {})
        self.cameras = [c for c in cameras if c in obs.cameras]
        if "front" not in self.cameras and "front" in obs.cameras:
            self.cameras.insert(0, "front")
        self._detectors = {c: make_detector(detector, stand_in=stand_in, **{**cfg, "camera": c}) for c in self.cameras}
        self._cache: dict[str, Entity] = {}
        self._points = {c: front_points(obs.cameras[c]) for c in self.cameras}

    # -------------------------------------------------------------------- detection
    def detect(self, query: str, body: str | None = None) -> Entity:
        """The entity a text ``query`` names (``body``: the name the sim stand-ins look up)."""
        key = f"{query}|{body}"
        if key in self._cache:
            return self._cache[key]
        pts, main = [], None
        for c in self.cameras:
            det = self._detectors[c].detect(self.obs, query, target=body)
            if c == "front":
                main = det
            P, valid = self._points[c]
            m = np.asarray(det.mask, bool) & valid
            if m.any():
                pts.append(P[m])
        if main is None:
            main = det
        P = np.concatenate(pts) if pts else np.zeros((0, 3))
        e = Entity(query, P, np.asarray(main.centroid, float), main.orientation_yaw, float(main.score))
        self._cache[key] = e
        return e

    # -------------------------------------------------------------------- cabinet parts
    def cabinet(self) -> Entity:
        return self.detect("drawer frame", "cabinet")

    def front_normal(self) -> np.ndarray:
        yaw = self.cabinet().orientation_yaw
        if yaw is None:
            raise ValueError("the cabinet's detection has no front-face orientation estimate")
        return np.array([np.cos(yaw), np.sin(yaw), 0.0])

    def _local(self, P: np.ndarray) -> np.ndarray:
        """(u along the front normal, w lateral, z) coordinates of world points P."""
        n = self.front_normal()
        lat = np.array([-n[1], n[0], 0.0])
        return np.stack([P @ n, P @ lat, P[:, 2]], 1)

    def _world(self, u: float, w: float, z: float) -> np.ndarray:
        n = self.front_normal()
        lat = np.array([-n[1], n[0], 0.0])
        p = u * n + w * lat
        p[2] = z
        return p

    def _front_face_u(self, L: np.ndarray) -> float:
        return float(np.percentile(L[:, 0], 90))

    def handle_clusters(self) -> list[np.ndarray]:
        """The protruding points' clusters (world points), lowest first."""
        P = self.cabinet().points
        if len(P) < 10:
            return []
        L = self._local(P)
        face = self._front_face_u(L)
        h = P[L[:, 0] > face + HANDLE_PROTRUSION]
        if len(h) == 0:
            return []
        h = h[np.argsort(h[:, 2])]
        splits = np.flatnonzero(np.diff(h[:, 2]) > 0.03) + 1
        return [c for c in np.split(h, splits) if len(c) >= 2]

    def cabinet_extent(self) -> dict:
        L = self._local(self.cabinet().points)
        return {"face_u": self._front_face_u(L), "w_lo": float(np.percentile(L[:, 1], 1)),
                "w_hi": float(np.percentile(L[:, 1], 99)), "z_top": float(np.percentile(L[:, 2], 99.5)),
                "u_back": float(np.percentile(L[:, 0], 1))}

    def handle(self, which: str = "bottom") -> np.ndarray:
        """World position of the named drawer's handle (see the module docstring)."""
        cl = self.handle_clusters()
        n = self.front_normal()
        if cl:
            c = cl[0] if which == "bottom" else cl[-1] if which == "top" else cl[len(cl) // 2]
            L = self._local(c)
            u = float(np.max(L[:, 0]))
            return self._world(u, float(np.median(L[:, 1])), float(0.5 * (c[:, 2].min() + c[:, 2].max()))) - n * HANDLE_RADIUS
        ext = self.cabinet_extent()
        frac = {"bottom": 1 / 3, "middle": 0.55, "top": 0.8}[which]
        return self._world(ext["face_u"] + HANDLE_PROTRUSION + 0.02, 0.5 * (ext["w_lo"] + ext["w_hi"]),
                           ext["z_top"] * frac)

    def handle_standoff(self) -> float:
        """How far the handles stand in front of the drawer fronts (the bottom handle's bar centre
        less the front face, along the normal)."""
        n = self.front_normal()
        u = float(self.handle("bottom") @ n)
        return max(u - self.cabinet_extent()["face_u"], 0.0)

    def drawer_height(self) -> float:
        cl = self.handle_clusters()
        if len(cl) >= 2:
            zs = [0.5 * (c[:, 2].min() + c[:, 2].max()) for c in cl]
            return float(np.median(np.diff(zs)))
        return self.cabinet_extent()["z_top"] / 4

    def top_plate(self) -> np.ndarray:
        P = self.cabinet().points
        z = float(np.max(P[:, 2]))
        return P[P[:, 2] >= z - TOP_BAND]

    def top_centre(self) -> np.ndarray:
        """The middle of the top plate: the centre of its points' extent along the front normal
        and across it (0.5th to 99.5th percentiles: the wrist cameras see parts of it densely, so the mean is biased), at its height."""
        T = self.top_plate()
        L = self._local(T)
        lo, hi = np.percentile(L[:, :2], 0.5, axis=0), np.percentile(L[:, :2], 99.5, axis=0)
        return self._world(float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])), float(np.median(T[:, 2])))

    # -------------------------------------------------------------------- proprioception
    def gripper_position(self, arm: str) -> np.ndarray:
        """The arm's grasp point (between the fingertips) in this observation."""
        return np.asarray(self.obs.arms[arm].gripper_pose[:3], float).copy()

    # -------------------------------------------------------------------- objects
    def object_top(self, query: str, body: str | None = None) -> float:
        P = self.detect(query, body).points
        return float(np.percentile(P[:, 2], 99.5)) if len(P) else float(self.detect(query, body).centroid[2])

    def object_centre(self, query: str, body: str | None = None, fallback=None) -> np.ndarray:
        """Horizontal centre of the points' trimmed extent in their principal frame, at the
        middle of their height; with fewer than 10 points, ``fallback`` if given, else the
        detection's centroid."""
        e = self.detect(query, body)
        P = e.points
        if len(P) < 10:
            return np.asarray(fallback, float) if fallback is not None else e.centroid.copy()
        yaw = self.object_yaw(query, body)
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s], [s, c]])
        loc = P[:, :2] @ R
        lo, hi = np.percentile(loc, 2, axis=0), np.percentile(loc, 98, axis=0)
        xy = R @ ((lo + hi) / 2)
        return np.array([xy[0], xy[1], 0.5 * (np.percentile(P[:, 2], 1) + np.percentile(P[:, 2], 99))])

    def object_yaw(self, query: str, body: str | None = None) -> float:
        """Yaw of a box-like object's face: the minimum-area rectangle of its top points."""
        P = self.detect(query, body).points
        if len(P) < 10:
            return 0.0
        top = P[P[:, 2] >= np.percentile(P[:, 2], 99.5) - 0.01][:, :2]
        best, best_a = 0.0, np.inf
        for a in np.deg2rad(np.arange(0, 90, 2.0)):
            c, s = np.cos(a), np.sin(a)
            loc = top @ np.array([[c, -s], [s, c]])
            area = np.prod(np.ptp(loc, axis=0))
            if area < best_a:
                best, best_a = a, area
        return float(best)
