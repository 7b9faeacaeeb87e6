"""memix plugin ``stream``: the ``memix stream {convert,info,synth}`` commands.

Registration imports only argparse; each command imports what it needs when it runs (never
torch).
"""

from __future__ import annotations

import argparse
import sys

import memix

hookimpl = getattr(memix, "hookimpl", None)
if hookimpl is None:  # pragma: no cover - memix always exports it
    import pluggy

    hookimpl = pluggy.HookimplMarker("memix")

DATASETS = ("tum", "7scenes", "kitti", "scannet", "images")
TOPIC_ROLES = ("image", "depth", "calibration", "pose")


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
    try:
        strict = getattr(args, "strict", False)
        log = convert_dataset(args.dataset, args.src, args.out, strict=strict, **opts)
    except (StreamError, ValueError, OSError) as exc:
        print(f"memix stream convert: {exc}", file=sys.stderr)
        return 1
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
        d = describe(args.file, **topics)
    except StreamError as exc:
        print(f"memix stream info: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(d, indent=2) if args.json else format_text(d))
    return 0 if d.get("stream") is not None else 2


def _synth(args: argparse.Namespace) -> int:
    import time

    from memix_stream import synth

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
    for role in TOPIC_ROLES:
        i.add_argument(
            f"--{role}-topic",
            metavar="TOPIC",
            help=f"read this {role} topic instead of detecting one ('' = none)",
        )
    i.set_defaults(func=_info)

    s = sub.add_parser("synth", help="render a procedural scene with exact depth and poses")
    s.add_argument("out", help="output .mcap")
    s.add_argument("--frames", type=int, required=True)
    s.add_argument("--width", type=int, default=64)
    s.add_argument("--height", type=int, default=48)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--fps", type=float, default=30.0)
    s.add_argument(
        "--revisits", action="store_true", help="closed-loop trajectory, viewpoints repeat"
    )
    s.add_argument("--image-format", choices=("raw", "png", "jpeg"), default="raw")
    s.set_defaults(func=_synth)


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    add_commands(subparsers)
