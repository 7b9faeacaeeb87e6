"""The ``memix stream {convert,info,synth}`` commands: :func:`add_commands` adds them to a parser.

They live in the core, above the stream library: they use memix's output-folder rules
(:mod:`memix.run_folder`), extras check and progress bars around :mod:`memix_stream`, which
imports nothing of memix. :mod:`memix.stream_plugin` registers them. Adding the commands imports
only argparse; each command imports what it needs when it runs (never torch).
"""

from __future__ import annotations

import argparse
import sys

DATASETS = ("tum", "7scenes", "kitti", "scannet", "images")
TOPIC_ROLES = ("image", "depth", "calibration", "pose")


def _check_out(out: str, inputs: dict[str, str]) -> None:
    """Refuse an output that is an input, a folder, or an existing file that is not an MCAP
    file (:mod:`memix.run_folder`); the CLI prints the error in one line."""
    from memix.run_folder import check_replaceable_file, is_mcap

    check_replaceable_file(out, "OUT", is_kind=is_mcap, kind="an MCAP file", inputs=inputs)


def _convert(args: argparse.Namespace) -> int:
    from memix_stream.convert import convert_dataset
    from memix_stream.errors import StreamError

    opts = {
        name: getattr(args, name)
        for name in ("intrinsics", "sequence", "subset", "depth", "camera", "split")
        if getattr(args, name, None) is not None
    }
    if args.fps is not None:
        opts["fps"] = args.fps
    from memix.extras import require

    require("convert", "memix stream convert")  # scipy: poses become quaternions
    _check_out(args.out, {"SRC": args.src})
    from memix.progress import progress_bar
    from memix_stream.recorder import Recorder

    bar = progress_bar(desc=f"convert {args.dataset}", enabled=not args.no_progress)
    token = Recorder.frame_listener.set(lambda: bar.update(1))
    try:
        strict = getattr(args, "strict", False)
        log = convert_dataset(args.dataset, args.src, args.out, strict=strict, **opts)
    except (StreamError, ValueError, OSError) as exc:
        bar.close()
        print(f"memix stream convert: {exc}", file=sys.stderr)
        return 1
    finally:
        Recorder.frame_listener.reset(token)
    bar.close()
    for message in log.warnings:
        print(f"memix stream convert: warning: {message}", file=sys.stderr)
    for line in log.summary():
        print(line)
    print(f"wrote {args.out}: {log.frames} frames from {args.dataset} {args.src}")
    return 0


def _info(args: argparse.Namespace) -> int:
    import json

    from memix_stream.errors import StreamError
    from memix_stream.info import describe, format_text

    topics = {f"{role}_topic": getattr(args, f"{role}_topic") for role in TOPIC_ROLES}
    try:
        d = describe(args.file, check=args.check, **topics)
    except StreamError as exc:  # the CLI's one error form: "memix: error: …", exit 2
        print(f"memix: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(d, indent=2) if args.json else format_text(d))
    if d.get("stream") is None:
        return 2
    return 1 if d["check"] is not None and not d["check"]["ok"] else 0


def _synth(args: argparse.Namespace) -> int:
    import time

    from memix.extras import require
    from memix_stream import synth

    require("convert", "memix stream synth")  # scipy: poses become quaternions
    _check_out(args.out, {})
    t0 = time.perf_counter()
    try:
        n = synth.write(
            args.out,
            args.frames,
            width=args.width,
            height=args.height,
            seed=args.seed,
            revisits=args.revisits,
            fps=args.fps,
            image_format=args.image_format,
        )
    except (ValueError, OSError) as exc:
        print(f"memix stream synth: {exc}", file=sys.stderr)
        return 1
    dt = time.perf_counter() - t0
    print(f"wrote {args.out}: {n} frames {args.width}x{args.height} seed {args.seed} ({dt:.1f} s)")
    return 0


def _add_convert_dataset(datasets: argparse._SubParsersAction, name: str) -> None:
    from memix_stream.convert_layouts import LAYOUTS, SHORT

    d = datasets.add_parser(
        name,
        help=SHORT[name],
        description=LAYOUTS[name],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    d.add_argument("src", help="dataset directory (the layout above)")
    out_help = "output .mcap (written atomically)"
    if name == "7scenes":
        out_help += "; a directory for a scene folder (one seq-XX.mcap per sequence)"
    d.add_argument("out", help=out_help)
    d.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="override the camera intrinsics")
    d.add_argument(
        "--fps",
        type=float,
        help="frame rate where the dataset has no timestamps "
        "(default: 30 for tum/7scenes/scannet/images, 10 for kitti)",
    )
    d.add_argument(
        "--strict", action="store_true", help="fail on any warning (for scripted conversions)"
    )
    d.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is also off when stderr is not a terminal)",
    )
    if name == "kitti":
        d.add_argument("--sequence", help="gathered / depth selection: drive; odometry: NN")
        d.add_argument(
            "--depth",
            metavar="DIR",
            help="raw drive: folder of depth PNGs named like the images, or an annotated "
            "drive folder holding proj_depth/groundtruth/<camera>",
        )
        d.add_argument(
            "--camera",
            choices=("image_02", "image_03"),
            help="left (image_02, default) or right (image_03) colour camera",
        )
    elif name == "scannet":
        d.add_argument("--subset", help="eval layout: N of color_N/depth_N/pose_N.txt")
    elif name == "7scenes":
        d.add_argument("--sequence", help="scene folder: sequences to convert, e.g. 1,3 or seq-01")
        d.add_argument(
            "--split",
            choices=("train", "test"),
            help="scene folder: the sequences of TrainSplit.txt / TestSplit.txt",
        )


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``stream`` and its subcommands to ``subparsers``."""
    p = subparsers.add_parser(
        "stream", help="MCAP image streams: convert datasets, inspect, synthesize"
    )
    sub = p.add_subparsers(dest="stream_command", metavar="{convert,info,synth}")
    sub.required = True

    c = sub.add_parser(
        "convert",
        help="convert a dataset directory to a memix stream (.mcap)",
        description="Convert a dataset directory to a memix stream. `memix stream convert "
        "DATASET --help` shows the layout DATASET expects. Every conversion ends with a "
        "summary of what the frames carry (image, depth, pose, intrinsics) and warns about "
        "each missing kind; --strict makes those warnings errors.",
    )
    datasets = c.add_subparsers(dest="dataset", metavar="{" + ",".join(DATASETS) + "}")
    datasets.required = True
    for name in DATASETS:
        _add_convert_dataset(datasets, name)
    c.set_defaults(func=_convert)

    i = sub.add_parser(
        "info", help="topics, counts, duration, resolution and ground truth of a file"
    )
    i.add_argument("file")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.add_argument(
        "--no-check",
        dest="check",
        action="store_false",
        help="read only the index; skip decompressing every chunk to verify its CRC (by default "
        "damaged chunks are reported and the exit status is 1)",
    )
    for role in TOPIC_ROLES:
        i.add_argument(
            f"--{role}-topic",
            metavar="TOPIC",
            help=f"read this {role} topic instead of detecting one ('' = none)",
        )
    i.set_defaults(func=_info)

    s = sub.add_parser(
        "synth",
        help="render a procedural scene with exact depth and poses",
        description="Render a procedural room (walls, boxes, spheres; one scene per seed) seen "
        "by a moving camera, with exact depth, camera-to-world poses and intrinsics, into a "
        "memix stream.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    s.add_argument("out", help="output .mcap (written atomically)")
    s.add_argument("--frames", type=int, required=True, help="number of frames (required)")
    s.add_argument("--width", type=int, default=64, help="image width in pixels")
    s.add_argument("--height", type=int, default=48, help="image height in pixels")
    s.add_argument("--seed", type=int, default=0, help="scene and trajectory seed")
    s.add_argument("--fps", type=float, default=30.0, help="frame rate of the timestamps")
    s.add_argument(
        "--revisits", action="store_true", help="closed-loop trajectory, viewpoints repeat"
    )
    s.add_argument(
        "--image-format",
        choices=("raw", "png", "jpeg"),
        default="raw",
        help="how images are stored (raw: lossless, png: lossless compressed, jpeg: lossy)",
    )
    s.set_defaults(func=_synth)
