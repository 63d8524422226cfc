#!/usr/bin/env bash
# The localiser on unseen synthetic objects (data/loc-val), the reports behind docs/RESULTS.md's sentence on them.
# Usage: benchmarks/loc_val_reports.sh SYN_DIR   (resumable: a report already there is kept)
set -euo pipefail
OUT=${1:?usage: loc_val_reports.sh SYN_DIR}
DATA=${HORYON_LOC_VAL:-data/loc-val}
H=${HORYON:-horyon}
mkdir -p "$OUT"
[ -f "$DATA/prompts.json" ] || $H synth --out "$DATA" --scenes 40 --views-per-scene 3 --seed 97 --targets-per-scene 4 \
  --distractors 4 10 --confusers 0.5 --pairs 10 --workers 2
[ -f "$OUT/unknown-names.json" ] || python benchmarks/unknown_names.py "$DATA/prompts.json" "$OUT/unknown-names.json"
loc() { local name=$1; shift; [ -f "$OUT/localise_$name.json" ] || $H bench localise --dataset "$DATA" --split train --frames 3 --json "$OUT/localise_$name.json" "$@"; }
loc standard
loc misleading --prompt-type misleading
loc absent --absent
loc unknown --prompts "$OUT/unknown-names.json"
loc unknown_absent --prompts "$OUT/unknown-names.json" --absent
