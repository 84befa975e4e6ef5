#!/usr/bin/env python3
"""Estimate of the full reproduction of Tables 3 and 4 for the 50 entries with h < 2^-14
(issue 5 target: all 92 in <= 20 minutes). Each entry is run twice, for its first 10 and
its first 40 steps at the paper's step dt = 0.05 eps (what `kpde sweep --paper-table` runs;
error tracking on); the cost of a step is the
difference of the two wall times over 30 steps (so start-up costs -- FFT plans, the first
stability estimate, allocation -- do not count per step), and the full run is the 10-step
time plus that cost for the remaining steps (step counts from `kpde check`). The 42
entries with h >= 2^-14 are run in full by
`cargo test --release --test paper_tables -- --ignored` (285 s, BENCHMARKS.md).
Run from the repository root after `cargo build --release`:
    python3 benches/reproduction_estimate.py [extra kpde run arguments, e.g. --no-fold]
"""
import csv
import json
import re
import subprocess
import sys

KPDE = "target/release/kpde"
FIRST, SECOND = 10, 40
EXTRA = sys.argv[1:]

rows = list(csv.DictReader(open("data/paper-tables.csv")))
total = 0.0
count = 0
for r in rows:
    series, nh, ne = r["series"], int(r["nu_h"]), int(r["nu_eps"])
    if nh >= -14:
        continue
    path = "problems/burgers.kpde" if series == "A" else "problems/burgers_b.kpde"
    # The paper's dt = 0.05 eps, as `kpde sweep --paper-table` runs the tables.
    args = [path, "--h", f"2^{nh}", "--eps", f"2^{ne}", "--dt", f"0.05*2^{ne}"]
    check = subprocess.run([KPDE, "check", *args], capture_output=True, text=True, check=True).stdout
    steps = int(re.search(r"(\d+) steps of", check).group(1))
    t_end = float(re.search(r"t_end\s*=\s*([0-9.]+)", open(path).read()).group(1))
    def sample(k):
        run = subprocess.run(
            [KPDE, "run", *args, *EXTRA, "--json", "--quiet", "--t-end", str(t_end * (k + 0.5) / steps)],
            capture_output=True, text=True, check=True,
        )
        return json.loads(run.stdout)
    a, b = sample(FIRST), sample(SECOND)
    per_step = max(b["wall_seconds"] - a["wall_seconds"], 0.0) / (b["steps"] - a["steps"])
    estimate = a["wall_seconds"] + per_step * (steps - a["steps"])
    total += estimate
    count += 1
    print(
        f"{series} h=2^{nh} eps=2^{ne}: {steps} steps, {b['points']} points, engine {b['engine']}, "
        f"{a['steps']} steps in {a['wall_seconds']:.2f} s, {b['steps']} in {b['wall_seconds']:.2f} s "
        f"-> {per_step * 1e3:.1f} ms/step, full run ~{estimate:.0f} s",
        flush=True,
    )
print(f"estimated total for the {count} entries with h < 2^-14: {total:.0f} s = {total / 3600:.2f} h")
