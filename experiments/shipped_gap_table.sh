#!/bin/bash
# Issue 22's test table in one command: the shipped MG's default fill (`map` with its chosen settings,
# from the joint Gaussian, guarded as `reconstruct`'s default is) and its `fill`, against every
# classical baseline and the capture-software fills (run here too, on the same 58 test windows, every
# 3rd, and seed-2 masks), in all 24 settings; then the results page's section.
#   experiments/shipped_gap_table.sh        (DATA=prepared/bandai, OUT=out/shipped_gap; ~35 min on 2 cores in round 14; round 18, with the mirror average, about 2 h of one-thread processes)
set -eu
DATA=${DATA:-prepared/bandai}; OUT=${OUT:-out/shipped_gap}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
$PY experiments/gap_table.py --data "$DATA" --split test --every 3 --seed 2 --checkpoint mg=mg-bandai2 \
    --map-set mg=workers=2 --methods linear,cubic,pca,gaussian,st_gaussian,joint_gaussian,td_pca,fill,map \
    --out "$OUT/test.json" > "$OUT/test.log" 2>&1
$PY experiments/practice_fills_table.py --data "$DATA" --split test --every 3 --seed 2 \
    --methods quintic,pattern,rigid --out "$OUT/practice.json" > "$OUT/practice.log" 2>&1
cp "$OUT/test.json" docs/results/gap_table_shipped_test.json
cp "$OUT/practice.json" docs/results/practice_fills_shipped_test.json
$PY experiments/gap_table.py --show docs/results/gap_table_shipped_test.json docs/results/practice_fills_shipped_test.json \
    --section "Gap filling with the shipped MG: every method x setting (test split, 58 windows, seed-2 masks)" \
    "docs/log/round-18.md, \"The test table\"" "experiments/shipped_gap_table.sh" \
    --out docs/results/gap_table_shipped.json
