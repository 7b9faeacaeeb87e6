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

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from memix_stream.messages import matrix_to_quat, quat_to_matrix
from memix_stream.reader import Frame

_TEX = 128  # texels per texture side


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
    sx, sy = size[0] / (2 * half_min), size[1] / (2 * half_min)  # path scale per axis (>= 1)
    boxes = []
    n_boxes = int(rng.integers(4, 10))
    for _ in range(60):  # placement attempts
        if len(boxes) == n_boxes:
            break
        hs = np.array([rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.9)])
        ext = float(np.hypot(hs[0], hs[1]))
        island = rng.random() < 0.45
        if island:
            rad = rng.uniform(0.0, max(0.0, r_in - 0.3 - ext))
        else:  # along the walls (anywhere up to the wall; clipped inside below)
            rad = rng.uniform(r_out + 0.3 + ext, half_min + 0.5)
        ang = rng.uniform(0, 2 * np.pi)
        c = np.array([rad * np.cos(ang) * sx, rad * np.sin(ang) * sy, 0.0])
        c[:2] = np.clip(c[:2], lo[:2] + ext, hi[:2] - ext)
        # keep >= 0.3 m (+ the box's radius) between the box and the camera's band of paths:
        # in path-normalised coordinates (x / sx, y / sy) distances only shrink
        rho = float(np.hypot(c[0] / sx, c[1] / sy))
        if not (rho <= r_in - 0.3 - ext or rho >= r_out + 0.3 + ext):
            continue
        float_top = size[2] - hs[2] - 0.3
        if rng.random() < 0.25 and float_top > hs[2] + 0.5:  # a shelf-like floating box
            c[2] = rng.uniform(hs[2] + 0.5, float_top)
        else:
            c[2] = hs[2]
        boxes.append((c, hs, float(rng.uniform(0, np.pi))))
    spheres = []
    for _ in range(int(rng.integers(1, 4))):
        r = rng.uniform(0.15, 0.4)
        if r_in - 0.3 - r <= 0:
            continue
        ang, rad = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, r_in - 0.3 - r)
        centre = np.array([rad * np.cos(ang) * sx, rad * np.sin(ang) * sy, rng.uniform(r, 2.0)])
        spheres.append((centre, float(r)))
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


def _safe_inv(d: np.ndarray) -> np.ndarray:
    """1 / d with |d| < 1e-12 replaced by ±1e-12 (no infinities or NaN downstream)."""
    return 1.0 / np.where(np.abs(d) < 1e-12, np.where(d < 0, -1e-12, 1e-12), d)


def _argmin3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, index of min) of three arrays, first index on ties."""
    idx = np.where(a <= b, np.where(a <= c, 0, 2), np.where(b <= c, 1, 2))
    return np.minimum(np.minimum(a, b), c), idx


def _argmax3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    idx = np.where(a >= b, np.where(a >= c, 0, 2), np.where(b >= c, 1, 2))
    return np.maximum(np.maximum(a, b), c), idx


def render(
    scene: Scene, pose7: np.ndarray, k: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Render ``(rgb [H, W, 3] uint8, depth [H, W] float32 m)`` from pose ``[t, q(xyzw)]``.

    Vectorised ray casting (structure-of-arrays over pixels): room planes, yaw-rotated boxes
    (slab test), spheres; nearest hit wins.
    """
    rot = quat_to_matrix(pose7[3:])
    o = np.asarray(pose7[:3], dtype=np.float64)
    cu = (np.arange(width, dtype=np.float64) - k[0, 2]) / k[0, 0]
    cv = (np.arange(height, dtype=np.float64) - k[1, 2]) / k[1, 1]
    u = np.tile(cu, height)
    v = np.repeat(cv, width)
    # world ray directions with camera z = 1, so the ray parameter t is the z depth
    d = [rot[i, 0] * u + rot[i, 1] * v + rot[i, 2] for i in range(3)]
    inv = [_safe_inv(c) for c in d]
    lo, hi = scene.room_lo, scene.room_hi
    tw = [np.where(d[a] > 0, (hi[a] - o[a]) * inv[a], (lo[a] - o[a]) * inv[a]) for a in range(3)]
    best, axis = _argmin3(*tw)
    px, py, pz = (o[a] + best * d[a] for a in range(3))
    positive = np.choose(axis, [d[0] > 0, d[1] > 0, d[2] > 0])
    surf = axis * 2 + positive
    sign = np.where(positive, -1.0, 1.0)
    nx, ny, nz = (np.where(axis == a, sign, 0.0) for a in range(3))
    tu = np.where(axis == 0, py, px)
    tv = np.where(axis == 2, py, pz)
    for bi, (c, hs, yaw) in enumerate(scene.boxes):
        cy, sy = np.cos(yaw), np.sin(yaw)
        ox, oy, oz = o - c
        ol = (cy * ox + sy * oy, -sy * ox + cy * oy, oz)
        dl = (cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2])
        il = (_safe_inv(dl[0]), _safe_inv(dl[1]), inv[2])
        t1 = [(-hs[a] - ol[a]) * il[a] for a in range(3)]
        t2 = [(hs[a] - ol[a]) * il[a] for a in range(3)]
        tnear, ax = _argmax3(*(np.minimum(t1[a], t2[a]) for a in range(3)))
        tfar = np.minimum(
            np.minimum(np.maximum(t1[0], t2[0]), np.maximum(t1[1], t2[1])), np.maximum(t1[2], t2[2])
        )
        hit = (tnear <= tfar) & (tnear > 1e-6) & (tnear < best)
        if not hit.any():
            continue
        th, axh = tnear[hit], ax[hit]
        q = [ol[a] + th * dl[a][hit] for a in range(3)]
        sgn = np.where(np.choose(axh, [dl[0][hit], dl[1][hit], dl[2][hit]]) > 0, -1.0, 1.0)
        nlx, nly, nlz = (np.where(axh == a, sgn, 0.0) for a in range(3))
        best[hit], surf[hit] = th, 6 + bi
        nx[hit], ny[hit], nz[hit] = cy * nlx - sy * nly, sy * nlx + cy * nly, nlz
        tu[hit] = np.where(axh == 0, q[1], q[0]) + axh * 7.0  # each face its own texture patch
        tv[hit] = np.where(axh == 2, q[1], q[2])
    for si, (c, r) in enumerate(scene.spheres):
        oc = o - c
        a2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        b = d[0] * oc[0] + d[1] * oc[1] + d[2] * oc[2]
        disc = b * b - a2 * (oc @ oc - r * r)
        t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0.0))) / a2, np.inf)
        hit = (t > 1e-6) & (t < best)
        if not hit.any():
            continue
        th = t[hit]
        p = [o[a] + th * d[a][hit] - c[a] for a in range(3)]
        best[hit], surf[hit] = th, 6 + len(scene.boxes) + si
        nx[hit], ny[hit], nz[hit] = p[0] / r, p[1] / r, p[2] / r
        tu[hit], tv[hit] = np.arctan2(p[1], p[0]) * r, p[2]
    sc = scene.tex_scale[surf]
    iu = np.floor(tu * sc).astype(np.int64) % _TEX
    iv = np.floor(tv * sc).astype(np.int64) % _TEX
    albedo = scene.textures[surf, iv, iu]
    lx, ly, lz = (scene.light[a] - (o[a] + best * d[a]) for a in range(3))
    dist = np.sqrt(lx * lx + ly * ly + lz * lz)
    lam = np.clip((nx * lx + ny * ly + nz * lz) / dist, 0.0, 1.0)
    shade = (0.35 + 0.9 * lam / (1.0 + 0.04 * dist * dist)).astype(np.float32)
    rgb = np.clip(albedo * shade[:, None], 0.0, 1.0)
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
    _check_args(frames, width, height, fps, min_frames=0)
    for fr, _ in _frames(frames, width, height, seed, revisits, fps, fov_deg):
        yield fr


def _check_args(frames: int, width: int, height: int, fps: float, *, min_frames: int) -> None:
    if frames < min_frames or width < 2 or height < 2:
        raise ValueError(
            f"need frames >= {min_frames} and an image of at least 2x2, got {frames} frames, "
            f"{width}x{height}"
        )
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive number, got {fps}")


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

    _check_args(frames, width, height, fps, min_frames=1)  # a stream file has a frame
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
