"""memix plugin registration for CUT3R (entry point ``memix: cut3r``).

Registers the backbone ``cut3r`` lazily (``"memix_cut3r.adapter:Cut3rAdapter"``; nothing
heavy is imported), the run specs reproducing the official repositories' numerics
(``official_cut3r``, ``official_ttt3r[_batched]``, ``official_ttsa3r[_batched]``,
``official_memix[_ttt3r]``; :mod:`memix_cut3r.specs`), the ``cut3r`` demo of ``memix demo``
(the shipped tiny weights on a held-out synthetic stream) and the CLI commands::

    memix cut3r convert IN.pth OUT.safetensors   # official checkpoint → safetensors
    memix cut3r info FILE                         # configuration and tensor summary
    memix cut3r parity [DIR]                      # replay the oracle parity fixtures

A bad file or argument raises a :class:`memix.errors.MemixError` (``CheckpointError`` is one),
which ``memix.cli.main`` prints as ``memix: error: …`` on stderr with exit status 2, so stdout
(``info --json``) only ever holds results. ``parity`` exits 1 when a fixture fails, ``info``
when the file has problems (what loading would refuse).
"""

from __future__ import annotations

import argparse

from memix import hookimpl


@hookimpl
def register_backbones(register) -> None:
    register("cut3r", "memix_cut3r.adapter:Cut3rAdapter")


@hookimpl
def register_demos(register) -> None:
    register("cut3r", "memix_cut3r.demo_entry:run")


_SPECS = (
    "official_cut3r",
    "official_ttt3r",
    "official_ttt3r_batched",
    "official_ttsa3r",
    "official_ttsa3r_batched",
    "official_memix",
    "official_memix_ttt3r",
)


@hookimpl
def register_run_specs(register) -> None:
    for name in _SPECS:
        register(name, f"memix_cut3r.specs:{name.upper()}")


@hookimpl
def register_commands(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "cut3r", help="CUT3R checkpoints: convert, inspect, replay the parity fixtures (parity)"
    )
    sub = p.add_subparsers(dest="cut3r_command", metavar="SUBCOMMAND", required=True)
    c = sub.add_parser(
        "convert",
        help="convert an official CUT3R .pth checkpoint to safetensors (no pickled code runs)",
    )
    c.add_argument("input", metavar="IN.pth")
    c.add_argument("output", metavar="OUT.safetensors")
    c.add_argument(
        "--config",
        default=None,
        help="named configuration to use when the checkpoint has no usable 'args'",
    )
    c.set_defaults(func=_cmd_convert)
    i = sub.add_parser("info", help="print the configuration and tensors of a checkpoint")
    i.add_argument("file", metavar="FILE", help=".safetensors (converted) or official .pth")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=_cmd_info)
    q = sub.add_parser(
        "parity", help="replay oracle parity fixtures (official-code outputs) and compare"
    )
    q.add_argument(
        "dir",
        nargs="?",
        default=None,
        help="fixture root (default: $MEMIX_ORACLE_DIR, else ../shared/oracle beside the "
        "repository)",
    )
    q.add_argument("--only", default=None, help="run only fixtures whose name contains this")
    q.add_argument(
        "--in-process",
        action="store_true",
        help="replay in this process instead of one child process per fixture (the peak "
        "memory printed is then the process's peak so far)",
    )
    q.set_defaults(func=_cmd_parity)


def _cmd_convert(args: argparse.Namespace) -> int:
    """Convert; a ``CheckpointError`` propagates to the CLI (stderr, exit 2)."""
    from .checkpoint import convert

    cfg, n = convert(args.input, args.output, config=args.config)
    print(f"wrote {args.output}: {n} tensors, head {cfg.head_type}, state {cfg.state_size}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    """Print the summary; a ``CheckpointError`` propagates to the CLI (stderr, exit 2)."""
    import json

    from .checkpoint import info

    d = info(args.file)
    failed = 1 if d.get("problems") else 0  # what loading (memix run) would refuse
    if args.json:
        print(json.dumps(d, indent=1))
        return failed
    print(f"file: {d['file']}")
    print(f"format: {d['format']}")
    print(f"configuration: {d.get('config_name') or '(custom)'}")
    for k, v in d["config"].items():
        print(f"  {k}: {v}")
    print(f"tensors: {d['num_tensors']} ({d['num_elements']:,} elements, dtypes {d['dtypes']})")
    if d.get("problems"):
        print("problems:")
        for p in d["problems"]:
            print(f"  {p}")
    return failed


def _cmd_parity(args: argparse.Namespace) -> int:
    """Replay fixtures, one child process each (bounded memory); print each one's result,
    wall time and peak resident memory. Exit 1 if any fails; no fixture found is an
    :class:`InputError`."""
    from pathlib import Path

    from memix.errors import InputError

    from . import oracle

    root = Path(args.dir) if args.dir else oracle.default_oracle_dir()
    paths = [p for p in oracle.discover_fixtures(root) if not args.only or args.only in p.name]
    if not paths:
        only = f" whose name contains {args.only!r}" if args.only else ""
        raise InputError(f"cut3r parity: no fixture{only} under {root}")
    from .oracle_replay import replay_measured

    failed = 0
    total = 0.0
    for p in paths:
        try:  # the run spec that replays it (numerics, hook-file options, policy)
            fx = oracle.load_fixture(p)
            spec = oracle.fixture_spec_name(fx)
            oracle.fixture_run_spec(fx)
        except oracle.FixtureSpecError as exc:
            print(f"FAIL  {p.name:<32} {exc}", flush=True)
            failed += 1
            continue
        m = replay_measured(p, in_process=args.in_process)
        status = "PASS" if m.passed else "FAIL"
        total += m.seconds
        print(
            f"{status}  {m.name:<32} {m.statistic} worst {m.worst:.3g} (rtol {m.rtol:g}; "
            f"run spec {spec})  {m.seconds:.1f} s  peak {m.peak_bytes / 2**30:.2f} GiB",
            flush=True,
        )
        for line in m.failures[:10]:
            print(f"      {line}")
        failed += not m.passed
    print(f"{len(paths) - failed}/{len(paths)} fixtures pass ({total:.1f} s)")
    return 1 if failed else 0
