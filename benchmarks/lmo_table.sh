#!/usr/bin/env bash
# Every run behind docs/RESULTS.md: 500 lmo-s2 pairs (seed 0), baselines and Horyon-lite.
# Usage: benchmarks/lmo_table.sh RUNS_DIR [CHECKPOINT]   (resumable: rerun to finish)
set -euo pipefail
RUNS=${1:?usage: lmo_table.sh RUNS_DIR [CHECKPOINT]}
CKPT=${2:-}
DATA=${HORYON_LMO:-../shared/data/lmo-s2}
H=${HORYON:-horyon}
mkdir -p "$RUNS"
[ -f "$RUNS/pairs.csv" ] || $H pairs --dataset "$DATA" --n 500 --seed 0 --out "$RUNS/pairs.csv"
ev() { local out=$1; shift; $H evaluate --dataset "$DATA" --pairs "$RUNS/pairs.csv" --out "$RUNS/$out" --no-progress "$@"; }
ev sift_oracle_oracle --method sift --crop oracle --mask oracle
ev xfeat_oracle_oracle --method xfeat --crop oracle --mask oracle
ev xfeat_norefine_oracle_oracle --method xfeat --crop oracle --mask oracle --set refine.method=none
ck=(); [ -n "$CKPT" ] && ck=(--checkpoint "$CKPT")
ev horyon_oracle_oracle --method horyon "${ck[@]}" --crop oracle --mask oracle
ev horyon_dense_oracle_oracle --method horyon "${ck[@]}" --crop oracle --mask oracle --set correspondences.sparse=none
ev horyon_norefine_oracle_oracle --method horyon "${ck[@]}" --crop oracle --mask oracle --set refine.method=none
ev horyon_oracle_predicted --method horyon "${ck[@]}" --crop oracle --mask predicted
ev horyon_self_predicted --method horyon "${ck[@]}" --crop self --mask predicted
for p in generic no_name misleading; do
  ev "horyon_oracle_predicted_$p" --method horyon "${ck[@]}" --crop oracle --mask predicted --prompt-type "$p"
  ev "horyon_self_predicted_$p" --method horyon "${ck[@]}" --crop self --mask predicted --prompt-type "$p"
done
loc() { local name=$1; shift; [ -f "$RUNS/localise_$name.json" ] || $H bench localise --dataset "$DATA" --frames 20 --json "$RUNS/localise_$name.json" "$@"; }
for p in standard generic no_name misleading; do loc "$p" --prompt-type "$p"; done
loc absent --prompts benchmarks/lmo-absent-prompts.json
loc pairs --pairs "$RUNS/pairs.csv" --limit 150
loc pairs_half --pairs "$RUNS/pairs.csv" --limit 150 --given-anchor-box
syn=(); [ -n "${HORYON_SYN_RUNS:-}" ] && syn=(--synthetic "$HORYON_SYN_RUNS")  # benchmarks/loc_val_reports.sh makes them
python benchmarks/results_table.py "$RUNS" "${syn[@]}" --out docs/RESULTS.md --readme README.md
