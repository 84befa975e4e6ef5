#!/usr/bin/env python3
"""`--tol`'s total time against one grid entry, in alternating rounds (the machines are
shared: only ratios measured side by side count).

    python3 benches/tol_abba.py ROUNDS FILE TOL "GRID ARGS" NAME=BINARY [NAME=BINARY ...]

Each round runs, in turn, `BINARY run FILE --tol TOL` for every binary (its summary's
`total_seconds`: pilots, run and estimate) and the grid entry `FIRST_BINARY run FILE GRID
ARGS --no-estimate` (its `wall_seconds`, the time loop, as benches/tol_study.py counts it),
all with `--json --quiet --threads 2`. Prints medians and, per binary, the median of the
per-round ratios total / grid entry. Example (issue 20's last exception):

    python3 benches/tol_abba.py 7 problems/eikonal_regularised_2d.kpde 1e-3 \
        "--h 2^-6 --eps 2^-3" new=target/release/kpde old=/tmp/kpde-old
"""
import json
import shlex
import statistics
import subprocess
import sys
import tempfile
import time


def run(cmd, key):
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        p = subprocess.run(cmd + ["--json", "--quiet", "--threads", "2", "--out", out], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} exited {p.returncode}: {p.stderr.strip()}")
    s = json.loads(p.stdout)
    return s[key], time.perf_counter() - t0, s["linf_error_final"]


def main():
    if len(sys.argv) < 6:
        sys.exit(__doc__)
    rounds, file, tol, grid = int(sys.argv[1]), sys.argv[2], sys.argv[3], shlex.split(sys.argv[4])
    bins = [a.split("=", 1) for a in sys.argv[5:]]
    runs = {f"{n} --tol {tol}": ([b, "run", file, "--tol", tol], "total_seconds") for n, b in bins}
    runs["grid " + sys.argv[4]] = ([bins[0][1], "run", file, *grid, "--no-estimate"], "wall_seconds")
    got = {k: [] for k in runs}
    for _ in range(rounds):
        for k, (cmd, key) in runs.items():
            got[k].append(run(cmd, key))
    grid_key = list(runs)[-1]
    for k, v in got.items():
        seconds = [x[0] for x in v]
        print(
            f"{k}: median {statistics.median(seconds):.3f} s (process {statistics.median(x[1] for x in v):.3f} s), "
            f"linf_error_final {v[0][2]:.3e}; {[round(x, 3) for x in seconds]}"
        )
    for k in list(runs)[:-1]:
        r = [a[0] / b[0] for a, b in zip(got[k], got[grid_key])]
        print(f"{k}: total / grid entry, median of the per-round ratios {statistics.median(r):.2f} ({min(r):.2f}-{max(r):.2f})")


if __name__ == "__main__":
    main()
