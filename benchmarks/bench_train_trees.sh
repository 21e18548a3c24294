#!/usr/bin/env bash
# bench_train.py in two source trees, alternated (A B A B), one thread, cpu preset, bf16:
# a before/after speed ratio measured in one session.  Last lines: one JSON per run.
#   benchmarks/bench_train_trees.sh BEFORE_SRC [AFTER_SRC] [REPS]
#   e.g. git worktree add /work/wt_before b095971 && benchmarks/bench_train_trees.sh /work/wt_before/src
set -euo pipefail
before=$1; after=${2:-$(pwd)/src}; reps=${3:-2}
for rep in $(seq "$reps"); do
  for tree in before after; do
    src=$after; [[ $tree == before ]] && src=$before
    for model in stmg mg; do
      r=$(OMP_NUM_THREADS=1 PYTHONPATH=$src .venv/bin/python benchmarks/bench_train.py --preset cpu --model $model --steps 8 --bf16 --threads 1 | tail -n 1)
      echo "{\"tree\": \"$tree\", \"rep\": $rep, \"r\": $r}"
    done
  done
done
