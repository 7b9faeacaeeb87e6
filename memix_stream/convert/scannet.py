"""ScanNet v2, three layouts.

* **Python SensReader export** (``reader.py`` / ``SensorData.export_*``): ``color/<n>.jpg``,
  ``depth/<n>.png`` (uint16 mm, 0 invalid), ``pose/<n>.txt`` (4×4 camera-to-world),
  ``intrinsic/intrinsic_color.txt`` and ``intrinsic_depth.txt`` (4×4). ``<n>`` is the frame
  number in the ``.sens`` (a ``frame_skip`` export has gaps).
* **C++ SensReader output**: ``frame-<n>.color.jpg``, ``frame-<n>.depth.pgm`` (16-bit PGM,
  ``m_depthShift`` units per metre, 1000), ``frame-<n>.pose.txt`` and ``_info.txt`` (the
  calibration and sensor sizes): the same content under other names.
* **Eval subset** (CUT3R/TTT3R): ``color_<N>/frame_0000.jpg``, ``depth_<N>/frame_0000.png``
  and ``pose_<N>.txt`` with one flattened 4×4 (16 numbers; or 12 = 3×4) per line; no
  calibration.

Frame ``<n>`` of an export is at ``n · round(1e9 / fps)`` ns (fps 30, the sensor rate); eval
subset frame i at ``i · round(1e9 / fps)``. ``-inf``/``nan`` poses are left out (frame kept,
``poses_skipped_non_finite``), missing pose files counted (``poses_missing``). Colour JPEGs are
stored unchanged; the frames carry the colour camera's K (rescaled to the stored image size if
the export resized the images, see :mod:`memix_stream.convert.scannet_calib`); depth keeps the
depth camera's resolution, and its K is the metadata's ``depth_intrinsics`` (``depth_size``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from memix_stream.convert.calibration import FitChecker, describe
from memix_stream.convert.common import (
    ConvertError,
    frame_period_ns,
    image_bytes,
    image_size,
    natural_key,
    parse_intrinsics,
    read_depth_png,
    read_matrix,
    require_dir,
    text_lines,
)
from memix_stream.convert.report import ConvertLog
from memix_stream.convert.scannet_calib import (
    fit_to_images,
    info_matrix,
    info_size,
    read_info,
)
from memix_stream.recorder import Recorder

_CPP = re.compile(r"frame-(\d+)\.color\.jpg")
_Item = tuple[int, Path, "Path | None", "Path | np.ndarray | None"]


def _pose_lines(path: Path) -> list[np.ndarray]:
    poses = []
    for i, line in enumerate(text_lines(path)):
        if not line.strip():
            continue
        try:
            v = np.array([float(x) for x in line.split()], dtype=np.float64)
        except ValueError:
            raise ConvertError(f"{path}: line {i + 1} is not numbers") from None
        if v.size not in (12, 16):
            raise ConvertError(f"{path}: line {i + 1} has {v.size} numbers, expected 12 or 16")
        m = np.eye(4)
        m[: v.size // 4] = v.reshape(-1, 4)
        poses.append(m)
    return poses


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    log: ConvertLog,
    fps: float = 30.0,
    intrinsics: str | None = None,
    subset: str | None = None,
    **_: object,
) -> None:
    """Convert one ScanNet scene directory (any of the three layouts)."""
    root = require_dir(src)
    k_user = parse_intrinsics(intrinsics)
    period = frame_period_ns(fps)
    meta = {"source": "scannet", "sequence": root.name, "depth_source": "uint16 mm, 0 invalid"}
    if (root / "color").is_dir():
        items, k, notes = _python_export(root, log, meta, k_user)
    elif any(root.glob("frame-*.color.jpg")):
        items, k, notes = _cpp_export(root, log, meta, k_user)
    else:
        items, k, notes = _eval_subset(root, log, meta, k_user, subset)
    if not items:
        raise ConvertError(f"{root}: no colour images found")
    numbered = meta["layout"] != "eval subset" and "frame_numbers" not in meta
    meta["timestamps"] = (
        f"frame number * {period} ns (no timestamps in the export)"
        if numbered
        else f"frame_index * {period} ns (no timestamps in the dataset)"
    )
    _write(root, Path(out), log, meta, items, k, period, notes)


def _python_export(
    root: Path, log: ConvertLog, meta: dict[str, str], k: np.ndarray | None
) -> tuple[list[_Item], np.ndarray | None, list[str]]:
    files = sorted(root.glob("color/*.jpg"), key=lambda p: natural_key(p.name))
    if all(c.stem.isdigit() for c in files):  # SensReader names: the frame number
        colors = sorted((int(c.stem), c) for c in files)
    else:  # renamed by another tool: positions (natural order), said in the metadata
        colors = list(enumerate(files))
        meta["frame_numbers"] = "positions (colour file names are not frame numbers)"
    meta["layout"] = "export"
    meta["depth_files"] = "depth/<n>.png"
    depth_of = {p.stem: p for p in root.glob("depth/*.png")}
    items = [(n, c, depth_of.get(c.stem), root / "pose" / f"{c.stem}.txt") for n, c in colors]
    info_path = next(
        (p for p in (root / "_info.txt", root / f"{root.name}.txt") if p.is_file()), None
    )
    info = read_info(info_path) if info_path else {}
    kc_path = root / "intrinsic" / "intrinsic_color.txt"
    kd_path = root / "intrinsic" / "intrinsic_depth.txt"
    kc = read_matrix(kc_path)[:3, :3] if kc_path.is_file() else None
    kd = read_matrix(kd_path)[:3, :3] if kd_path.is_file() else None
    return _calibrate(root, log, meta, items, k, (kc, kd), (kc_path, kd_path), info_path, info)


def _cpp_export(
    root: Path, log: ConvertLog, meta: dict[str, str], k: np.ndarray | None
) -> tuple[list[_Item], np.ndarray | None, list[str]]:
    frames = []
    for c in root.glob("frame-*.color.jpg"):
        m = _CPP.fullmatch(c.name)
        if m is None:
            raise ConvertError(f"{c}: expected frame-NNNNNN.color.jpg")
        frames.append((int(m.group(1)), c))
    frames.sort()
    meta["layout"] = "sensreader c++"
    meta["depth_files"] = "frame-<n>.depth.pgm"
    info_path = root / "_info.txt"
    info = read_info(info_path) if info_path.is_file() else {}
    try:
        scale = float(info.get("m_depthShift") or 1000)
    except ValueError:
        raise ConvertError(f"{info_path}: m_depthShift is not a number") from None
    if not (np.isfinite(scale) and scale > 0):
        raise ConvertError(f"{info_path}: m_depthShift must be > 0 (units per metre), got {scale}")
    meta["depth_source"] = f"frame-*.depth.pgm or .depth.png (16-bit, {scale:g} = 1 m, 0 invalid)"
    meta["depth_scale"] = f"{scale:g}"
    items = []
    for n, c in frames:
        stem = c.name[: -len(".color.jpg")]
        # .depth.png: the same 16-bit depth after a PGM → PNG conversion some tools apply
        d = next(
            (p for p in (root / f"{stem}.depth.pgm", root / f"{stem}.depth.png") if p.is_file()),
            None,
        )
        items.append((n, c, d, root / f"{stem}.pose.txt"))
    kc = info_matrix(info_path, info, "m_calibrationColorIntrinsic")
    kd = info_matrix(info_path, info, "m_calibrationDepthIntrinsic")
    where = (info_path, info_path)
    return _calibrate(root, log, meta, items, k, (kc, kd), where, info_path if info else None, info)


def _calibrate(
    root: Path,
    log: ConvertLog,
    meta: dict[str, str],
    items: list[_Item],
    k_user: np.ndarray | None,
    ks: tuple[np.ndarray | None, np.ndarray | None],
    where: tuple[Path, Path],
    info_path: Path | None,
    info: dict[str, str],
) -> tuple[list[_Item], np.ndarray | None, list[str]]:
    """Colour K fitted to the stored colour size; depth K into the metadata, fitted likewise."""
    notes: list[str] = []
    if not items:
        return items, None, notes
    kc, kd = ks
    color_wh = image_size(image_bytes(items[0][1]))
    k = k_user
    if k is None and kc is None:
        log.warn(f"{where[0]}: not found, the stream has no intrinsics; pass --intrinsics")
    elif k is None:
        size = info_size(info_path, info, "color") if info_path else None
        k, note, _ = fit_to_images(kc, color_wh, size, "color", str(where[0]))  # _: checked below
        notes += [note] if note else []
        meta["intrinsics_source"] = str(where[0])
    meta["intrinsics"] = "none" if k is None else "colour camera: fx fy cx cy " + describe(k)
    first_depth = next((d for _, _, d, _ in items if d is not None), None)
    if first_depth is not None and kd is not None:
        d = read_depth_png(first_depth, 1000.0)
        depth_wh = (d.shape[1], d.shape[0])
        size = info_size(info_path, info, "depth") if info_path else None
        try:
            kd, note, warns = fit_to_images(kd, depth_wh, size, "depth", str(where[1]))
        except ConvertError as exc:  # depth K is metadata only: kept as given, with a warning
            note, warns = None, [f"{exc}; the depth K is kept as given"]
        notes += [note] if note else []
        for w in warns:
            log.warn(w)
        meta["depth_intrinsics"] = " ".join(f"{v:.17g}" for v in kd.ravel())
        meta["depth_size"] = f"{depth_wh[0]}x{depth_wh[1]}"
        meta["depth_intrinsics_note"] = (
            "depth is from the depth camera (same viewpoint, own K: depth_intrinsics at "
            "depth_size); the frames' K is the colour camera's"
        )
    elif first_depth is not None:
        log.warn(f"{where[1]}: not found, the depth camera's K is unknown (depth kept)")
    return items, k, notes


def _eval_subset(
    root: Path, log: ConvertLog, meta: dict[str, str], k: np.ndarray | None, subset: str | None
) -> tuple[list[_Item], np.ndarray | None, list[str]]:
    subsets = sorted(
        (p.name[len("color_") :] for p in root.glob("color_*") if p.is_dir()), key=natural_key
    )
    if not subsets:
        raise ConvertError(
            f"{root}: neither color/ (export), frame-*.color.jpg (C++ SensReader) nor "
            "color_<N>/ (eval subset) found"
        )
    # CUT3R's evaluation reads the 90-frame subset; else the shortest (numeric order)
    n = subset or ("90" if "90" in subsets else subsets[0])
    if n not in subsets:
        raise ConvertError(f"{root}: subset {n!r} not found (have {subsets})")
    colors = sorted((root / f"color_{n}").glob("*.jpg"), key=lambda p: natural_key(p.name))
    depth_dir = root / f"depth_{n}"
    pose_file = root / f"pose_{n}.txt"
    poses = _pose_lines(pose_file) if pose_file.is_file() else []
    if poses and len(poses) != len(colors):
        raise ConvertError(f"{pose_file}: {len(poses)} poses for {len(colors)} images")
    if not pose_file.is_file():
        log.warn(f"{pose_file}: not found, the stream has no poses")
    meta["depth_files"] = f"depth_{n}/<colour name>.png"
    if k is None:
        log.warn(f"{root}: the eval subset holds no calibration (no intrinsics); pass --intrinsics")
    items = [
        (i, c, depth_dir / f"{c.stem}.png" if (depth_dir / f"{c.stem}.png").is_file() else None,
         poses[i] if poses else None)
        for i, c in enumerate(colors)
    ]  # fmt: skip
    meta["layout"] = "eval subset"
    meta["subset"] = n
    meta["intrinsics"] = "none" if k is None else "--intrinsics: fx fy cx cy " + describe(k)
    return items, k, []


def _write(
    root: Path,
    out: Path,
    log: ConvertLog,
    meta: dict[str, str],
    items: list[_Item],
    k: np.ndarray | None,
    period: int,
    notes: list[str],
) -> None:
    scale = float(meta.get("depth_scale", "1000"))
    skipped = no_pose = 0
    first_missing: Path | None = None
    size: tuple[int, int] | None = None
    fit = FitChecker(log.warn)
    with Recorder(out, metadata=meta) as rec:
        log.start(out)
        for i, (number, color, depth, pose_src) in enumerate(items):
            t = number * period
            w, h = rec.add_image(t, image_bytes(color))
            if size is None:
                size = (w, h)
            elif (w, h) != size:
                raise ConvertError(
                    f"{color}: is {w}x{h}, but {items[0][1].name} is {size[0]}x{size[1]}; a "
                    "stream's frames share one size"
                )
            if k is not None:
                fit(k, w, h, meta.get("intrinsics_source", "--intrinsics"))
                rec.add_intrinsics(t, k, w, h)
            if depth is not None:
                rec.add_depth(t, read_depth_png(depth, scale))
            pose = pose_src
            if isinstance(pose_src, Path):
                if pose_src.is_file():
                    pose = read_matrix(pose_src)
                else:
                    pose = None
                    no_pose += 1
                    first_missing = first_missing or pose_src
            has_pose = False
            if pose is not None and np.isfinite(pose).all():
                try:
                    rec.add_pose(t, pose)
                except ValueError as exc:
                    raise ConvertError(f"{root}: pose of {color.name} (frame {i}): {exc}") from None
                has_pose = True
            elif pose is not None:
                skipped += 1
            log.frame(depth=depth is not None, pose=has_pose, intrinsics=k is not None)
        if no_pose:
            log.warn(
                f"{first_missing}: not found ({no_pose} of {len(items)} frames have no pose file, "
                "no pose there)"
            )
        depthless = sum(d is None for _, _, d, _ in items)
        if depthless == len(items):
            log.warn(f"{root / meta['depth_files']}: none found, the stream has no depth")
        elif depthless:
            log.warn(
                f"{root / meta['depth_files']}: {depthless} of {len(items)} frames have no "
                "depth file (no depth there)"
            )
        rec.metadata["poses_skipped_non_finite"] = str(skipped)
        rec.metadata["poses_missing"] = str(no_pose)
        for note in notes:
            log.note(note)
        if fit.note():
            log.note(fit.note())
        if skipped:
            log.note(f"{skipped} non-finite pose(s) left out")
