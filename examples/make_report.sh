#!/usr/bin/env bash
# Regenerate examples/report/: every base rule and its MeMix variant on two synthetic streams
# (`memix stream synth`), scored for pose, depth and reconstruction at several horizons.
#
#   examples/make_report.sh                                  # toy backbone (random weights)
#   BACKBONE=cut3r CONFIG=cut3r-mini WEIGHTS=w.safetensors examples/make_report.sh
#
# Environment: BACKBONE (toy), CONFIG (toy-small), WEIGHTS (none), FRAMES (50,100,200,300),
# WORKERS (1), OUT (examples/report).
set -euo pipefail
cd "$(dirname "$0")/.."
BACKBONE=${BACKBONE:-toy}
CONFIG=${CONFIG:-toy-small}
FRAMES=${FRAMES:-50,100,200,300}
WORKERS=${WORKERS:-1}
OUT=${OUT:-examples/report}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
max=${FRAMES##*,}
memix stream synth "$work/synth_seed0.mcap" --frames "$max" --seed 0
memix stream synth "$work/synth_seed1_revisits.mcap" --frames "$max" --seed 1 --revisits
args=(eval all --backbone "$BACKBONE" --config "$CONFIG" --frames "$FRAMES" --workers "$WORKERS"
      --out "$work/eval" --title "memix sample report ($BACKBONE / $CONFIG, synthetic streams)")
[ -n "${WEIGHTS:-}" ] && args+=(--weights "$WEIGHTS")
for p in cut3r cut3r_memix ttt3r ttt3r_memix ttsa3r ttsa3r_memix; do args+=(--policy "$p"); done
args+=(--stream "$work/synth_seed0.mcap" --stream "$work/synth_seed1_revisits.mcap")
echo "+ memix ${args[*]}"
memix "${args[@]}"
mkdir -p "$OUT"
cp "$work"/eval/{report.md,table.csv,table.json,settings.json} "$work"/eval/*.png "$OUT"/
echo "report written to $OUT/report.md"
