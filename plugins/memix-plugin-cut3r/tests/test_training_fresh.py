"""Fresh-scene training batches (``training/fresh.py``) and ``train.py --fresh-scenes``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

WINDOWS = dict(min_frames=2, max_frames=4, frames_per_batch=8, max_stride=3, seq_len=8)


@pytest.fixture(scope="module")
def tr(training_modules):
    """The training modules, imported from training/."""
    return training_modules("train", "fresh", "data")


def test_a_fresh_batch_is_a_function_of_seed_and_step(tr) -> None:
    fresh = tr["fresh"]
    for step in range(3):
        a = fresh.fresh_arrays(0, step, **WINDOWS)
        b = fresh.fresh_arrays(0, step, **WINDOWS)
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)
        rgb, depth, c2w, K = a
        bsz, t = rgb.shape[:2]
        assert 2 <= t <= 4 and bsz == 8 // t
        assert rgb.shape == (bsz, t, 48, 64, 3) and rgb.dtype == np.uint8
        assert depth.shape == (bsz, t, 48, 64) and np.all(depth > 0)
        assert c2w.shape == (bsz, t, 4, 4) and K.shape == (3, 3)
        # every window of a batch is its own scene
        assert len({w.tobytes() for w in rgb[:, 0]}) == bsz
    other = fresh.fresh_arrays(1, 0, **WINDOWS)[0]
    same = fresh.fresh_arrays(0, 0, **WINDOWS)[0]
    assert other.shape != same.shape or not np.array_equal(other, same)


def test_a_window_is_a_strided_run_of_its_scenes_frames(tr) -> None:
    fresh, data = tr["fresh"], tr["data"]
    rgb, depth, c2w, _ = fresh.fresh_arrays(0, 1, **WINDOWS)
    max_windows = 8 // 2
    for i in range(rgb.shape[0]):
        seq = data.render_sequence("synth", fresh.scene_seed(0, 1, i, max_windows), 8)
        found = [int(np.flatnonzero((seq.c2w == p).all(axis=(1, 2)))[0]) for p in c2w[i]]
        steps = np.diff(found)
        assert len(set(steps.tolist())) == 1 and abs(int(steps[0])) in (1, 2, 3)
        assert np.array_equal(rgb[i], seq.rgb[found])
        assert np.array_equal(depth[i], seq.depth[found])


def test_scene_seeds_are_unique_and_apart_from_cache_and_held_out_seeds(tr) -> None:
    fresh, data = tr["fresh"], tr["data"]
    grid = [(run, step, i) for run in (0, 1) for step in range(50) for i in range(32)]
    seeds = {fresh.scene_seed(run, step, i, 32) for run, step, i in grid}
    assert len(seeds) == 2 * 50 * 32
    # the cache uses TRAIN_SEED_BASE + i; held-out streams use seeds below it
    assert min(seeds) > data.TRAIN_SEED_BASE + 10**8
    with pytest.raises(ValueError, match="window index 32"):
        fresh.scene_seed(0, 0, 32, 32)


def test_bad_window_settings_and_sources_are_clear_errors(tr) -> None:
    fresh = tr["fresh"]
    with pytest.raises(ValueError, match="min_frames <= max_frames <= seq_len"):
        fresh.fresh_arrays(0, 0, min_frames=4, max_frames=2)
    with pytest.raises(ValueError, match="min_frames <= max_frames <= seq_len"):
        fresh.fresh_arrays(0, 0, min_frames=2, max_frames=60, seq_len=48)
    with pytest.raises(ValueError, match="unknown data source 'bogus'"):
        fresh.fresh_arrays(0, 0, source="bogus")


def test_the_prefetching_worker_gives_the_in_process_batches_in_order(tr) -> None:
    fresh = tr["fresh"]
    with fresh.FreshBatches(0, 2, 5, prefetch=2, **WINDOWS) as batches:
        got = list(batches)
    assert len(got) == 3
    for step, b in zip(range(2, 5), got, strict=True):
        ref = fresh.fresh_batch(0, step, **WINDOWS)
        assert torch.equal(b.imgs, ref.imgs) and torch.equal(b.depth, ref.depth)
        assert torch.equal(b.c2w, ref.c2w) and torch.equal(b.K, ref.K)
    with (
        fresh.FreshBatches(0, 0, 3, **WINDOWS) as batches,
        pytest.raises(ValueError, match="expected step 0, got 1"),
    ):
        batches.get(1)


def test_a_failing_worker_is_reported_not_waited_on(tr) -> None:
    fresh = tr["fresh"]
    with (
        fresh.FreshBatches(0, 0, 3, source="bogus", **WINDOWS) as batches,
        pytest.raises(RuntimeError, match="rendering batch 0 failed: unknown data source"),
    ):
        batches.get(0)


def _train(tr, out: Path, *extra: str) -> int:
    args = [
        "--out", str(out), "--config", "micro", "--fresh-scenes", "--seq-len", "8",
        "--min-frames", "2", "--max-frames", "4", "--frames-per-batch", "4",
        "--val-frames", "3", "--log-every", "2", "--val-every", "3", "--ckpt-every", "100",
        "--warmup", "2", "--threads", str(torch.get_num_threads()),
    ]  # fmt: skip
    return tr["train"].main([*args, *extra])


def test_a_fresh_scene_run_resumes_bit_identically_and_writes_no_cache(tr, tmp_path: Path) -> None:
    assert _train(tr, tmp_path / "full", "--steps", "4") == 0
    assert _train(tr, tmp_path / "cut", "--steps", "4", "--stop-after", "2") == 0
    assert _train(tr, tmp_path / "cut", "--steps", "4", "--resume") == 0
    a = torch.load(tmp_path / "full" / "ckpt.pt", weights_only=False)
    b = torch.load(tmp_path / "cut" / "ckpt.pt", weights_only=False)
    assert a["step"] == b["step"] == 4
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert not (tmp_path / "full" / "train_cache.npz").exists()
    assert (tmp_path / "full" / "weights.safetensors").is_file()


def test_train_refuses_windows_longer_than_the_sequences(tr, tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit):
        _train(tr, tmp_path / "bad", "--steps", "2", "--max-frames", "9")
    assert "need 1 <= --min-frames <= --max-frames <= --seq-len, got 2, 9, 8" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "bad" / "log.csv").exists()
