"""Issue 18's "nothing else slower" for the Criterion benches: this checkout's `rhs` bench
binary against a baseline checkout's, run alternately, medians compared.

    git worktree add -f /tmp/base 387b780 && (cd /tmp/base && cargo bench --bench rhs --no-run)
    cargo bench --bench rhs --no-run
    python3 benches/criterion_vs_base.py [ROUNDS] [BASELINE_CHECKOUT] [REGEX]

ROUNDS (default 2) rounds of: the baseline binary over every bench the two share, then this
checkout's (each from its own checkout, as the benches read problems/). Each run keeps
Criterion's results in its own directory (CRITERION_HOME=/tmp/criterion-vs-base/WHO-ROUND),
so the two binaries never compare against each other's saved estimates. Prints a Markdown
table: the median of every run and the speed-up, the mean of the baseline's medians over
the mean of this checkout's (> 1: faster here), with the range over pairs of runs.

A second table puts this checkout's forced-AVX2 direct engine (`direct-avx2`, on a CPU with
AVX-512) beside the baseline's `direct` entries: at 387b780 the direct engine had only its
AVX2 path, so this is the comparison an AVX2-only host would see.
"""
import glob
import json
import os
import statistics
import subprocess
import sys
import time

rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 2
base_dir = sys.argv[2] if len(sys.argv) > 2 else "/tmp/base"
regex = sys.argv[3] if len(sys.argv) > 3 else (
    r"^(engines/[123]d/(direct|direct-avx2|fft)/[0-9]+|rk4_step_series_a/(native|file)"
    r"|fold/(burgers_f|burgers_exact|smooth_f|rk4_step_h2-14)/(on|off))$"
)
here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
out_root = "/tmp/criterion-vs-base"


def bench_binary(checkout):
    """The newest `rhs` bench executable a `cargo bench --no-run` built in `checkout`."""
    found = [
        p for p in glob.glob(os.path.join(checkout, "target/release/deps/rhs-*"))
        if os.access(p, os.X_OK) and not p.endswith(".d")
    ]
    if not found:
        sys.exit(f"no rhs bench binary in {checkout}: run `cargo bench --bench rhs --no-run` there")
    return max(found, key=os.path.getmtime)


def medians(tag):
    """Criterion's median estimate (ns) of every bench of one run, by full id."""
    out = {}
    for f in glob.glob(f"{out_root}/{tag}/**/new/estimates.json", recursive=True):
        with open(os.path.join(os.path.dirname(f), "benchmark.json")) as b:
            name = json.load(b)["full_id"]
        with open(f) as e:
            out[name] = json.load(e)["median"]["point_estimate"]
    return out


who = [("base", base_dir, bench_binary(base_dir)), ("head", here, bench_binary(here))]
runs = {}
for r in range(1, rounds + 1):
    for name, checkout, binary in who:
        tag = f"{name}-{r}"
        subprocess.run(["rm", "-rf", f"{out_root}/{tag}"], check=True)
        print(f"{time.strftime('%H:%M:%S')} {tag}: {binary}", file=sys.stderr)
        env = dict(os.environ, CRITERION_HOME=f"{out_root}/{tag}")
        subprocess.run([binary, "--bench", regex, "--noplot"], cwd=checkout, env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        runs[tag] = medians(tag)


def fmt(ns):
    return f"{ns / 1e6:.3f} ms" if ns >= 1e5 else f"{ns / 1e3:.1f} µs"


def table(title, pairs):
    cols = " | ".join(f"{w} {r}" for r in range(1, rounds + 1) for w in ("base", "here"))
    print(f"\n{title}\n\n| bench | {cols} | speed-up (range over pairs) |")
    print("|---" * (2 + 2 * rounds) + "|")
    for shown, base_name, head_name in pairs:
        b = [runs[f"base-{r}"].get(base_name) for r in range(1, rounds + 1)]
        h = [runs[f"head-{r}"].get(head_name) for r in range(1, rounds + 1)]
        if None in b or None in h:
            continue
        cells = " | ".join(f"{fmt(x)} | {fmt(y)}" for x, y in zip(b, h))
        ratio = statistics.mean(b) / statistics.mean(h)
        lo, hi = min(x / y for x in b for y in h), max(x / y for x in b for y in h)
        print(f"| {shown} | {cells} | {ratio:.2f} ({lo:.2f}–{hi:.2f}) |")


shared = sorted(set(runs["base-1"]) & set(runs["head-1"]))
table("Every bench both binaries have:", [(n, n, n) for n in shared])
avx2 = [(n.replace("/direct/", "/direct-avx2/"), n, n.replace("/direct/", "/direct-avx2/"))
        for n in shared if "/direct/" in n]
table("The baseline's direct engine (AVX2 only) against this checkout's forced AVX2 path:", avx2)
