"""Memory against stream length and fps per policy at the toy/tiny configuration.

Runs ``memix bench --backbone toy --config toy-tiny --frames 2000`` (see
``memix/evaluation/bench_cmd.py``): the paper's Table 5 layout (fps and peak memory of each base
rule with and without MeMix, each measured in a fresh process), then one ``ttt3r_memix`` stream of
2,000 frames with the peak memory read at frames 100 … 2000.

Target: peak memory at frame 2000 ≤ 1.05 × peak at frame 100. Last line:
``memory_growth: <ratio>``. Extra arguments are passed on to ``memix bench`` (e.g.
``--backbone cut3r --config cut3r-mini --device cuda``).
"""

from __future__ import annotations

import subprocess
import sys


def main(argv: list[str]) -> int:
    cmd = [
        sys.executable, "-m", "memix.cli", "bench",
        "--backbone", "toy", "--config", "toy-tiny",
        "--frames", "2000", "--fps-frames", "200", "--threads", "1",
        *argv,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    sys.stdout.write(proc.stdout)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
