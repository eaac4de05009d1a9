#!/usr/bin/env bash
# The main job on bundled data (run by `make demo`): FAST+ re-horizoned to 400 ms on Meta-World
# expert actions, token statistics of a ROS2 MCAP log with a histogram, and constraint tables.
set -euo pipefail
FASTTOK=${1:-fasttok}
OUT=${OUT:-out}
mkdir -p "$OUT"
SAMPLE=datasets/samples/metaworld-demo.npz
LOG=datasets/samples/mcap-ros2/pick-place-v3.mcap

echo "== 1. FAST+ (trained on 1 s chunks) re-horizoned to 400 ms, measured at both horizons"
"$FASTTOK" re-horizon fast-plus --horizon 400ms --on "$SAMPLE" -o "$OUT/fast-plus-400ms"

echo
echo "== 2. Token statistics of a ROS2 MCAP log (action topic auto-detected) at 400 ms"
"$FASTTOK" stats "$LOG" --horizon 400ms --tokenizer fast-plus --plot "$OUT/token_lengths.png"
"$FASTTOK" -q stats "$LOG" --horizon 400ms --json > "$OUT/stats.json"

echo
echo "== 3. Constraint tables for decoding 400 ms chunks within a B that covers 99 % of real chunks"
"$FASTTOK" build-dp --tokenizer "$OUT/fast-plus-400ms" --auto-B 0.99 --coverage "$SAMPLE" -o "$OUT/constraints-400ms"

echo
echo "demo outputs in $OUT/: fast-plus-400ms/ (tokenizer), token_lengths.png, stats.json, constraints-400ms/"
