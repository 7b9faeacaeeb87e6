"""`gymnasium.make("memix/...")` works in a fresh interpreter with nothing of memix imported
(it failed with "Namespace memix not found" unless memix_stream had been imported)."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
from pathlib import Path

from memix_stream import synth

CHILD = r"""
import sys
import gymnasium

assert not any(m.split(".")[0] in ("memix", "memix_stream") for m in sys.modules), "imported"
ids = sorted(k for k in gymnasium.envs.registry if k.startswith("memix/"))
assert ids == ["memix/Reconstruction-v0", "memix/StreamReplay-v0"], ids
replay = gymnasium.make("memix/StreamReplay-v0", path=sys.argv[1])
obs, info = replay.reset()
assert info["frame_index"] == 0
env = gymnasium.make("memix/Reconstruction-v0", path=sys.argv[1], backbone="toy", max_frames=2)
env.reset(seed=0)
info = env.step(None)[4]
assert info["frame_index"] == 1 and info["tokens_written"] > 0
assert type(env.unwrapped).__module__ == "memix.envs.reconstruction"
print("ok")
"""


def test_gymnasium_make_needs_no_import(tmp_path):
    path = tmp_path / "s.mcap"
    synth.write(path, 3, width=16, height=12)
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, timeout=300
    )
    pth = Path(sysconfig.get_paths()["purelib"]) / "memix-gymnasium.pth"
    hint = "" if pth.exists() else f" ({pth} is missing: reinstall memix with pip install -e .)"
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:] + hint


def test_the_hook_registers_when_gymnasium_is_already_imported():
    code = (
        "import gymnasium, _memix_gymnasium\n"
        "gymnasium.envs.registry.pop('memix/Reconstruction-v0', None)\n"
        "_memix_gymnasium.install()\n"
        "assert 'memix/Reconstruction-v0' in gymnasium.envs.registry\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_hook_and_memix_envs_register_the_same_entry_points():
    import gymnasium

    import _memix_gymnasium
    import memix.envs

    for env_id, entry_point in _memix_gymnasium.ENVIRONMENTS.items():
        assert gymnasium.spec(env_id).entry_point == entry_point
    assert _memix_gymnasium.ENVIRONMENTS["memix/Reconstruction-v0"] == (
        memix.envs.RECONSTRUCTION_ENTRY_POINT
    )
