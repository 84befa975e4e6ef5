"""Alternating whole-process timings of kpde binaries (or settings) on one command.

    python3 benches/abba.py REPS "LABEL|BINARY|EXTRA ARGS" ... -- RUN ARGS

Each rep runs every spec once, in order on even reps and reversed on odd ones (A B, B A, …),
as `BINARY run RUN ARGS EXTRA ARGS --json --quiet --out /tmp/abba-out`, and records the
process wall time and the time loop's `wall_seconds` (and `total_seconds` where the summary
has it: a `--tol` run's pilots, run and estimate). Prints per spec the medians, the ratio of
the first spec's median to this one's (> 1: this one is faster), linf_error (the maximum
over the time grid) and linf_error_final (at t_end).

A baseline binary, e.g. the 387b780 release the speed issues compare with:
    git worktree add /tmp/base 387b780 && (cd /tmp/base && cargo build --release)
    python3 benches/abba.py 8 "387b780|/tmp/base/target/release/kpde|" \\
        "main|target/release/kpde|" -- problems/burgers.kpde

`--tol`'s total time against a grid entry's time loop (issue 20's measure, as
benches/tol_study.py counts it):
    python3 benches/abba.py 7 "tol|target/release/kpde|--tol 1e-3" \
        "grid|target/release/kpde|--h 2^-6 --eps 2^-3 --no-estimate" \
        -- problems/eikonal_regularised_2d.kpde --threads 2
"""
import json
import statistics
import subprocess
import sys
import time

reps = int(sys.argv[1])
specs = []
i = 2
while sys.argv[i] != "--":
    label, binary, extra = sys.argv[i].split("|")
    specs.append((label, binary, extra.split()))
    i += 1
args = sys.argv[i + 1:]
loop = {s[0]: [] for s in specs}
proc = {s[0]: [] for s in specs}
total = {s[0]: [] for s in specs}
errs = {}
for r in range(reps):
    for label, binary, extra in specs if r % 2 == 0 else specs[::-1]:
        t0 = time.perf_counter()
        out = subprocess.run([binary, "run"] + args + extra + ["--json", "--quiet", "--out", "/tmp/abba-out"],
                             capture_output=True, text=True, check=True)
        proc[label].append(time.perf_counter() - t0)
        d = json.loads(out.stdout)
        loop[label].append(d["wall_seconds"])
        if "total_seconds" in d:
            total[label].append(d["total_seconds"])
        errs[label] = (d.get("linf_error"), d.get("linf_error_final"))
p0 = statistics.median(proc[specs[0][0]])
l0 = statistics.median(loop[specs[0][0]])
for label, _, _ in specs:
    p, l = statistics.median(proc[label]), statistics.median(loop[label])
    t = f", total median {statistics.median(total[label]):.3f} s" if total[label] else ""
    print(f"{label}: process median {p:.3f} s (first/this {p0 / p:.3f}), loop median {l:.3f} s ({l0 / l:.3f}){t}; "
          f"process runs {[round(x, 2) for x in proc[label]]}; linf_error {errs[label][0]!r}, "
          f"linf_error_final {errs[label][1]!r}")
