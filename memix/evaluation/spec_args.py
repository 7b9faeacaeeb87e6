"""``--spec`` and ``--backbone-option`` for ``memix run``, ``memix eval`` and ``memix bench``.

A run spec (:mod:`memix.run_spec`) gives the backbone (name, configuration, weights, build and
hook-file options), the policy and the stream; the command's own flags override single fields
(``--backbone``, ``--config``, ``--weights``, ``--policy``, ``--stream``) and
``--backbone-option KEY=VALUE`` (repeatable) one build option, ``adapter.KEY=VALUE`` one
hook-file option.
"""

from __future__ import annotations

import argparse
from typing import Any

from memix.errors import InputError

__all__ = ["add_spec_arguments", "resolve_spec_arguments"]


def add_spec_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--spec`` and ``--backbone-option`` to a command's parser (after
    :func:`~memix.evaluation.runner.add_backbone_arguments`: ``--backbone`` then defaults to
    the spec's, else :data:`~memix.evaluation.runner.DEFAULT_BACKBONE`)."""
    p.set_defaults(backbone=None)
    p.add_argument(
        "--spec",
        default=None,
        metavar="SPEC",
        help="run spec: a YAML file or a registered name (`memix plugins` lists them, e.g. "
        "official_ttsa3r) giving backbone, config, weights, backbone options, policy and "
        "stream; the flags here override its fields",
    )
    p.add_argument(
        "--backbone-option",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="option for the backbone's build (repeat), e.g. state_write_rule=ttsa3r; "
        "adapter.KEY=VALUE sets a hook-file option, e.g. adapter.reset_starts_stream=false",
    )


def resolve_spec_arguments(
    args: argparse.Namespace,
    *,
    default_backbone: str | None = None,
    policy_list: bool = False,
    stream_list: bool = False,
) -> None:
    """Fill ``args.backbone/config/weights/policy/stream`` from ``--spec`` where not given and
    set ``args.backbone_options`` / ``args.adapter_options`` (dicts).

    ``policy_list`` / ``stream_list``: the command takes repeated ``--policy`` / ``--stream``
    (a spec contributes one when none is given).

    Raises:
        InputError: ``--backbone-option`` not KEY=VALUE, or no backbone at all.
        RunSpecError: the spec (or the options merged into it) does not validate.
    """
    from memix.evaluation.runner import DEFAULT_BACKBONE
    from memix.options import parse_options
    from memix.run_spec import BackboneSpec, RunSpec, load_run_spec

    default_backbone = default_backbone or DEFAULT_BACKBONE
    options = parse_options(getattr(args, "backbone_option", None), flag="--backbone-option")
    spec = load_run_spec(args.spec) if getattr(args, "spec", None) else None
    if spec is None:
        if args.backbone is None:
            args.backbone = default_backbone
        if args.backbone is None:
            raise InputError("--backbone is required (or give --spec SPEC)")
        spec = RunSpec(backbone=BackboneSpec(name=args.backbone))
        given = False
    else:
        given = True
    if options:
        spec = spec.with_backbone_options(options)
    b = spec.backbone
    same_backbone = args.backbone is None or args.backbone == b.name
    if args.backbone is None:
        args.backbone = b.name
    if same_backbone:
        args.config = args.config if args.config is not None else b.config
        if hasattr(args, "weights"):
            args.weights = args.weights if args.weights is not None else b.weights
    args.backbone_options = dict(b.options) if same_backbone else _only_cli(options, False)
    args.adapter_options = dict(b.adapter) if same_backbone else _only_cli(options, True)
    if not given:
        return
    if hasattr(args, "policy"):
        if policy_list:
            args.policy = args.policy or [spec.policy_source()]
        elif args.policy is None:
            args.policy = spec.policy_source()
    if hasattr(args, "stream") and spec.stream is not None:
        if stream_list:
            args.stream = args.stream or [spec.stream]
        elif args.stream is None:
            args.stream = spec.stream


def _only_cli(options: dict[str, Any], adapter: bool) -> dict[str, Any]:
    """The ``--backbone-option`` items alone (when ``--backbone`` replaced the spec's)."""
    if adapter:
        return {
            k.removeprefix("adapter."): v for k, v in options.items() if k.startswith("adapter.")
        }
    return {k: v for k, v in options.items() if not k.startswith("adapter.")}
