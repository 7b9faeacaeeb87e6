"""Procedural textured rooms rendered by exact ray casting (the training data source).

Each sequence is a closed box room with yaw-rotated boxes standing on the floor, every
surface carrying its own procedural texture (checker / stripes / blobs) and simple
Lambertian shading from a ceiling light. A camera flies a smooth random trajectory inside
the free space. Everything is exact: depth is the z of the first hit along each pixel ray.

Conventions:
    * Camera axes are OpenCV (x right, y down, z forward). The world's y axis points down
      too, so the floor is the plane ``y = +floor`` and the ceiling ``y = -ceil``.
    * Poses are camera-to-world 4×4 float64 matrices.
    * Intrinsics ``K`` is 3×3 float64 in pixels for the rendered resolution; pixel (u, v)
      has its centre at ``(u + 0.5, v + 0.5)``.

Shapes: ``rgb [T, H, W, 3] uint8``, ``depth [T, H, W] float32`` (metres, > 0),
``c2w [T, 4, 4] float64``, ``K [3, 3] float64``.

This module is deliberately independent of the rest of memix (numpy only) so that the
trainer can run before, and regardless of, the stream package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SynthSequence:
    """One rendered sequence (see module docstring for shapes and conventions)."""

    rgb: np.ndarray
    depth: np.ndarray
    c2w: np.ndarray
    K: np.ndarray


@dataclass
class _Box:
    center: np.ndarray  # [3] world position of the box centre
    half: np.ndarray  # [3] half extents in the box frame
    yaw: float  # rotation about the world y axis (radians)
    surface: int  # index of the first of its surface ids (box uses one id)


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _slab(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Ray / axis-aligned box slab test. o, d: [R, 3]. Returns (t_near, t_far, axis_near)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - o) * inv
        t1 = (hi - o) * inv
    tmin = np.minimum(t0, t1)
    tmax = np.maximum(t0, t1)
    axis = np.argmax(tmin, axis=1)
    return tmin.max(axis=1), tmax.min(axis=1), axis


class Room:
    """A random room: walls, floor, ceiling and a few boxes, each with its own texture."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.size = np.array(
            [rng.uniform(4.0, 7.0), rng.uniform(2.5, 3.2), rng.uniform(4.0, 7.0)]
        )  # x, y(height), z
        self.lo = np.array([-self.size[0] / 2, -self.size[1], -self.size[2] / 2])
        self.hi = np.array([self.size[0] / 2, 0.0, self.size[2] / 2])  # floor at y = 0
        self.boxes: list[_Box] = []
        n_boxes = int(rng.integers(3, 7))
        for i in range(n_boxes):
            half = np.array([rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.7)])
            cx = rng.uniform(self.lo[0] + 0.5, self.hi[0] - 0.5)
            cz = rng.uniform(self.lo[2] + 0.5, self.hi[2] - 0.5)
            center = np.array([cx, -half[1], cz])
            self.boxes.append(_Box(center, half, float(rng.uniform(0, np.pi)), 6 + i))
        n_surf = 6 + n_boxes
        # texture parameters per surface
        self.base = rng.uniform(0.15, 0.95, size=(n_surf, 3))
        self.alt = np.clip(self.base * rng.uniform(0.3, 0.8, size=(n_surf, 1)), 0, 1)
        self.alt = np.where(rng.random((n_surf, 1)) < 0.5, self.alt, rng.uniform(0, 1, (n_surf, 3)))
        self.kind = rng.integers(0, 3, size=n_surf)  # 0 checker, 1 stripes, 2 blobs
        self.period = rng.uniform(0.15, 0.6, size=n_surf)
        self.phase = rng.uniform(0, 10, size=(n_surf, 3))
        self.light = np.array(
            [rng.uniform(-1, 1), -self.size[1] + 0.2, rng.uniform(-1, 1)], dtype=np.float64
        )

    def free(self, p: np.ndarray, margin: float = 0.35) -> bool:
        """True if world point p is inside the room and outside every box, with a margin."""
        if np.any(p < self.lo + margin) or np.any(p > self.hi - margin):
            return False
        for b in self.boxes:
            q = _rot_y(-b.yaw) @ (p - b.center)
            if np.all(np.abs(q) < b.half + margin):
                return False
        return True

    def cast(self, o: np.ndarray, d: np.ndarray):
        """First hit of rays o + t·d. Returns (t [R], normal [R,3], surface id [R], hit [R,3])."""
        # room interior: exit distance of the room box, wall = axis/sign of exit
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0 = (self.lo - o) * inv
            t1 = (self.hi - o) * inv
        tfar = np.maximum(t0, t1)
        axis = np.argmin(tfar, axis=1)
        rows = np.arange(len(o))
        t = tfar[rows, axis]
        sign = np.sign(d[rows, axis])
        normal = np.zeros_like(o)
        normal[rows, axis] = -sign
        surf = axis * 2 + (sign > 0).astype(np.int64)
        for b in self.boxes:
            r = _rot_y(-b.yaw)
            ob = (o - b.center) @ r.T
            db = d @ r.T
            tn, tf, ax = _slab(ob, db, -b.half, b.half)
            hit = (tn <= tf) & (tn > 1e-4) & (tn < t)
            if not np.any(hit):
                continue
            t = np.where(hit, tn, t)
            nb = np.zeros_like(o)
            nb[rows, ax] = -np.sign(db[rows, ax])
            nw = nb @ r  # back to world
            normal = np.where(hit[:, None], nw, normal)
            surf = np.where(hit, b.surface, surf)
        return t, normal, surf, o + t[:, None] * d

    def shade(self, hit: np.ndarray, normal: np.ndarray, surf: np.ndarray) -> np.ndarray:
        """Texture × Lambert shading, [R, 3] floats in [0, 1]."""
        per = self.period[surf][:, None]
        q = hit / per + self.phase[surf]
        # project onto the two in-surface axes (drop the normal's dominant axis)
        dom = np.argmax(np.abs(normal), axis=1)
        keep = np.stack([(dom + 1) % 3, (dom + 2) % 3], axis=1)
        uv = np.take_along_axis(q, keep, axis=1)
        checker = (np.floor(uv[:, 0]) + np.floor(uv[:, 1])) % 2
        stripes = (np.floor(uv[:, 0] + 0.5 * np.sin(uv[:, 1])) % 2).astype(np.float64)
        blobs = 0.5 + 0.5 * np.sin(2.1 * uv[:, 0]) * np.sin(1.7 * uv[:, 1] + np.cos(uv[:, 0]))
        kind = self.kind[surf]
        m = np.where(kind == 0, checker, np.where(kind == 1, stripes, blobs))[:, None]
        col = self.base[surf] * m + self.alt[surf] * (1 - m)
        to_l = self.light - hit
        dist = np.linalg.norm(to_l, axis=1, keepdims=True)
        lam = np.clip((to_l / dist * normal).sum(1, keepdims=True), 0, 1)
        light = 0.35 + 0.65 * lam * np.clip(3.0 / (0.5 + dist), 0, 1.5)
        return np.clip(col * light, 0, 1)


def _trajectory(room: Room, rng: np.random.Generator, n: int, speed: float) -> np.ndarray:
    """Smooth random camera-to-world poses inside the room's free space, [n, 4, 4]."""
    for _ in range(200):
        p = rng.uniform(room.lo + 0.8, room.hi - 0.8)
        p[1] = -rng.uniform(1.0, 1.8)
        if room.free(p, 0.5):
            break
    yaw = rng.uniform(0, 2 * np.pi)
    pitch = rng.uniform(-0.15, 0.15)
    v = rng.normal(size=3) * np.array([1, 0.2, 1])
    v = v / (np.linalg.norm(v) + 1e-9) * speed
    wyaw = rng.normal() * 0.03
    out = np.zeros((n, 4, 4))
    for i in range(n):
        roll = 0.05 * np.sin(0.05 * i + yaw)
        r = _rot_y(yaw) @ _rot_x(pitch) @ _rot_z(roll)
        out[i] = np.eye(4)
        out[i, :3, :3] = r
        out[i, :3, 3] = p
        # smooth random walk on velocity and angular velocity
        v = 0.92 * v + rng.normal(size=3) * np.array([1, 0.15, 1]) * speed * 0.3
        nv = np.linalg.norm(v)
        if nv > 1.5 * speed:
            v *= 1.5 * speed / nv
        wyaw = 0.9 * wyaw + rng.normal() * 0.012
        yaw += float(np.clip(wyaw, -0.08, 0.08))
        pitch = float(np.clip(0.95 * pitch + rng.normal() * 0.01, -0.3, 0.3))
        nxt = p + v
        if not room.free(nxt, 0.4):
            v = -v + rng.normal(size=3) * speed * 0.2
            nxt = p + v
            if not room.free(nxt, 0.3):
                nxt = p
        p = nxt
    return out


def intrinsics(width: int = 64, height: int = 48, hfov_deg: float = 65.0) -> np.ndarray:
    """Pinhole K for a horizontal field of view (pixels, principal point at the centre)."""
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def render(
    seed: int,
    num_frames: int,
    width: int = 64,
    height: int = 48,
    speed: float | None = None,
    supersample: int = 2,
) -> SynthSequence:
    """Render one sequence, deterministic in ``seed``.

    Args:
        seed: scene + trajectory seed (training and held-out streams use disjoint seeds).
        num_frames: T.
        width, height: image size in pixels.
        speed: mean camera speed in metres per frame (default: drawn in [0.02, 0.07]).
        supersample: RGB antialiasing factor per axis (depth uses pixel centres).
    """
    rng = np.random.default_rng(seed)
    room = Room(rng)
    if speed is None:
        speed = float(rng.uniform(0.02, 0.07))
    c2w = _trajectory(room, rng, num_frames, speed)
    K = intrinsics(width, height)
    s = supersample
    us = (np.arange(width * s) + 0.5) / s
    vs = (np.arange(height * s) + 0.5) / s
    uu, vv = np.meshgrid(us, vs)
    rays_ss = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    uc, vc = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_c = np.stack([(uc - K[0, 2]) / K[0, 0], (vc - K[1, 2]) / K[1, 1], np.ones_like(uc)], -1)
    rgb = np.zeros((num_frames, height, width, 3), np.uint8)
    depth = np.zeros((num_frames, height, width), np.float32)
    for i in range(num_frames):
        r, t = c2w[i, :3, :3], c2w[i, :3, 3]
        d = rays_ss.reshape(-1, 3) @ r.T
        o = np.broadcast_to(t, d.shape)
        _, nrm, surf, hit = room.cast(o, d)
        col = room.shade(hit, nrm, surf).reshape(height, s, width, s, 3).mean((1, 3))
        rgb[i] = np.round(col * 255).astype(np.uint8)
        dc = rays_c.reshape(-1, 3) @ r.T
        tc, *_ = room.cast(np.broadcast_to(t, dc.shape), dc)
        depth[i] = tc.reshape(height, width).astype(np.float32)  # ray z = 1 → t is depth
    return SynthSequence(rgb=rgb, depth=depth, c2w=c2w, K=K)
