#!/usr/bin/env bash
# Per-block folding on and off (--no-fold): alternating runs of the same binary, medians
# of the solve's wall time, and the fraction of f's and the exact solution's instructions
# the folding skipped (from summary.json).
#   bash benches/fold.sh [RUNS] [kpde run arguments...]
# Default: the series-A entry h = 2^-16, eps = 2^-11 to t = 0.05 (1875 RK4 steps).
set -euo pipefail
runs=${1:-5}
shift || true
if [ $# -eq 0 ]; then
  set -- problems/burgers.kpde --h 2^-16 --eps 2^-11 --t-end 0.05
fi
cargo build --release --quiet
bin=target/release/kpde
declare -a on off
for ((i = 0; i < runs; i++)); do
  for f in on off; do
    flag=()
    [ "$f" = off ] && flag=(--no-fold)
    read -r w e skipped < <("$bin" run "$@" --json --quiet "${flag[@]}" | python3 -c '
import json, sys
j = json.load(sys.stdin)
s = j.get("fold_skipped") or {}
print(j["wall_seconds"], j.get("linf_error"), ",".join(f"{k}={v:.3f}" for k, v in s.items()) or "-")')
    echo "run $i fold $f: solve wall $w s, linf_error $e, skipped $skipped"
    if [ "$f" = on ]; then on+=("$w"); else off+=("$w"); fi
  done
done
python3 - "${on[*]}" "${off[*]}" <<'PY'
import statistics, sys
on = [float(v) for v in sys.argv[1].split()]
off = [float(v) for v in sys.argv[2].split()]
a, b = statistics.median(on), statistics.median(off)
r = [y / x for x, y in zip(on, off)]
print(f"median fold {a:.2f} s, --no-fold {b:.2f} s, speed-up {b/a:.2f}x (per-pair ratios {min(r):.2f}-{max(r):.2f})")
PY
