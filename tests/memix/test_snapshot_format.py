"""The one snapshot format (``memix.snapshots``) on every shipped streamer: a snapshot taken
mid-stream with an attached random_k MeMix policy restores bit-identically into a fresh
streamer and session; a snapshot missing a namespace, of another format version, or an old flat
one (``policy.*`` keys, no version) is refused with one error naming the file, before any state
changes (a later piece's refusal rolls back the pieces already restored)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import memix
from memix.errors import InputError
from memix.evaluation.runner import PolicyRun
from memix.snapshots import SNAPSHOT_VERSION, VERSION_KEY

pytestmark = pytest.mark.usefixtures("one_torch_thread")

POLICY = "ttt3r_memix_randomk"  # random_k: the session's generator decides every write
BACKBONES = {"toy": "toy-tiny", "cut3r": "cut3r-mini", "latentmem": "latentmem-tiny"}


def _frames(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


def _run(backbone: str) -> PolicyRun:
    if backbone not in memix.get_registries().backbones.names():
        pytest.skip(f"the {backbone} plugin is not installed")
    return PolicyRun(backbone, POLICY, config=BACKBONES[backbone])


def _outputs(run: PolicyRun, frames: list[np.ndarray]) -> list[np.ndarray]:
    out = []
    for f in frames:
        p = run.step(f)
        out += [np.asarray(p.depth), np.asarray(p.camera_pose), np.asarray(p.pts3d_world)]
        out.append(run.last_mask())
    return out


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return set(a) == set(b) and all(a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("backbone", list(BACKBONES))
def test_a_mid_stream_snapshot_restores_bit_identically(backbone: str) -> None:
    frames = _frames(7)
    ref = _run(backbone)
    _outputs(ref, frames[:3])
    snap = ref.snapshot_tensors()
    assert {k.partition(".")[0] for k in snap} <= {"format", "model", "adapter", "session"}
    assert all(f"format.entries.{ns}" in snap for ns in ("model", "adapter", "session"))
    assert not any(k.startswith("model.policy.") for k in snap)  # streamers know no session
    want = _outputs(ref, frames[3:])
    ref.close()

    fresh = _run(backbone)
    fresh.load_snapshot_tensors(snap, "s.safetensors")
    assert fresh.session.frame_index == 3
    got = _outputs(fresh, frames[3:])
    fresh.close()
    assert len(got) == len(want)
    for x, y in zip(got, want, strict=True):
        assert x.dtype == y.dtype and np.array_equal(x, y)


def _drop_session(s: dict) -> None:
    for k in [k for k in s if k.startswith("session.") or k == "format.entries.session"]:
        del s[k]


def _flat(s: dict) -> None:  # the layout before the one format: streamer keys, policy.*
    model = {k[6:]: v for k, v in s.items() if k.startswith("model.")}
    policy = {"policy." + k[8:]: v for k, v in s.items() if k.startswith("session.")}
    s.clear()
    s.update(model)
    s.update(policy)


def _bad_session(s: dict) -> None:  # the model and adapter entries fit, the session's do not
    s["session.write_counts"] = s["session.write_counts"].float() + 0.5


REFUSALS = [
    ("no session", _drop_session, "s.safetensors: the snapshot lacks the namespace(s) session"),
    (
        "version",
        lambda s: s.update({VERSION_KEY: torch.tensor(SNAPSHOT_VERSION + 1)}),
        f"has format version {SNAPSHOT_VERSION + 1}; this memix reads snapshot format",
    ),
    ("flat", _flat, "s.safetensors: the snapshot has no format version"),
    ("late refusal", _bad_session, "s.safetensors: session: session snapshot: write_counts"),
]


@pytest.mark.parametrize("backbone", list(BACKBONES))
@pytest.mark.parametrize(("case", "edit", "message"), REFUSALS, ids=[r[0] for r in REFUSALS])
def test_an_unfit_snapshot_is_refused_before_any_state_changes(
    backbone: str, case: str, edit, message: str
) -> None:
    frames = _frames(6, seed=1)
    source = _run(backbone)
    _outputs(source, frames[:2])
    bad = dict(source.snapshot_tensors())
    source.close()
    edit(bad)

    target = _run(backbone)
    _outputs(target, frames[2:5])  # another stream, further on
    before = target.snapshot_tensors()
    with pytest.raises(InputError) as exc:
        target.load_snapshot_tensors(bad, "s.safetensors")
    text = str(exc.value)
    assert message in text, text
    if case in ("version", "flat"):
        assert "rerun with --restart" in text
    assert _same(target.snapshot_tensors(), before)  # nothing changed, nothing half-restored
    target.close()


def test_a_gate_with_the_old_snapshot_names_is_told_to_rename_them() -> None:
    from memix.builtins.gates import NoGate
    from memix.contract import contract_problems

    class OldGate(NoGate):
        snapshot_state = None  # type: ignore[assignment]
        restore_state = None  # type: ignore[assignment]

        def state_tensors(self) -> dict:
            return {}

        def load_state_tensors(self, tensors: dict) -> None:
            pass

    problems = contract_problems("gate", OldGate(NoGate.Params(), None))
    assert "missing method snapshot_state() (formerly state_tensors: rename it)" in problems
    assert any(p.startswith("missing method restore_state(tensors) (formerly") for p in problems)
