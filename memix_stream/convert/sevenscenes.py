"""Microsoft 7-Scenes: ``seq-XX/frame-000000.{color.png, depth.png | depth.proj.png, pose.txt}``.

* SRC is one sequence (``<scene>/seq-XX``, OUT an ``.mcap``) or a whole scene folder
  (``<scene>`` holding ``seq-XX`` folders, OUT a directory receiving ``seq-XX.mcap`` each);
  ``sequence`` (``"seq-01,seq-03"`` or ``"1,3"``) or ``split`` (``"train"`` / ``"test"``: the
  scene's ``TrainSplit.txt`` / ``TestSplit.txt``, lines ``sequenceN`` → ``seq-0N``) chooses.
* ``depth.proj.png`` (SimpleRecon's depth re-projected into the colour camera, mm, 0 invalid)
  is used when present, with the colour intrinsics CUT3R/TTT3R use: f = 525, c = (320, 240).
* Otherwise the raw ``depth.png`` (mm, 65535 invalid → 0), which is *not* registered to the
  colour image: the metadata says ``depth_registered: false`` and gives the depth camera's
  ``depth_intrinsics`` (f = 585, c = (320, 240)). The colour frames keep the colour K either
  way (K describes the image it comes with); evaluation refuses to score such depth.
* The depth source is chosen per sequence (``depth.proj.png`` if any frame has one, else
  ``depth.png``); a frame without that file has no depth (``depth_missing`` counts them).
* ``pose.txt``: 4×4 camera-to-world; non-finite poses are left out (frame kept, pose None,
  ``poses_skipped_non_finite``), missing pose files are counted (``poses_missing``).
* No timestamps: frame ``frame-NNNNNN`` is at ``NNNNNN · round(1e9 / fps)`` ns (fps 30).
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
    parse_intrinsics,
    read_depth_png,
    read_matrix,
    require_dir,
    text_lines,
)
from memix_stream.convert.report import ConvertLog
from memix_stream.recorder import Recorder

K_COLOR = np.array([[525.0, 0.0, 320.0], [0.0, 525.0, 240.0], [0.0, 0.0, 1.0]])
K_DEPTH = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
_FRAME = re.compile(r"frame-(\d+)\.color\.png")


def convert(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    log: ConvertLog,
    fps: float = 30.0,
    intrinsics: str | None = None,
    sequence: str | None = None,
    split: str | None = None,
    **_: object,
) -> None:
    """Convert one 7-Scenes sequence directory, or the chosen sequences of a scene folder."""
    root = require_dir(src)
    if any(root.glob("frame-*.color.png")):
        if sequence or split:
            raise ConvertError(
                f"{root}: is one sequence (it holds frame-*.color.png); --sequence/--split "
                "choose sequences of a scene folder"
            )
        _convert_sequence(root, Path(out), log, fps, intrinsics)
        return
    seqs = _chosen_sequences(root, sequence, split)
    out_dir = Path(out)
    if out_dir.suffix.lower() == ".mcap" or (out_dir.exists() and not out_dir.is_dir()):
        raise ConvertError(
            f"{out}: {root} is a scene folder ({len(seqs)} sequences, one stream each), so OUT "
            "must be a directory (it receives seq-XX.mcap per sequence)"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    for seq in seqs:
        _convert_sequence(seq, out_dir / f"{seq.name}.mcap", log, fps, intrinsics)


def _chosen_sequences(root: Path, sequence: str | None, split: str | None) -> list[Path]:
    have = sorted(p for p in root.iterdir() if p.is_dir() and re.fullmatch(r"seq-\d+", p.name))
    if not have:
        raise ConvertError(
            f"{root}: neither frame-XXXXXX.color.png files (a 7-Scenes seq-XX folder) nor "
            "seq-XX folders (a 7-Scenes scene folder) found"
        )
    if sequence and split:
        raise ConvertError("--sequence and --split both choose sequences; give one")
    names: list[str]
    if split:
        if split not in ("train", "test"):
            raise ConvertError(f"--split must be train or test, got {split!r}")
        path = root / f"{split.capitalize()}Split.txt"
        if not path.is_file():
            raise ConvertError(f"{path}: file not found (--split {split} reads it)")
        names = []
        for i, line in enumerate(text_lines(path), start=1):
            m = re.fullmatch(r"\s*sequence(\d+)\s*", line)
            if m:
                names.append(f"seq-{m.group(1).zfill(2)}")
            elif line.strip():
                raise ConvertError(f"{path}:{i}: expected 'sequenceN', got {line.strip()!r}")
    elif sequence:
        names = []
        for part in (p.strip() for p in sequence.split(",")):
            names.append(f"seq-{part.zfill(2)}" if part.isdigit() else part)
    else:
        return have
    by_name = {p.name: p for p in have}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ConvertError(
            f"{root}: sequence(s) {', '.join(missing)} not found (have {', '.join(by_name)})"
        )
    return [by_name[n] for n in dict.fromkeys(names)]


def _convert_sequence(
    root: Path, out: Path, log: ConvertLog, fps: float, intrinsics: str | None
) -> None:
    frames = []
    for c in root.glob("frame-*.color.png"):
        m = _FRAME.fullmatch(c.name)
        if m is None:
            raise ConvertError(f"{c}: expected frame-NNNNNN.color.png")
        frames.append((int(m.group(1)), c.name[: -len(".color.png")]))
    if not frames:
        raise ConvertError(
            f"{root}: no frame-XXXXXX.color.png files (is this a 7-Scenes seq-XX dir?)"
        )
    frames.sort()
    stems = [s for _, s in frames]
    proj = any((root / f"{s}.depth.proj.png").is_file() for s in stems)
    raw = not proj and any((root / f"{s}.depth.png").is_file() for s in stems)
    suffix = ".depth.proj.png" if proj else ".depth.png"
    k = parse_intrinsics(intrinsics)
    k_from = "--intrinsics" if k is not None else "7-Scenes colour K (f 525, c 320 240)"
    if k is None:
        k = K_COLOR
    period = frame_period_ns(fps)
    if not proj and not raw:
        log.warn(f"{root}: no frame-*.depth.proj.png or frame-*.depth.png: the stream has no depth")
    if not any((root / f"{s}.pose.txt").is_file() for s in stems):
        log.warn(f"{root}: no frame-*.pose.txt: the stream has no poses")
    meta = {
        "source": "7scenes",
        "sequence": f"{root.parent.name}/{root.name}",
        "depth_source": "depth.proj.png (mm, 0 invalid)"
        if proj
        else "depth.png (mm, 65535 invalid)"
        if raw
        else "none",
        "depth_registered": "true" if proj else "false" if raw else "n/a",
        "intrinsics": "colour camera: fx fy cx cy " + describe(k),
        "timestamps": f"frame number * {period} ns (no timestamps in the dataset)",
    }
    if raw:
        meta["depth_intrinsics"] = " ".join(f"{v:g}" for v in K_DEPTH.ravel())
        meta["depth_intrinsics_note"] = (
            "raw depth.png is from the depth camera (K in depth_intrinsics), not registered "
            "to the colour image whose K the frames carry"
        )
    skipped = missing = no_pose = 0
    fit = FitChecker(log.warn)
    with Recorder(out, metadata=meta) as rec:
        log.start(out)
        for number, stem in frames:
            t = number * period
            data = image_bytes(root / f"{stem}.color.png")
            w, h = rec.add_image(t, data)
            fit(k, w, h, k_from)
            rec.add_intrinsics(t, k, w, h)
            depth_path = root / f"{stem}{suffix}"
            has_depth = (proj or raw) and depth_path.is_file()
            if has_depth:
                rec.add_depth(t, read_depth_png(depth_path, 1000.0, invalid=65535))
            elif proj or raw:
                missing += 1
            has_pose = False
            pose_path = root / f"{stem}.pose.txt"
            if pose_path.is_file():
                pose = read_matrix(pose_path)
                if np.isfinite(pose).all():
                    try:
                        rec.add_pose(t, pose)
                    except ValueError as exc:
                        raise ConvertError(f"{pose_path}: {exc}") from None
                    has_pose = True
                else:
                    skipped += 1
            else:
                no_pose += 1
            log.frame(depth=has_depth, pose=has_pose, intrinsics=True)
        if missing and (proj or raw):
            log.warn(f"{root}: {missing} frame(s) have no {suffix[1:]} file (no depth there)")
        if no_pose and no_pose < len(frames):
            log.warn(f"{root}: {no_pose} frame(s) have no .pose.txt file (no pose there)")
        rec.metadata["poses_skipped_non_finite"] = str(skipped)
        rec.metadata["poses_missing"] = str(no_pose)
        rec.metadata["depth_missing"] = str(missing)
        log.note(fit.note())
        if raw:
            log.note(
                "depth is the raw depth camera's (depth.png), not registered to the colour "
                "image: evaluation does not score it (depth.proj.png is)"
            )
        if skipped:
            log.note(f"{skipped} non-finite pose(s) left out")
