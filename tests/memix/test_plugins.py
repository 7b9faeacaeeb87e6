"""Plugin loading: fake distributions on sys.path, strict mode, disable list, validation."""

from __future__ import annotations

import importlib.metadata as md
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

from memix.errors import PluginLoadError
from memix.plugins import (
    BUILTINS_NAME,
    MemixPluginWarning,
    create_plugin_manager,
)
from memix.registry import Registries

GOOD = """
import memix

@memix.hookimpl
def register_scores(register):
    register("fake_score", "fake_scores_mod:FakeScore")
"""
BROKEN = "import this_module_does_not_exist_anywhere\n"
MISSPELT = """
import memix

@memix.hookimpl
def register_scorez(register):
    register("typo", "x:y")
"""


def make_dist(
    root: Path, dist: str, version: str, entries: dict[str, str], modules: dict[str, str]
) -> Path:
    """Write a minimal installed distribution (dist-info + modules) into ``root``."""
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n", encoding="utf-8"
    )
    lines = "\n".join(f"{name} = {target}" for name, target in entries.items())
    (info / "entry_points.txt").write_text(f"[memix]\n{lines}\n", encoding="utf-8")
    for name, source in modules.items():
        (root / f"{name}.py").write_text(textwrap.dedent(source), encoding="utf-8")
    return root


@pytest.fixture
def fake_site(tmp_path, monkeypatch):
    """A sys.path entry holding fake plugin distributions; their modules are forgotten after."""
    monkeypatch.syspath_prepend(str(tmp_path))
    before = set(sys.modules)
    yield tmp_path
    for name in set(sys.modules) - before:
        if name.startswith(("fake_", "fakeplug")):
            del sys.modules[name]


def fake_eps(dist_names: set[str]) -> list[md.EntryPoint]:
    return [ep for ep in md.entry_points(group="memix") if ep.dist and ep.dist.name in dist_names]


def test_broken_plugin_is_reported_and_skipped(fake_site):
    make_dist(
        fake_site, "fakeplug-good", "1.2", {"fakegood": "fake_good_mod"}, {"fake_good_mod": GOOD}
    )
    make_dist(
        fake_site,
        "fakeplug-broken",
        "0.3",
        {"fakebroken": "fake_broken_mod"},
        {"fake_broken_mod": BROKEN},
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pm = create_plugin_manager(disabled=[])  # all installed entry points, fakes included
    messages = [str(w.message) for w in caught if issubclass(w.category, MemixPluginWarning)]
    assert any("'fakebroken'" in m and "ModuleNotFoundError" in m for m in messages)
    assert "fakegood" in pm.records and pm.records["fakegood"].version == "1.2"
    assert pm.records["fakegood"].distribution == "fakeplug-good"
    assert not pm.has_plugin("fakebroken")
    (failure,) = [f for f in pm.failures if f.name == "fakebroken"]
    assert failure.distribution == "fakeplug-broken"
    assert failure.version == "0.3"
    assert failure.stage == "import"
    assert failure.error.startswith("ModuleNotFoundError: No module named 'this_module_does")
    assert isinstance(failure.exception, ModuleNotFoundError)
    regs = Registries.from_plugin_manager(pm)
    assert regs.scores.origin("fake_score") == "fakegood"
    assert regs.scores.origin("dot") == BUILTINS_NAME


def test_strict_mode_makes_a_failure_fatal(fake_site, monkeypatch):
    make_dist(
        fake_site,
        "fakeplug-broken",
        "0.3",
        {"fakebroken": "fake_broken_mod"},
        {"fake_broken_mod": BROKEN},
    )
    monkeypatch.setenv("MEMIX_STRICT_PLUGINS", "1")
    with pytest.raises(
        PluginLoadError,
        match=r"plugin 'fakebroken' \(distribution "
        r"fakeplug-broken 0.3\) failed at import",
    ):
        create_plugin_manager(entry_points=fake_eps({"fakeplug-broken"}), disabled=[])


def test_disable_list_blocks_by_name(fake_site, monkeypatch):
    make_dist(
        fake_site, "fakeplug-good", "1.2", {"fakegood": "fake_good_mod"}, {"fake_good_mod": GOOD}
    )
    make_dist(
        fake_site,
        "fakeplug-broken",
        "0.3",
        {"fakebroken": "fake_broken_mod"},
        {"fake_broken_mod": BROKEN},
    )
    monkeypatch.setenv("MEMIX_DISABLE_PLUGINS", " fakegood , fakebroken")
    pm = create_plugin_manager(entry_points=fake_eps({"fakeplug-good", "fakeplug-broken"}))
    assert pm.disabled == ["fakegood", "fakebroken"]
    assert not pm.has_plugin("fakegood") and pm.is_blocked("fakegood")
    assert pm.failures == []  # a blocked broken plugin is never imported
    assert "fake_broken_mod" not in sys.modules
    assert "fake_score" not in Registries.from_plugin_manager(pm).scores


def test_builtins_cannot_be_disabled():
    with pytest.warns(MemixPluginWarning, match="cannot be disabled"):
        pm = create_plugin_manager(entry_points=False, disabled=["builtins"])
    assert pm.has_plugin(BUILTINS_NAME)


def test_misspelt_hook_fails_that_plugin_only(fake_site):
    make_dist(
        fake_site,
        "fakeplug-typo",
        "1.0",
        {"faketypo": "fake_typo_mod"},
        {"fake_typo_mod": MISSPELT},
    )
    make_dist(
        fake_site, "fakeplug-good", "1.2", {"fakegood": "fake_good_mod"}, {"fake_good_mod": GOOD}
    )
    with pytest.warns(MemixPluginWarning, match="faketypo"):
        pm = create_plugin_manager(
            entry_points=fake_eps({"fakeplug-typo", "fakeplug-good"}), disabled=[]
        )
    (failure,) = pm.failures
    assert (failure.name, failure.stage) == ("faketypo", "register")
    assert "register_scorez" in failure.error
    assert not pm.has_plugin("faketypo") and pm.has_plugin("fakegood")
    pm.check_pending()  # the rollback left nothing unknown behind


def test_entry_point_name_taken_by_another_distribution(fake_site):
    make_dist(
        fake_site, "fakeplug-a", "1.0", {"fakesame": "fake_good_mod"}, {"fake_good_mod": GOOD}
    )
    make_dist(
        fake_site / "b",
        "fakeplug-b",
        "2.0",
        {"fakesame": "fake_other_mod"},
        {"fake_other_mod": GOOD},
    )
    sys.path.insert(1, str(fake_site / "b"))
    try:
        with pytest.warns(MemixPluginWarning, match="already taken by fakeplug-a"):
            pm = create_plugin_manager(
                entry_points=fake_eps({"fakeplug-a", "fakeplug-b"}), disabled=[]
            )
    finally:
        sys.path.remove(str(fake_site / "b"))
    assert pm.records["fakesame"].distribution == "fakeplug-a"
    (failure,) = pm.failures
    assert failure.distribution == "fakeplug-b"
    assert "fake_other_mod" not in sys.modules


def test_dev_modules_env(fake_site, monkeypatch):
    (fake_site / "fake_dev_mod.py").write_text(textwrap.dedent(GOOD), encoding="utf-8")
    monkeypatch.setenv("MEMIX_PLUGIN_MODULES", "devplug=fake_dev_mod")
    pm = create_plugin_manager(entry_points=False, disabled=[])
    assert pm.records["devplug"].module == "fake_dev_mod"
    assert Registries.from_plugin_manager(pm).scores.origin("fake_score") == "devplug"


def test_installed_entry_points_include_builtins():
    names = {
        ep.name: ep.value
        for ep in md.entry_points(group="memix")
        if ep.dist and ep.dist.name == "memix"
    }
    assert names["builtins"] == "memix.builtins"
    assert names["stream"] == "memix.stream_plugin"
    assert names["evaluation"] == "memix.evaluation.plugin"


def test_loading_plugins_and_registries_imports_no_torch():
    code = (
        "import sys, warnings; warnings.simplefilter('ignore')\n"
        "from memix.plugins import create_plugin_manager\n"
        "from memix.registry import Registries\n"
        "pm = create_plugin_manager(entry_points=False)\n"
        "r = Registries.from_plugin_manager(pm)\n"
        "assert r.selectors.names() == ['all', 'bottom_k', 'none', 'random_k', 'top_k']\n"
        "heavy = ('torch', 'memix.builtins.scores', 'memix.testing')\n"
        "bad = [m for m in heavy if m in sys.modules]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
