"""``memix.load_policy`` and ``UpdatePolicy.override`` given a value of the wrong kind: one
``TypeError`` naming what is accepted (was a pathlib ``TypeError`` / an ``AttributeError``).
(Kept out of test_policy.py, which is at the 500-line limit.)"""

from __future__ import annotations

import pytest

import memix


@pytest.mark.parametrize(("source", "kind"), [(None, "NoneType"), (3, "int"), (b"{}", "bytes"),
                                               (["cut3r"], "list")])  # fmt: skip
def test_load_policy_names_the_accepted_kinds(source, kind) -> None:
    with pytest.raises(TypeError) as exc:
        memix.load_policy(source)
    assert str(exc.value).startswith(
        "load_policy: expected a preset name, a policy file path, YAML text, a mapping or an "
        f"UpdatePolicy; got {kind} "
    )


def test_override_needs_a_mapping() -> None:
    with pytest.raises(TypeError, match=r"^override: expected a mapping of dotted paths"):
        memix.load_policy("cut3r").override([("seed", 1)])  # type: ignore[arg-type]
