#!/usr/bin/env bash
# Regenerate examples/report/: every base rule and its MeMix variant on two synthetic streams
# (`memix stream synth`), scored for pose, depth and reconstruction at several horizons.
#
#   examples/make_report.sh                      # the shipped tiny CUT3R (memix-plugin-cut3r)
#   BACKBONE=cut3r WEIGHTS=w.safetensors examples/make_report.sh   # your converted checkpoint
#   BACKBONE=toy CONFIG=toy-small examples/make_report.sh          # the random-weight toy model
#
# Environment: BACKBONE (cut3r), CONFIG (none: from the weights' metadata), WEIGHTS (the
# shipped synthetic-room weights), FRAMES (50,100,200,300), WORKERS (1), OUT (examples/report).
set -euo pipefail
cd "$(dirname "$0")/.."
BACKBONE=${BACKBONE:-cut3r}
CONFIG=${CONFIG:-}
if [ "$BACKBONE" = cut3r ] && [ -z "${WEIGHTS:-}" ] && [ -z "$CONFIG" ]; then
  WEIGHTS=$(python -c "from memix_cut3r.demo import shipped_weights; print(shipped_weights())")
fi
FRAMES=${FRAMES:-50,100,200,300}
WORKERS=${WORKERS:-1}
OUT=${OUT:-examples/report}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
max=${FRAMES##*,}
memix stream synth "$work/synth_seed0.mcap" --frames "$max" --seed 0
memix stream synth "$work/synth_seed1_revisits.mcap" --frames "$max" --seed 1 --revisits
label=${CONFIG:-$(basename "${WEIGHTS:-random}" .safetensors)}
args=(eval all --backbone "$BACKBONE" --frames "$FRAMES" --workers "$WORKERS"
      --out "$work/eval" --title "memix sample report ($BACKBONE / $label, synthetic streams)")
[ -n "$CONFIG" ] && args+=(--config "$CONFIG")
[ -n "${WEIGHTS:-}" ] && args+=(--weights "$WEIGHTS")
for p in cut3r cut3r_memix ttt3r ttt3r_memix ttsa3r ttsa3r_memix; do args+=(--policy "$p"); done
args+=(--stream "$work/synth_seed0.mcap" --stream "$work/synth_seed1_revisits.mcap")
echo "+ memix ${args[*]}"
memix "${args[@]}"
mkdir -p "$OUT"
cp "$work"/eval/{report.md,table.csv,table.json,settings.json} "$work"/eval/*.png "$OUT"/
echo "report written to $OUT/report.md"
