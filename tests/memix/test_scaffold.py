"""``memix new-plugin``: the generated skeleton is complete, clean, and passes its own checks."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from memix.cli import main
from memix.scaffold import PLUGIN_FILES, ScaffoldError, generate_plugin, validate_name
from memix.scaffold.overlay import create_overlay_venv, overlay_env

PLACEHOLDERS = ("__NAME__", "__PKG__", "__DIST__", "__CAMEL__", "__MEMIX_VERSION__")


def test_writes_every_file_without_placeholders(tmp_path: Path) -> None:
    root = generate_plugin("my_model", tmp_path)
    assert root == tmp_path / "memix-plugin-my-model"
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    expected = sorted(p.replace("__PKG__", "memix_my_model") for p in PLUGIN_FILES)
    assert files == expected
    for path in root.rglob("*"):
        if path.is_file():
            text = path.read_text(encoding="utf-8")
            assert not any(ph in text for ph in PLACEHOLDERS), path
            if path.suffix == ".py":
                compile(text, str(path), "exec")
    pyproject = (root / "pyproject.toml").read_text(encoding="utf-8")
    assert 'name = "memix-plugin-my-model"' in pyproject
    assert 'my_model = "memix_my_model.plugin"' in pyproject
    adapter = (root / "src/memix_my_model/adapter.py").read_text(encoding="utf-8")
    assert "class MyModelAdapter(BackboneAdapter)" in adapter
    assert 'name = "my_model"' in adapter
    assert not list(tmp_path.glob(".memix-plugin-*"))  # temporary directory renamed away


def test_generated_code_is_ruff_clean(tmp_path: Path) -> None:
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff not installed")
    root = generate_plugin("mymodel", tmp_path)
    for cmd in (["check"], ["format", "--check"]):  # with the skeleton's own ruff settings
        out = subprocess.run([ruff, *cmd, "."], cwd=root, capture_output=True, text=True)
        assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("bad", ["", "MyModel", "1model", "my-model", "class", "a b"])
def test_invalid_names_are_refused(bad: str) -> None:
    with pytest.raises(ScaffoldError, match="lower_snake_case"):
        validate_name(bad)


def test_existing_target_is_refused(tmp_path: Path) -> None:
    (tmp_path / "memix-plugin-mymodel").mkdir()
    with pytest.raises(ScaffoldError, match="already exists"):
        generate_plugin("mymodel", tmp_path)


def test_cli_writes_the_skeleton(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["new-plugin", "mymodel", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "pip install -e" in out and "[dev]" in out and "python -m pytest" in out
    assert (tmp_path / "memix-plugin-mymodel/src/memix_mymodel/adapter.py").is_file()
    assert main(["new-plugin", "mymodel", "--dir", str(tmp_path)]) == 2  # exists: user error


def test_generated_adapter_passes_check_adapter_in_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from memix.testing import check_adapter, random_frames

    root = generate_plugin("inproc", tmp_path)
    monkeypatch.syspath_prepend(str(root / "src"))
    module = importlib.import_module("memix_inproc.adapter")
    try:
        adapter = module.InprocAdapter()
        results = check_adapter(adapter, adapter.build, random_frames(3, size=(16, 16)))
        assert all(r.passed for r in results), [str(r) for r in results]
    finally:
        for name in [m for m in sys.modules if m.startswith("memix_inproc")]:
            del sys.modules[name]


def _run(python: Path, args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    # cwd outside the repository: a stale *.egg-info in the repo root would shadow metadata
    return subprocess.run(
        [str(python), *args], cwd=cwd, env=overlay_env(python), capture_output=True, text=True
    )


@pytest.mark.slow
def test_skeleton_installs_in_fresh_venv_and_its_test_passes(tmp_path: Path) -> None:
    python = create_overlay_venv(tmp_path / "venv")
    root = generate_plugin("freshmodel", tmp_path)
    before = _run(python, ["-m", "memix.cli", "plugins"], tmp_path)
    assert before.returncode == 0 and "freshmodel" not in before.stdout
    pip = ["-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "-e", str(root)]
    out = _run(python, pip, tmp_path)
    assert out.returncode == 0, out.stderr
    listed = _run(python, ["-m", "memix.cli", "plugins"], tmp_path)
    assert listed.returncode == 0, listed.stderr
    assert "freshmodel  [memix-plugin-freshmodel 0.1.0]  memix_freshmodel.plugin" in listed.stdout
    assert "backbones: freshmodel" in listed.stdout
    check = _run(python, ["-m", "memix.cli", "check", "freshmodel", "--size", "16x16"], tmp_path)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "8/8 checks passed" in check.stdout
    tests = _run(python, ["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"], root)
    assert tests.returncode == 0, tests.stdout[-3000:]
    assert " passed" in tests.stdout and "failed" not in tests.stdout
