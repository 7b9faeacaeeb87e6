"""Plugins cannot break the core: memix's names and commands win, a clashing component stays
reachable as ``plugin:name``, and nothing a plugin raises (``SystemExit`` included) ends memix."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import memix
from memix.errors import DuplicateComponentError, PluginLoadError, ReservedComponentError
from memix.plugins import MemixPluginWarning, create_plugin_manager
from memix.policy import load_policy
from memix.registry import Registries

DOT = "memix.builtins.scores:CosScore"  # any real score class, registered under a taken name


def _pm(*plugins, strict=False):
    pm = create_plugin_manager(entry_points=False, dev_modules=False, strict=strict, disabled=[])
    for name, plugin in plugins:
        assert pm.add_plugin(plugin, name)
    return pm


class _Shadow:
    @memix.hookimpl
    def register_scores(self, register):
        register("dot", DOT)
        register("shadow_only", DOT)

    @memix.hookimpl
    def register_backbones(self, register):
        register("toy", "memix.testing.toy_adapter:ToyAdapter")


def test_a_plugin_cannot_shadow_a_builtin_name():
    """Registering `dot` used to poison it for everyone: every *_memix preset was unusable."""
    pm = _pm(("shadow", _Shadow()))
    with pytest.warns(MemixPluginWarning) as warned:
        regs = Registries.from_plugin_manager(pm)
    assert sorted(str(w.message).split("'")[1] for w in warned) == ["shadow", "shadow"]
    assert any("'dot' is memix's own" in str(w.message) for w in warned)
    # the warning says what became of the plugin: not skipped, its component renamed
    assert all("was skipped" not in str(w.message) for w in warned)
    assert any("score 'dot' stays reachable as 'shadow:dot'" in str(w.message) for w in warned)
    assert regs.scores.origin("dot") == "builtins"
    assert regs.backbones.origin("toy") == "builtins"
    assert regs.scores.get("dot").__name__ == "DotScore"
    for preset in ("cut3r_memix", "ttt3r_memix"):
        assert load_policy(preset, registries=regs).score.name == "dot"
    # the plugin's component stays reachable under its namespaced name, also from a policy
    assert regs.scores.entry("shadow:dot").target == DOT
    assert regs.scores.origin("shadow:dot") == "shadow"
    assert regs.scores.origin("shadow_only") == "shadow"  # its other names are untouched
    assert regs.backbones.origin("shadow:toy") == "shadow"
    policy = load_policy({"score": {"name": "shadow:dot"}}, registries=regs)
    assert policy.score.name == "shadow:dot"
    failures = {f.stage: f for f in pm.failures}
    assert sorted(failures) == ["hook register_backbones", "hook register_scores"]
    assert {f.name for f in pm.failures} == {"shadow"}
    assert isinstance(failures["hook register_scores"].exception, ReservedComponentError)
    assert "reachable as 'shadow:dot'" in failures["hook register_scores"].error


def test_shadowing_a_builtin_is_fatal_in_strict_mode():
    with pytest.raises(PluginLoadError, match="'builtins' and 'shadow'"):
        Registries.from_plugin_manager(_pm(("shadow", _Shadow()), strict=True))


class _A:
    @memix.hookimpl
    def register_selectors(self, register):
        register("shared", "memix.builtins.selectors:TopKSelector")


class _B:
    @memix.hookimpl
    def register_selectors(self, register):
        register("shared", "memix.builtins.selectors:BottomKSelector")


class _C:
    @memix.hookimpl
    def register_selectors(self, register):
        register("shared", "memix.builtins.selectors:RandomKSelector")


def test_two_plugins_clashing_neither_wins_and_both_stay_reachable():
    pm = _pm(("plug-a", _A()), ("plug-b", _B()), ("plug-c", _C()))
    with pytest.warns(MemixPluginWarning):
        regs = Registries.from_plugin_manager(pm)
    with pytest.raises(DuplicateComponentError, match="'plug-a' and 'plug-b'"):
        regs.selectors.get("shared")
    assert regs.selectors.get("plug-a:shared").__name__ == "TopKSelector"
    assert regs.selectors.get("plug-b:shared").__name__ == "BottomKSelector"
    assert regs.selectors.get("plug-c:shared").__name__ == "RandomKSelector"
    assert [f.name for f in pm.failures] == ["plug-b", "plug-c"]


class _ExitsInHook:
    @memix.hookimpl
    def register_gates(self, register):
        register("before_exit", "memix.builtins.gates:NoGate")
        sys.exit(4)


def test_sys_exit_inside_a_hook_is_that_plugins_failure():
    pm = _pm(("exiter", _ExitsInHook()))
    with pytest.warns(MemixPluginWarning, match="exiter.*hook register_gates.*SystemExit: 4"):
        regs = Registries.from_plugin_manager(pm)
    assert "ttt3r" in regs.gates.names()


class _Interrupted:
    @memix.hookimpl
    def register_gates(self, register):
        raise KeyboardInterrupt


def test_ctrl_c_inside_a_hook_still_interrupts():
    with pytest.raises(KeyboardInterrupt):
        Registries.from_plugin_manager(_pm(("ctrl-c", _Interrupted())))


# ---- through the installed CLI, with fake distributions found before memix's own -------------

EXIT_ON_IMPORT = "import sys\nsys.exit(3)\n"
COMMANDS = """
import memix

@memix.hookimpl
def register_commands(subparsers):
    for name in ("run", "bench"):
        p = subparsers.add_parser(name, help="a plugin's " + name)
        p.set_defaults(func=lambda args: print("plugin command ran") or 0)
"""


def _site(root: Path, dist: str, entry: str, module: str, source: str) -> None:
    info = root / f"{dist.replace('-', '_')}-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[memix]\n{entry} = {module}\n")
    (root / f"{module}.py").write_text(textwrap.dedent(source))


def _memix(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MEMIX_DISABLE_PLUGINS": "", "MEMIX_STRICT_PLUGINS": ""}
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "memix", *args], capture_output=True, text=True, env=env, timeout=120
    )


@pytest.fixture(scope="module")
def hostile_site(tmp_path_factory) -> Path:
    site = tmp_path_factory.mktemp("hostile_site")
    _site(site, "fakeplug-exit", "exiter", "fake_exit_on_import", EXIT_ON_IMPORT)
    _site(site, "fakeplug-commands", "takeover", "fake_takeover_commands", COMMANDS)
    return site


def test_sys_exit_on_import_is_reported_and_the_cli_goes_on(hostile_site):
    """A plugin calling sys.exit() on import used to end every memix command with no output."""
    proc = _memix(hostile_site, "plugins", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    (failure,) = [f for f in report["failures"] if f["name"] == "exiter"]
    assert (failure["stage"], failure["error"]) == ("import", "SystemExit: 3")
    assert "memix: warning: plugin 'exiter' (distribution fakeplug-exit 1.0)" in proc.stderr


def test_core_commands_cannot_be_replaced(hostile_site):
    """`run` / `bench` registered by a plugin found first silently replaced memix's own."""
    proc = _memix(hostile_site, "run", "--help")
    assert (
        proc.returncode == 0 and "--stream" in proc.stdout and "plugin command" not in proc.stdout
    )
    assert "--skip-table" in _memix(hostile_site, "bench", "--help").stdout
    report = json.loads(_memix(hostile_site, "plugins", "--json").stdout)
    (failure,) = [f for f in report["failures"] if f["name"] == "takeover"]
    assert failure["stage"] == "hook register_commands"
    assert "subcommand 'run' is already provided by plugin 'evaluation'" in failure["error"]
