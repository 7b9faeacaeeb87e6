"""Procedural scenes rendered analytically: exact RGB, depth, intrinsics and poses.

A scene (one per seed) is a room (floor, ceiling, four walls) holding yaw-rotated boxes and
spheres, every surface with its own procedural texture, lit by a fixed point light plus
ambient light (so shading is consistent across frames). The camera follows a smooth
trajectory inside the free space of the room; with ``revisits=True`` it runs a closed loop
repeatedly, so later frames see exactly the viewpoints of earlier ones.

Conventions: world z up, metres. Camera axes OpenCV (x right, y down, z forward); poses are
camera-to-world. Depth is the z distance along the optical axis (float32 metres), every pixel
valid. Pixel (i, j) is the ray through column i, row j: ``((i - cx) / fx, (j - cy) / fy, 1)``.
The rotation used for rendering is exactly ``quat_to_matrix(q)`` of the stored quaternion,
so the pose read back from a file is bit-identical to the one rendered.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from memix_stream.messages import matrix_to_quat, quat_to_matrix
from memix_stream.reader import Frame

_TEX = 128  # texels per texture side
_UV = np.array([[1, 2], [0, 2], [0, 1]])  # texture axes for each hit-normal axis


@dataclass(frozen=True)
class Scene:
    """A room with objects. ``textures``: [n_surfaces, T, T, 3] float32 in [0, 1]."""

    room_lo: np.ndarray  # [3]
    room_hi: np.ndarray  # [3]
    boxes: tuple[tuple[np.ndarray, np.ndarray, float], ...]  # (centre [3], half size [3], yaw rad)
    spheres: tuple[tuple[np.ndarray, float], ...]  # (centre [3], radius)
    textures: np.ndarray
    tex_scale: np.ndarray  # [n_surfaces] texels per metre
    light: np.ndarray  # [3] point light position
    path_radius: tuple[float, float]  # camera keeps this distance band from the room centre
    seed: int


def _texture(rng: np.random.Generator) -> np.ndarray:
    t = _TEX
    yy, xx = np.mgrid[0:t, 0:t].astype(np.float32) / t
    c1, c2, c3 = rng.uniform(0.05, 0.95, size=(3, 3)).astype(np.float32)
    kind = rng.integers(0, 5)
    if kind == 0:  # checker
        n = rng.choice([4, 8, 16])
        m = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(np.float32)
    elif kind == 1:  # stripes at an angle
        a = rng.uniform(0, np.pi)
        f = rng.choice([3, 5, 8, 12])
        m = 0.5 + 0.5 * np.sin(2 * np.pi * f * (np.cos(a) * xx + np.sin(a) * yy))
    elif kind == 2:  # bricks
        rows = rng.choice([6, 8, 12])
        yr = yy * rows
        off = (np.floor(yr) % 2) * 0.5
        xr = xx * rows / 2 + off
        m = ((np.abs(xr - np.round(xr)) > 0.06) & (np.abs(yr - np.round(yr)) > 0.08)).astype(
            np.float32
        )
    elif kind == 3:  # polka dots
        n = rng.choice([4, 6, 10])
        d = np.hypot((xx * n) % 1 - 0.5, (yy * n) % 1 - 0.5)
        m = (d < rng.uniform(0.2, 0.4)).astype(np.float32)
    else:  # smooth blobs
        m = np.zeros_like(xx)
    g = rng.random((8, 8)).astype(np.float32)  # periodic value noise, bilinear
    gx, gy = xx * 8, yy * 8
    x0, y0 = np.floor(gx).astype(int), np.floor(gy).astype(int)
    fx, fy = gx - x0, gy - y0
    x1, y1 = (x0 + 1) % 8, (y0 + 1) % 8
    x0, y0 = x0 % 8, y0 % 8
    noise = (g[y0, x0] * (1 - fx) + g[y0, x1] * fx) * (1 - fy) + (
        g[y1, x0] * (1 - fx) + g[y1, x1] * fx
    ) * fy
    if kind == 4:
        m = noise
    img = c1 * m[..., None] + c2 * (1 - m[..., None])
    img = img * (0.75 + 0.5 * noise[..., None]) + 0.15 * (noise[..., None] - 0.5) * c3
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def make_scene(seed: int = 0) -> Scene:
    """The procedural room for ``seed`` (deterministic)."""
    rng = np.random.default_rng(seed)
    size = np.array([rng.uniform(4.0, 8.0), rng.uniform(4.0, 8.0), rng.uniform(2.5, 3.5)])
    lo, hi = (
        np.array([-size[0] / 2, -size[1] / 2, 0.0]),
        np.array([size[0] / 2, size[1] / 2, size[2]]),
    )
    half_min = float(min(size[:2]) / 2)
    r_in, r_out = 0.45 * half_min, 0.62 * half_min
    boxes = []
    for _ in range(int(rng.integers(4, 9))):
        hs = np.array([rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.9)])
        ext = float(np.hypot(hs[0], hs[1]))
        if rng.random() < 0.5 and r_in - 0.3 - ext > 0.05:  # centre island
            rad = rng.uniform(0.0, r_in - 0.3 - ext)
        else:  # along the walls
            rad = (
                rng.uniform(r_out + 0.3 + ext, half_min - 0.05)
                if r_out + 0.3 + ext < half_min - 0.05
                else None
            )
            if rad is None:
                continue
        ang = rng.uniform(0, 2 * np.pi)
        c = np.array(
            [
                rad * np.cos(ang) * size[0] / (2 * half_min),
                rad * np.sin(ang) * size[1] / (2 * half_min),
                0,
            ]
        )
        c[:2] = np.clip(c[:2], lo[:2] + ext, hi[:2] - ext)
        c[2] = hs[2] if rng.random() < 0.75 else rng.uniform(hs[2] + 0.5, size[2] - hs[2] - 0.3)
        boxes.append((c, hs, float(rng.uniform(0, np.pi))))
    spheres = []
    for _ in range(int(rng.integers(1, 4))):
        r = rng.uniform(0.15, 0.4)
        ang, rad = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, max(0.05, r_in - 0.3 - r))
        spheres.append(
            (np.array([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(r, 2.0)]), float(r))
        )
    n_surf = 6 + len(boxes) + len(spheres)
    textures = np.stack([_texture(rng) for _ in range(n_surf)])
    tex_scale = rng.uniform(20.0, 48.0, size=n_surf)
    light = np.array(
        [rng.uniform(-0.3, 0.3) * size[0], rng.uniform(-0.3, 0.3) * size[1], size[2] - 0.2]
    )
    return Scene(
        lo, hi, tuple(boxes), tuple(spheres), textures, tex_scale, light, (r_in, r_out), seed
    )


def intrinsics(width: int, height: int, fov_deg: float = 65.0) -> np.ndarray:
    """Pinhole K [3, 3] float64: horizontal field of view ``fov_deg``, centred principal point."""
    f = (width / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def trajectory(
    scene: Scene, frames: int, *, revisits: bool = False, seed: int = 0
) -> Iterator[np.ndarray]:
    """Yield camera-to-world poses as 7-vectors ``[tx, ty, tz, qx, qy, qz, qw]`` (smooth)."""
    rng = np.random.default_rng([seed, 1])
    r_in, r_out = scene.path_radius
    sx = (scene.room_hi[0] - scene.room_lo[0]) / 2
    sy = (scene.room_hi[1] - scene.room_lo[1]) / 2
    norm = min(sx, sy)
    w = rng.uniform(0.5, 1.5, size=6)
    ph = rng.uniform(0, 2 * np.pi, size=6)
    period = int(np.clip(frames // 3, 60, 300)) if revisits else 0
    direction = 1.0 if rng.random() < 0.5 else -1.0
    speed = 2 * np.pi / rng.uniform(240, 420)  # radians of the loop per frame
    for i in range(frames):
        s = 2 * np.pi * (i % period) / period if revisits else speed * i
        a = direction * s + ph[0] + 0.15 * np.sin(w[0] * s + ph[1])
        rad = r_in + (r_out - r_in) * (0.5 + 0.5 * np.sin(w[1] * s + ph[2]))
        pos = np.array(
            [
                rad * np.cos(a) * sx / norm,
                rad * np.sin(a) * sy / norm,
                1.3 + 0.3 * np.sin(w[2] * s + ph[3]),
            ]
        )
        # look mostly towards the room centre, sometimes sweeping to the side walls
        sweep = 1.1 * np.sin(w[3] * s + ph[4])
        look_a = a + np.pi + sweep
        tgt = pos + np.array(
            [np.cos(look_a), np.sin(look_a), -0.15 + 0.2 * np.sin(w[4] * s + ph[5])]
        )
        fwd = (tgt - pos) / np.linalg.norm(tgt - pos)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        roll = 0.08 * np.sin(w[5] * s)
        cr, sr = np.cos(roll), np.sin(roll)
        right, down = cr * right + sr * down, -sr * right + cr * down
        q = matrix_to_quat(np.stack([right, down, fwd], axis=1))
        yield np.concatenate([pos, q])


def render(
    scene: Scene, pose7: np.ndarray, k: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Render ``(rgb [H, W, 3] uint8, depth [H, W] float32 m)`` from pose ``[t, q(xyzw)]``."""
    rot = quat_to_matrix(pose7[3:])
    o = np.asarray(pose7[:3], dtype=np.float64)
    jj, ii = np.mgrid[0:height, 0:width]
    dc = np.stack(
        [(ii - k[0, 2]) / k[0, 0], (jj - k[1, 2]) / k[1, 1], np.ones_like(ii, dtype=np.float64)], -1
    )
    d = dc.reshape(-1, 3) @ rot.T  # world directions; ray parameter t = camera z depth
    n = d.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        # room: exit through the nearest wall
        tw = np.where(d > 0, (scene.room_hi - o) * inv, (scene.room_lo - o) * inv)
        tw = np.where(np.isfinite(tw), tw, np.inf)
    axis = np.argmin(tw, axis=1)
    best = tw[np.arange(n), axis]
    surf = axis * 2 + (d[np.arange(n), axis] > 0)
    local = o + best[:, None] * d
    normal = np.zeros((n, 3))
    normal[np.arange(n), axis] = -np.sign(d[np.arange(n), axis])
    uv_axes = _UV[axis]
    u = local[np.arange(n), uv_axes[:, 0]]
    v = local[np.arange(n), uv_axes[:, 1]]
    for bi, (c, hs, yaw) in enumerate(scene.boxes):
        cy, sy = np.cos(yaw), np.sin(yaw)
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        ol, dl = (o - c) @ rz, d @ rz
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-hs - ol) / dl, (hs - ol) / dl
        tmin, tmax = np.fmin(t1, t2), np.fmax(t1, t2)
        tnear, tfar = np.nanmax(tmin, axis=1), np.nanmin(tmax, axis=1)
        hit = (tnear <= tfar) & (tnear > 1e-6) & (tnear < best)
        if not hit.any():
            continue
        ax = np.nanargmax(tmin[hit], axis=1)
        th = tnear[hit]
        pl = ol + th[:, None] * dl[hit]
        m = np.arange(len(th))
        nl = np.zeros((len(th), 3))
        nl[m, ax] = -np.sign(dl[hit][m, ax])
        best[hit], surf[hit] = th, 6 + bi
        normal[hit] = nl @ rz.T
        u[hit], v[hit] = pl[m, _UV[ax, 0]] + ax * 7.0, pl[m, _UV[ax, 1]]
    for si, (c, r) in enumerate(scene.spheres):
        oc = o - c
        a = np.einsum("ij,ij->i", d, d)
        b = d @ oc
        disc = b * b - a * (oc @ oc - r * r)
        ok = disc > 0
        t = np.full(n, np.inf)
        t[ok] = (-b[ok] - np.sqrt(disc[ok])) / a[ok]
        hit = (t > 1e-6) & (t < best)
        if not hit.any():
            continue
        p = o + t[hit, None] * d[hit] - c
        best[hit], surf[hit] = t[hit], 6 + len(scene.boxes) + si
        normal[hit] = p / r
        u[hit], v[hit] = np.arctan2(p[:, 1], p[:, 0]) * r, p[:, 2]
    sc = scene.tex_scale[surf]
    tu = np.floor(u * sc).astype(np.int64) % _TEX
    tv = np.floor(v * sc).astype(np.int64) % _TEX
    albedo = scene.textures[surf, tv, tu]
    pt = o + best[:, None] * d
    to_l = scene.light - pt
    dist = np.linalg.norm(to_l, axis=1)
    lam = np.clip(np.einsum("ij,ij->i", normal, to_l) / dist, 0.0, 1.0)
    shade = 0.35 + 0.9 * lam / (1.0 + 0.04 * dist * dist)
    rgb = np.clip(albedo * shade[:, None].astype(np.float32), 0.0, 1.0)
    rgb8 = (rgb * 255.0 + 0.5).astype(np.uint8).reshape(height, width, 3)
    return rgb8, best.astype(np.float32).reshape(height, width)


def generate(
    frames: int,
    *,
    width: int = 64,
    height: int = 48,
    seed: int = 0,
    revisits: bool = False,
    fps: float = 30.0,
    fov_deg: float = 65.0,
) -> Iterator[Frame]:
    """Yield ``frames`` synthetic :class:`Frame` s (lazily: constant memory in ``frames``).

    Timestamps are ``i * round(1e9 / fps)`` ns; intrinsics, depth and poses are exact.
    """
    if frames < 0 or width < 2 or height < 2:
        raise ValueError(
            f"need frames >= 0 and an image of at least 2x2, got {frames}, {width}x{height}"
        )
    for fr, _ in _frames(frames, width, height, seed, revisits, fps, fov_deg):
        yield fr


def _frames(
    frames: int, width: int, height: int, seed: int, revisits: bool, fps: float, fov_deg: float
) -> Iterator[tuple[Frame, np.ndarray]]:
    scene = make_scene(seed)
    k = intrinsics(width, height, fov_deg)
    dt = round(1e9 / fps)
    for i, p7 in enumerate(trajectory(scene, frames, revisits=revisits, seed=seed)):
        rgb, depth = render(scene, p7, k, width, height)
        pose = np.eye(4)
        pose[:3, :3] = quat_to_matrix(p7[3:])
        pose[:3, 3] = p7[:3]
        yield Frame(i, i * dt, rgb, k.copy(), depth, pose), p7


def write(
    path: str | os.PathLike,
    frames: int,
    *,
    width: int = 64,
    height: int = 48,
    seed: int = 0,
    revisits: bool = False,
    fps: float = 30.0,
    fov_deg: float = 65.0,
    image_format: str = "raw",
) -> int:
    """Render ``frames`` frames into a memix stream file (atomically); returns the count.

    Poses are stored as the exact quaternions rendered, so reading gives the rendered poses
    bit for bit.
    """
    from memix_stream.recorder import Recorder

    meta = {
        "source": "synth",
        "sequence": f"seed{seed}",
        "synth": f"frames={frames} width={width} height={height} seed={seed} revisits={revisits} "
        f"fps={fps} fov_deg={fov_deg}",
    }
    n = 0
    with Recorder(path, image_format=image_format, metadata=meta) as rec:
        for fr, p7 in _frames(frames, width, height, seed, revisits, fps, fov_deg):
            rec.add_frame(
                fr.timestamp_ns, fr.image, depth=fr.depth, intrinsics=fr.intrinsics, pose=p7
            )
            n += 1
    return n
