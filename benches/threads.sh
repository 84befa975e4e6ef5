#!/usr/bin/env bash
# Two threads against one on the series-A entry h = 2^-14, eps = 2^-8 (issue 5 target):
# alternating runs of the same binary, medians of the solve's wall time.
#   bash benches/threads.sh [RUNS]
set -euo pipefail
runs=${1:-5}
cargo build --release --quiet
bin=target/release/kpde
args=(run problems/burgers.kpde --h 2^-14 --eps 2^-8 --dt "0.05*2^-8" --engine direct --json --out /tmp/kpde-threads)
declare -a one two
for ((i = 0; i < runs; i++)); do
  for t in 1 2; do
    w=$("$bin" "${args[@]}" --threads "$t" | python3 -c 'import json,sys; print(json.load(sys.stdin)["wall_seconds"])')
    echo "run $i threads $t solve wall $w s"
    if [ "$t" = 1 ]; then one+=("$w"); else two+=("$w"); fi
  done
done
python3 - "${one[*]}" "${two[*]}" <<'PY'
import statistics, sys
one = [float(v) for v in sys.argv[1].split()]
two = [float(v) for v in sys.argv[2].split()]
m1, m2 = statistics.median(one), statistics.median(two)
print(f"median 1 thread {m1:.2f} s, 2 threads {m2:.2f} s, speed-up {m1/m2:.2f}x "
      f"(per-pair ratios {min(a/b for a,b in zip(one,two)):.2f}-{max(a/b for a,b in zip(one,two)):.2f})")
PY
