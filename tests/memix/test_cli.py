"""The memix CLI: policy commands, plugins listing, plugin commands, error handling."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

from memix.cli import main

HELLO_PLUGIN = """
import memix

@memix.hookimpl
def register_commands(subparsers):
    p = subparsers.add_parser("hello", help="say hello")
    p.add_argument("--who", default="world")
    p.set_defaults(func=lambda args: print(f"hello {args.who}") or 0)
"""
CLASH_PLUGIN = """
import memix

@memix.hookimpl
def register_commands(subparsers):
    subparsers.add_parser("policy", help="tries to take a built-in name")
"""


def run_cli(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None):
    full = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "memix", *args],
        capture_output=True,
        text=True,
        env=full,
        cwd=cwd,
        timeout=120,
    )


def test_validate_reports_each_bad_file_and_exits_1(tmp_path, capsys):
    good = tmp_path / "good.yaml"
    good.write_text("name: mine\nselector: {name: bottom_k, params: {k: 0.5}}\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("selector: {name: botom_k}\n")
    worse = tmp_path / "worse.yaml"
    worse.write_text("seed: [\n")
    assert main(["policy", "validate", str(good), str(bad), str(worse)]) == 1
    out, err = capsys.readouterr()
    assert out.splitlines() == [f"{good}: ok (mine)"]
    assert f"{bad}:1:18: selector.name: unknown selector 'botom_k'. Did you mean 'bottom_k'?" in err
    assert f"{worse}:2:1: YAML syntax error:" in err
    assert "Traceback" not in err
    assert main(["policy", "validate", str(good), "ttt3r_memix"]) == 0


def test_show_prints_resolved_policy_with_overrides(capsys):
    assert main(["policy", "show", "ttt3r_memix", "--set", "selector.params.k=52"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["selector"] == {"name": "bottom_k", "params": {"k": 52, "anchor": None}}
    assert shown["partition"] == {"name": "contiguous", "params": {"num_patches": None}}
    assert shown["score"] == {"name": "dot", "params": {"state": "candidate", "tokens": "image"}}
    assert shown["first_frame"] == "masked"


def test_user_errors_are_one_message_exit_2(capsys):
    assert main(["policy", "show", "ttt3r_memx"]) == 2
    err = capsys.readouterr().err
    assert "memix: error: no policy file or preset named 'ttt3r_memx'. Did you mean " in err
    assert "Traceback" not in err
    assert main(["policy", "show", "cut3r", "--set", "selector.name=top_kk"]) == 2
    assert "unknown selector 'top_kk'. Did you mean 'top_k'?" in capsys.readouterr().err


def test_schema_and_list(tmp_path, capsys):
    out = tmp_path / "schema.json"
    assert main(["policy", "schema", "-o", str(out)]) == 0
    schema = json.loads(out.read_text())
    assert "bottom_k" in schema["properties"]["selector"]["anyOf"][0]["enum"]
    assert main(["policy", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} >= {"cut3r", "ttt3r_memix", "ttt3r_memix_no_update"}
    assert all(r["description"] for r in rows)


def test_plugins_json_lists_builtins(capsys):
    assert main(["plugins", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    (builtins,) = [p for p in report["plugins"] if p["name"] == "builtins"]
    assert builtins["distribution"] == "memix" and builtins["module"] == "memix.builtins"
    assert builtins["components"]["selectors"] == ["all", "bottom_k", "none", "random_k", "top_k"]
    assert builtins["components"]["commands"] == ["demo", "plugins", "policy"]
    assert "register_scores" in builtins["hooks"]
    assert set(report) == {"plugins", "failures", "disabled", "conflicts"}


def test_no_arguments_prints_help(capsys):
    assert main([]) == 0
    assert "plugins" in capsys.readouterr().out


@pytest.fixture
def plugin_site(tmp_path):
    """A directory with a fake broken distribution and two command plugins."""
    info = tmp_path / "fakeplug_broken-0.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug-broken\nVersion: 0.3\n")
    (info / "entry_points.txt").write_text("[memix]\nfakebroken = fake_cli_broken_mod\n")
    (tmp_path / "fake_cli_broken_mod.py").write_text("raise ImportError('no CUDA here')\n")
    (tmp_path / "fake_hello_mod.py").write_text(textwrap.dedent(HELLO_PLUGIN))
    (tmp_path / "fake_clash_mod.py").write_text(textwrap.dedent(CLASH_PLUGIN))
    return tmp_path


def _env(site: Path, **extra: str) -> dict[str, str]:
    path = os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])
    return {"PYTHONPATH": path, "MEMIX_DISABLE_PLUGINS": "", **extra}


def test_broken_plugin_does_not_take_the_cli_down(plugin_site):
    env = _env(plugin_site, MEMIX_PLUGIN_MODULES="hello=fake_hello_mod,clash=fake_clash_mod")
    proc = run_cli("plugins", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    (failure,) = [f for f in report["failures"] if f["name"] == "fakebroken"]
    assert failure == {
        "name": "fakebroken",
        "distribution": "fakeplug-broken",
        "version": "0.3",
        "stage": "import",
        "error": "ImportError: no CUDA here",
    }
    (clash,) = [f for f in report["failures"] if f["name"] == "clash"]
    assert clash["stage"] == "hook register_commands"
    assert "subcommand 'policy' is already provided by plugin 'builtins'" in clash["error"]
    (hello,) = [p for p in report["plugins"] if p["name"] == "hello"]
    assert hello["components"] == {"commands": ["hello"]}
    assert "memix: warning: plugin 'fakebroken' (distribution fakeplug-broken 0.3)" in proc.stderr
    greeted = run_cli("hello", "--who", "memix", env=env)
    assert (greeted.returncode, greeted.stdout) == (0, "hello memix\n")


def test_strict_mode_fails_with_one_message(plugin_site):
    proc = run_cli(
        "plugins",
        env=_env(
            plugin_site, MEMIX_STRICT_PLUGINS="1", MEMIX_DISABLE_PLUGINS="stream,evaluation,cut3r"
        ),
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith(
        "memix: error: plugin 'fakebroken' (distribution fakeplug-broken 0.3) failed at import: "
        "ImportError: no CUDA here"
    )
    assert "Traceback" not in proc.stderr


def test_disable_plugins_env(plugin_site):
    proc = run_cli("plugins", "--json", env=_env(plugin_site, MEMIX_DISABLE_PLUGINS="fakebroken"))
    report = json.loads(proc.stdout)
    assert "fakebroken" in report["disabled"]
    assert not [f for f in report["failures"] if f["name"] == "fakebroken"]


def test_cli_startup_with_every_installed_plugin_imports_no_torch():
    code = (
        "import sys, warnings; warnings.simplefilter('ignore')\n"
        "from memix.cli import build_parser\n"
        "from memix.registry import get_registries\n"
        "build_parser(); get_registries()\n"
        "print('torch' in sys.modules)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert proc.stdout.strip() == "False"


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["policy", "schema", "-o", "{dir}"], "--output {dir}: is a folder; give a file name"),
        (["policy", "schema", "-o", "{file}/s.json"], "--output {file}/s.json: cannot write: "),
        (["demo", "toy", "--out", "{file}"], "--out {file}: exists and is not a folder"),
        (["demo", "toy", "--out", "{file}/d"], "--out {file}/d: cannot create the folder: "),
    ],
)
def test_unwritable_output_paths_are_one_message(tmp_path, capsys, argv, fragment):
    where = {"dir": str(tmp_path), "file": str(tmp_path / "f")}
    (tmp_path / "f").write_text("a file, not a folder")
    assert main([a.format(**where) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and fragment.format(**where) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]  # nothing half-written
