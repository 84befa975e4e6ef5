#!/usr/bin/env python3
"""Estimate of the full reproduction of Tables 3 and 4 for the 50 entries with h < 2^-14
(issue 5 target: all 92 in <= 20 minutes). Each entry is run for its first 20 steps (the
file's cfl step, error tracking on) and its wall time scaled to the entry's step count
from `kpde check`; the 42 entries with h >= 2^-14 are run in full by
`cargo test --release --test paper_tables -- --ignored` (285 s, BENCHMARKS.md).
Start-up costs (FFT plans, the first stability estimate) are included in the 20 steps, so
the scaled figures are slightly high.  Run from the repository root after
`cargo build --release`:  python3 benches/reproduction_estimate.py
"""
import csv
import json
import re
import subprocess

KPDE = "target/release/kpde"
SAMPLE_STEPS = 20

rows = list(csv.DictReader(open("data/paper-tables.csv")))
total = 0.0
count = 0
for r in rows:
    series, nh, ne = r["series"], int(r["nu_h"]), int(r["nu_eps"])
    if nh >= -14:
        continue
    path = "problems/burgers.kpde" if series == "A" else "problems/burgers_b.kpde"
    args = [path, "--h", f"2^{nh}", "--eps", f"2^{ne}"]
    check = subprocess.run([KPDE, "check", *args], capture_output=True, text=True, check=True).stdout
    steps = int(re.search(r"(\d+) steps of", check).group(1))
    t_end = float(re.search(r"t_end\s*=\s*([0-9.]+)", open(path).read()).group(1))
    run = subprocess.run(
        [KPDE, "run", *args, "--json", "--quiet", "--t-end", str(t_end * SAMPLE_STEPS / steps)],
        capture_output=True, text=True, check=True,
    )
    j = json.loads(run.stdout)
    estimate = j["wall_seconds"] / j["steps"] * steps
    total += estimate
    count += 1
    print(
        f"{series} h=2^{nh} eps=2^{ne}: {steps} steps, {j['points']} points, engine {j['engine']}, "
        f"{j['steps']} steps in {j['wall_seconds']:.2f} s -> full run ~{estimate:.0f} s",
        flush=True,
    )
print(f"estimated total for the {count} entries with h < 2^-14: {total:.0f} s = {total / 3600:.2f} h")
