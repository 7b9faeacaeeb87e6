"""memix's own CLI subcommands: ``plugins``, ``policy {validate,show,schema,list}``, ``demo``.

Registration imports nothing heavy; each command imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the built-in subcommands (called from ``memix.builtins.register_commands``)."""
    p = subparsers.add_parser(
        "plugins", help="list plugins, their versions, components and load failures"
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_plugins)

    policy = subparsers.add_parser("policy", help="validate, show and list update policies")
    sub = policy.add_subparsers(dest="policy_command", metavar="SUBCOMMAND", required=True)
    v = sub.add_parser("validate", help="check policy files; exit 1 if any is invalid")
    v.add_argument("files", nargs="+", metavar="FILE", help="policy YAML files (or presets)")
    v.set_defaults(func=cmd_policy_validate)
    s = sub.add_parser("show", help="print a policy with every default filled in (YAML)")
    s.add_argument("policy", metavar="FILE|PRESET")
    s.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field, e.g. --set selector.params.k=52 (value parsed as YAML)",
    )
    s.set_defaults(func=cmd_policy_show)
    sc = sub.add_parser("schema", help="print the JSON Schema of policy files (for editors)")
    sc.add_argument("-o", "--output", metavar="FILE", help="write to FILE instead of stdout")
    sc.set_defaults(func=cmd_policy_schema)
    ls = sub.add_parser("list", help="list the presets shipped with memix")
    ls.add_argument("--json", action="store_true", help="print JSON instead of text")
    ls.set_defaults(func=cmd_policy_list)

    d = subparsers.add_parser(
        "demo",
        help="the main job on the embedded default data (a plugin's demo, else the toy one)",
    )
    d.add_argument("name", nargs="?", help="which demo (default: the preferred one; see --list)")
    d.add_argument("--list", action="store_true", help="list the registered demos and exit")
    d.add_argument("--frames", type=int, help="stream length (default: the demo's own)")
    d.add_argument("--seed", type=int, default=0, help="seed of the synthetic stream")
    d.add_argument(
        "--out", metavar="DIR", default="memix-demo", help="output folder (default ./memix-demo)"
    )
    d.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1, as for run / eval / bench: small models run fastest "
        "single-threaded)",
    )
    d.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bars (they are also off when stderr is not a terminal)",
    )
    d.add_argument(
        "--weights",
        metavar="NAME_OR_FILE",
        help="the backbone's weights: a shipped name or a file (default: the demo's own; "
        "demos without weights refuse it)",
    )
    d.set_defaults(func=cmd_demo)


# ---- plugins ---------------------------------------------------------------------------


def plugins_report() -> dict[str, Any]:
    """What ``memix plugins --json`` prints: plugins, failures, disabled names, conflicts."""
    from memix.cli import command_origins
    from memix.plugins import get_plugin_manager
    from memix.registry import get_registries

    pm = get_plugin_manager()
    registries = get_registries()
    origins = command_origins()
    plugins = []
    for name, record in pm.records.items():
        plugin = pm.get_plugin(name)
        hooks = sorted(h.name for h in (pm.get_hookcallers(plugin) or []))
        components = registries.components_of(name)
        commands = sorted(c for c, owner in origins.items() if owner == name)
        if commands:
            components["commands"] = commands
        plugins.append(
            {
                "name": name,
                "distribution": record.distribution,
                "version": record.version,
                "module": record.module,
                "hooks": hooks,
                "components": components,
            }
        )
    failures = [
        {
            "name": f.name,
            "distribution": f.distribution,
            "version": f.version,
            "stage": f.stage,
            "error": f.error,
        }
        for f in pm.failures
    ]
    conflicts = [
        {"kind": e.kind, "name": e.name, "plugins": [e.first_plugin, e.second_plugin]}
        for _, reg in registries.items()
        for e in reg.conflicts()
    ]
    return {
        "plugins": plugins,
        "failures": failures,
        "disabled": list(pm.disabled),
        "conflicts": conflicts,
    }


def cmd_plugins(args: argparse.Namespace) -> int:
    report = plugins_report()
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for p in report["plugins"]:
        dist = f"{p['distribution']} {p['version']}" if p["distribution"] else "(no distribution)"
        print(f"{p['name']}  [{dist}]  {p['module']}")
        for kind, names in p["components"].items():
            print(f"    {kind}: {', '.join(names)}")
    if report["disabled"]:
        print(f"disabled (MEMIX_DISABLE_PLUGINS): {', '.join(report['disabled'])}")
    if report["conflicts"]:
        print("conflicts (name registered by two plugins; neither is usable):")
        for c in report["conflicts"]:
            print(f"    {c['kind']} {c['name']!r}: {' and '.join(c['plugins'])}")
    if report["failures"]:
        print("load failures:")
        for f in report["failures"]:
            dist = f" [{f['distribution']} {f['version']}]" if f["distribution"] else ""
            print(f"    {f['name']}{dist} at {f['stage']}: {f['error']}")
    return 0


# ---- policy --------------------------------------------------------------------------


def cmd_policy_validate(args: argparse.Namespace) -> int:
    from memix.errors import PolicyError
    from memix.policy import load_policy

    status = 0
    for source in args.files:
        try:
            policy = load_policy(source)
        except PolicyError as exc:
            print(str(exc), file=sys.stderr)
            status = 1
            continue
        label = f" ({policy.name})" if policy.name else ""
        print(f"{source}: ok{label}")
    return status


def cmd_policy_show(args: argparse.Namespace) -> int:
    from memix.policy import load_policy, parse_overrides

    policy = load_policy(args.policy)
    if args.overrides:
        policy = policy.override(parse_overrides(args.overrides))
    sys.stdout.write(policy.resolved().to_yaml())
    return 0


def cmd_policy_schema(args: argparse.Namespace) -> int:
    from memix.diagnostics_io import atomic_write_text
    from memix.policy import policy_json_schema

    text = json.dumps(policy_json_schema(), indent=2) + "\n"
    if args.output is not None:  # -o '' must not fall back to stdout unnoticed
        from memix.errors import InputError
        from memix.output_paths import check_given

        check_given(args.output, "--output", "a file name")
        if Path(args.output).is_dir():
            raise InputError(f"--output {args.output}: is a folder; give a file name")
        try:
            atomic_write_text(args.output, text)
        except OSError as exc:
            raise InputError(f"--output {args.output}: cannot write: {exc}") from exc
    else:
        sys.stdout.write(text)
    return 0


def cmd_policy_list(args: argparse.Namespace) -> int:
    from memix.policy import list_presets, parse_policy, preset_path

    rows = []
    for name in list_presets():
        path = preset_path(name)  # shape-only parse: listing needs no component imports
        policy = parse_policy(path.read_text(encoding="utf-8"), source=str(path), components=False)
        rows.append({"name": name, "description": policy.description})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        print(f"{r['name']:<{width}}  {r['description']}")
    return 0


# ---- demo ----------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    from memix.demo import DemoOptions, demo_names, run_demo
    from memix.registry import get_registries

    if args.list:
        demos = get_registries().demos
        for i, name in enumerate(demo_names()):  # the first is what `memix demo` runs
            mark = "  [default]" if i == 0 else ""
            print(f"{name:<16} (from {demos.origin(name)}){mark}")
        return 0
    if not args.out:  # Path("") is the current folder
        from memix.errors import MemixError

        raise MemixError(
            "memix demo: --out: empty path; give an output folder ('.' for the current one)"
        )
    if args.threads < 1:
        from memix.errors import MemixError

        raise MemixError(f"memix demo: --threads must be at least 1, got {args.threads}")
    from memix.extras import require

    require("eval", "memix demo")  # scores and plots
    options = DemoOptions(
        out_dir=Path(args.out),
        frames=args.frames,
        seed=args.seed,
        threads=args.threads,
        progress=not args.no_progress,
        weights=args.weights,
    )
    return run_demo(args.name, options)
