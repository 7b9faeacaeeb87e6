"""``training/run_experiment.py`` and its results store (``training/experiment_store.py``).

* a run's results are what its units give, in length / seed / policy order;
* a killed run continues from its partial file, running only the units it lacks, and
  ends with the same results as an unbroken run;
* a partial file of other settings is refused (naming the difference) unless discarded;
* runs over disjoint seeds merge into the run over their union; overlapping or
  differently set runs are refused.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

POLICIES = ["cut3r", "ttt3r_memix_no_update"]
LENGTHS = [3, 4]


@pytest.fixture(scope="module")
def tr(training_modules):
    return training_modules("run_experiment", "experiment_store")


def _run(tr, out: Path, seeds: list[int], **kw) -> dict:
    return tr["run_experiment"].run(out, None, POLICIES, LENGTHS, seeds, 1, **kw)


def _without_fps(data: dict) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "fps"} for r in data["results"]]


@pytest.fixture(scope="module")
def unbroken(tr, tmp_path_factory) -> dict:
    return _run(tr, tmp_path_factory.mktemp("unbroken"), [101, 202])


def test_a_run_holds_every_unit_in_order(unbroken) -> None:
    keys = [(r["frames"], r["seed"], r["policy"]) for r in unbroken["results"]]
    assert keys == [(n, s, p) for n in LENGTHS for s in (101, 202) for p in POLICIES]
    assert sorted(unbroken["curves"]) == [f"{p}/{s}" for p in POLICIES for s in (101, 202)]
    assert unbroken["settings"]["policies"] == POLICIES
    assert len(unbroken["settings"]["weights_sha256"]) == 64


def test_a_killed_run_continues_where_it_stopped(tr, unbroken, tmp_path, monkeypatch) -> None:
    import memix_cut3r.demo as demo  # run() imports run_policy from here at each call

    calls: list[int] = []
    original = demo.run_policy

    def dying(adapter, model, policy, rgb, progress=False):
        calls.append(len(rgb))
        if len(calls) == 5:  # the third unit's first policy
            raise KeyboardInterrupt
        return original(adapter, model, policy, rgb, progress)

    monkeypatch.setattr(demo, "run_policy", dying)
    with pytest.raises(KeyboardInterrupt):
        _run(tr, tmp_path, [101, 202])
    partial = json.loads((tmp_path / "results.partial.json").read_text())
    assert partial["units"] == [[3, 101], [3, 202]]
    assert not (tmp_path / "results.json").exists()

    calls.clear()

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(demo, "run_policy", counted)
    resumed = _run(tr, tmp_path, [101, 202])
    assert len(calls) == 2 * len(POLICIES)  # the two 4-frame units only
    assert _without_fps(resumed) == _without_fps(unbroken)
    assert resumed["curves"] == unbroken["curves"]
    assert not (tmp_path / "results.partial.json").exists()
    assert json.loads((tmp_path / "results.json").read_text())["seeds"] == [101, 202]


def test_a_partial_run_of_other_settings_is_refused(tr, tmp_path) -> None:
    store = tr["experiment_store"]
    data = store.load_partial(tmp_path, {"weights_sha256": "ab", "policies": ["cut3r"]}, False)
    store.add_unit(tmp_path, data, 3, 101, [], {})
    with pytest.raises(store.StoreError) as exc:
        _run(tr, tmp_path, [101])
    msg = str(exc.value)
    assert "results.partial.json holds a run with other settings" in msg
    assert "weights_sha256: 'ab' vs" in msg and "--restart" in msg
    done = _run(tr, tmp_path, [101], restart=True)
    assert {r["seed"] for r in done["results"]} == {101}


def test_the_command_names_a_bad_partial_file(tr, tmp_path, capsys) -> None:
    (tmp_path / "results.partial.json").write_text("{not json")
    code = tr["run_experiment"].main(["--out", str(tmp_path), "--lengths", "3", "--seeds", "101"])
    assert code == 2
    err = capsys.readouterr().err
    assert "results.partial.json: not a readable results file" in err


def test_runs_over_disjoint_seeds_merge_into_the_whole(tr, unbroken, tmp_path) -> None:
    store = tr["experiment_store"]
    a, b = tmp_path / "a", tmp_path / "b"
    _run(tr, b, [202])
    _run(tr, a, [101])
    merged = store.merge([b, a])
    assert merged["seeds"] == [101, 202]
    assert _without_fps(merged) == _without_fps(unbroken)
    assert merged["curves"] == unbroken["curves"]
    with pytest.raises(store.StoreError, match=r"seeds \[101\] are already in another"):
        store.merge([a, a])


def test_runs_of_other_settings_do_not_merge(tr, tmp_path) -> None:
    store = tr["experiment_store"]
    a, b = tmp_path / "a", tmp_path / "b"
    _run(tr, a, [101])
    tr["run_experiment"].run(b, None, POLICIES[:1], LENGTHS, [202], 1)
    with pytest.raises(store.StoreError, match="policies"):
        store.merge([a, b])
    old = tmp_path / "old"
    old.mkdir()
    (old / "results.json").write_text(json.dumps({"results": [], "curves": {}}))
    with pytest.raises(store.StoreError, match="older files cannot be resumed or merged"):
        store.merge([old])
