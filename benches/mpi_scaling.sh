#!/usr/bin/env bash
# Strong and weak scaling of distributed runs with 1 and 2 ranks (issue 9), P5 (3-D
# transport) at the file's h = 2^-5, eps = 2^-2 (m = 8, 77^3 points), one thread per rank.
# Needs OpenMPI; builds with --features mpi.  bash benches/mpi_scaling.sh [RUNS]
# Strong: the same grid on 1 and 2 ranks. Weak: 2 ranks on a box twice as long in x (2x the
# points, the ball's path unchanged) against 1 rank on the original box.
set -euo pipefail
runs=${1:-3}
cargo build --release --quiet --features mpi
bin=target/release/kpde
mpi=(mpirun --allow-run-as-root --oversubscribe --bind-to none)
common=(run problems/transport_3d.kpde --threads 1 --json)
wall() { python3 -c 'import json,sys; d=json.load(sys.stdin); print(d["wall_seconds"], d["points"], d.get("engine"), d["linf_error"])'; }
for ((i = 0; i < runs; i++)); do
  echo "single   $("$bin" "${common[@]}" --out /tmp/kpde-scal-s | wall)"
  echo "np1      $("${mpi[@]}" -np 1 "$bin" "${common[@]}" --out /tmp/kpde-scal-1 | wall)"
  echo "np2      $("${mpi[@]}" -np 2 "$bin" "${common[@]}" --out /tmp/kpde-scal-2 | wall)"
  echo "weak-np2 $("${mpi[@]}" -np 2 "$bin" "${common[@]}" --set 'domain.upper=[3.625, 1.2, 1.2]' --out /tmp/kpde-scal-w | wall)"
done | tee /tmp/kpde-scaling.txt
python3 - <<'PY'
import statistics
rows = {}
for line in open("/tmp/kpde-scaling.txt"):
    k, w, n, e, err = line.split()
    rows.setdefault(k, []).append(float(w)); rows[k + "_n"] = int(n)
m = {k: statistics.median(v) for k, v in rows.items() if not k.endswith("_n")}
for k in ["single", "np1", "np2", "weak-np2"]:
    print(f"{k:9s} median solve wall {m[k]:.3f} s over {rows[k+'_n']} points")
print(f"strong: speed-up 1 -> 2 ranks {m['np1']/m['np2']:.2f}x (efficiency {m['np1']/m['np2']/2:.2f})")
print(f"weak:   2 ranks with {rows['weak-np2_n']/rows['np1_n']:.2f}x the points: efficiency "
      f"{m['np1']/m['weak-np2'] * rows['weak-np2_n']/rows['np1_n']/2:.2f} (time ratio {m['weak-np2']/m['np1']:.2f})")
PY
