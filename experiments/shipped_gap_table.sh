#!/bin/bash
# Issue 22's test table in one command: the shipped MG's default fill (`map` with its chosen settings,
# from its style-mixture start, guarded as `reconstruct`'s default is) and its `fill`, against every
# classical baseline, the style mixture itself and the capture-software fills (run here too, on the
# same 58 test windows, every 3rd, and seed-2 masks), in all 24 settings; then the results page's section.
# Two one-thread processes side by side (the gaps / the random dropouts, about equal work), then the merge.
#   experiments/shipped_gap_table.sh        (DATA=prepared/bandai, OUT=out/shipped_gap; round 20: about 65 min on 2 cores;
#   round 21 ran the same settings as four processes beside other jobs, about 95 min: each random-dropout
#   `map` cell takes 20-23 min on a shared core; round 23 as three processes: the gaps 88 min, the random
#   dropouts 55 + 20 min, so these two halves are about equal)
#   REFRESH_MAP=1 experiments/shipped_gap_table.sh   reruns only the default fill (`map`) of the settings with
#   gaps inside the take -- what a change to the style experts or their gate moves -- and keeps every other row
#   (the paper protocol's, the baselines', `fill`'s) of the committed table (round 26: about 80 min on 2 cores)
set -eu
DATA=${DATA:-prepared/bandai}; OUT=${OUT:-out/shipped_gap}
PY=${PY:-.venv/bin/python}
TABLE=docs/results/gap_table_shipped_test.json
mkdir -p "$OUT"
METHODS=linear,cubic,pca,gaussian,st_gaussian,joint_gaussian,td_pca,style_gaussian,fill,map
KINDS_A="paper,gap0.25,gap0.5,gap1,gap2"
if [ "${REFRESH_MAP:-0}" = 1 ]; then METHODS=map; KINDS_A="gap0.25,gap0.5,gap1,gap2"; fi
run_part() {  # $1: part name, $2: the kinds it runs
    OMP_NUM_THREADS=1 $PY experiments/gap_table.py --data "$DATA" --split test --every 3 --seed 2 \
        --checkpoint mg=mg-bandai2 --map-set mg=workers=1 --methods "$METHODS" --kinds "$2" \
        --out "$OUT/test_$1.json" > "$OUT/test_$1.log" 2>&1
}
run_part a "$KINDS_A" &
run_part b "random:0.02:10" &
wait
if [ "${REFRESH_MAP:-0}" = 1 ]; then  # a cell keeps its first row: the new `map` rows win over the table's
    $PY experiments/gap_table.py --show "$OUT/test_a.json" "$OUT/test_b.json" "$TABLE" --merged "$OUT/merged.json" > /dev/null
    mv "$OUT/merged.json" "$TABLE"
else
    OMP_NUM_THREADS=2 $PY experiments/practice_fills_table.py --data "$DATA" --split test --every 3 --seed 2 \
        --methods quintic,pattern,rigid --out "$OUT/practice.json" > "$OUT/practice.log" 2>&1
    $PY experiments/gap_table.py --show "$OUT/test_a.json" "$OUT/test_b.json" --merged "$TABLE" > /dev/null
    cp "$OUT/practice.json" docs/results/practice_fills_shipped_test.json
fi
$PY experiments/gap_table.py --show docs/results/gap_table_shipped_test.json docs/results/practice_fills_shipped_test.json \
    --section "Gap filling with the shipped MG: every method x setting (test split, 58 windows, seed-2 masks)" \
    "docs/log/round-23.md, \"The test table\"" "experiments/shipped_gap_table.sh" \
    --out docs/results/gap_table_shipped.json
