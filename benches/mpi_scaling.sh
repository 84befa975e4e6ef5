#!/usr/bin/env bash
# Strong and weak scaling of distributed runs with 1 and 2 ranks (issue 9), P5 (3-D
# transport) at the file's h = 2^-5, eps = 2^-2 (m = 8, 77^3 points), one thread per rank.
# Needs OpenMPI; builds with --features mpi.  bash benches/mpi_scaling.sh [RUNS]
# Strong: the same grid on 1 and 2 ranks. Weak: 2 ranks on a box twice as long in x (2x the
# points, the ball's path unchanged) against 1 rank on the original box.
# FFT engine (kpde's automatic choice here; each rank transforms its whole extended box) and
# direct engine (only owned points computed, the interior while the halo travels; and with
# --no-overlap: the whole extended box after the exchange).
set -euo pipefail
runs=${1:-3}
cargo build --release --quiet --features mpi
bin=target/release/kpde
mpi=(mpirun --allow-run-as-root --oversubscribe --bind-to none)
common=(run problems/transport_3d.kpde --threads 1 --json)
weak=(--set 'domain.upper=[3.625, 1.2, 1.2]')
wall() {
  python3 -c 'import json,sys; d=json.load(sys.stdin); print(d["wall_seconds"], d["points"], d.get("engine"), d["linf_error"], d.get("exchange_seconds", 0), d.get("exchange_exposed_seconds", 0))'
}
for ((i = 0; i < runs; i++)); do
  echo "fft-single   $("$bin" "${common[@]}" | wall)"
  echo "fft-np1      $("${mpi[@]}" -np 1 "$bin" "${common[@]}" | wall)"
  echo "fft-np2      $("${mpi[@]}" -np 2 "$bin" "${common[@]}" | wall)"
  echo "fft-weak-np2 $("${mpi[@]}" -np 2 "$bin" "${common[@]}" "${weak[@]}" | wall)"
  echo "dir-single   $("$bin" "${common[@]}" --engine direct | wall)"
  echo "dir-np1      $("${mpi[@]}" -np 1 "$bin" "${common[@]}" --engine direct | wall)"
  echo "dir-np2      $("${mpi[@]}" -np 2 "$bin" "${common[@]}" --engine direct | wall)"
  echo "dir-np2-noov $("${mpi[@]}" -np 2 "$bin" "${common[@]}" --engine direct --no-overlap | wall)"
  echo "dir-weak-np2 $("${mpi[@]}" -np 2 "$bin" "${common[@]}" --engine direct "${weak[@]}" | wall)"
done | tee /tmp/kpde-scaling.txt
python3 - <<'PY'
import statistics
rows, pts, ex = {}, {}, {}
for line in open("/tmp/kpde-scaling.txt"):
    k, w, n, e, err, fl, xp = line.split()
    rows.setdefault(k, []).append(float(w)); pts[k] = int(n)
    ex.setdefault(k, []).append((float(fl), float(xp)))
m = {k: statistics.median(v) for k, v in rows.items()}
for k in rows:
    fl = statistics.median(x[0] for x in ex[k]); xp = statistics.median(x[1] for x in ex[k])
    print(f"{k:13s} median solve wall {m[k]:7.3f} s over {pts[k]} points; exchange in flight {fl:.4f} s, exposed {xp:.4f} s")
for e in ["fft", "dir"]:
    s1, s2, w2 = m[e + "-np1"], m[e + "-np2"], m[e + "-weak-np2"]
    r = pts[e + "-weak-np2"] / pts[e + "-np1"]
    print(f"{e}: strong: speed-up 1 -> 2 ranks {s1/s2:.2f}x (efficiency {s1/s2/2:.2f}); "
          f"weak: 2 ranks with {r:.2f}x the points: efficiency {s1/w2*r/2:.2f} (time ratio {w2/s1:.2f})")
print(f"dir: owned points only + overlap vs whole extended box after the exchange: {m['dir-np2-noov']/m['dir-np2']:.2f}x")
PY
