#!/usr/bin/env python3
"""`--tol` against a grid of (h, eps): achieved error, and total time against the cheapest
grid entry that meets the tolerance, measured in one session.

    python3 benches/tol_study.py [--kpde target/release/kpde] [--out /tmp/tol_study] CASE ...

A CASE is FILE:TOLS:H_RANGE:EPS_RANGE, e.g.
    problems/burgers.kpde:1e-3,1e-5:7-13:3-8
runs `kpde run FILE --tol T` for every T, and `kpde run FILE --h 2^-a --eps 2^-b` for every
a in 7..13 and b in 3..8 with eps/h >= 2 (the grid; --no-estimate, its time is the time
loop's `wall_seconds`). For `--tol` the time is `total_seconds`: pilots, the run and its
error estimate. Every run uses the file's own time-step rule and two threads. Results go to
OUT/results.json; the Markdown table goes to stdout. Each run is repeated in the same order
once the whole study has finished only if --repeat is given.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path


def run(kpde, args):
    p = subprocess.run([kpde, "run", *args, "--json", "--quiet", "--threads", "2"], capture_output=True, text=True)
    if p.returncode != 0:
        return {"exit": p.returncode, "stderr": p.stderr.strip()}
    return json.loads(p.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kpde", default="target/release/kpde")
    ap.add_argument("--out", default="/tmp/tol_study")
    ap.add_argument("cases", nargs="+")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for case in a.cases:
        file, tols, hr, er = case.split(":")
        tols = [float(t) for t in tols.split(",")]
        h0, h1 = (int(x) for x in hr.split("-"))
        e0, e1 = (int(x) for x in er.split("-"))
        grid = []
        for nh in range(h0, h1 + 1):
            for ne in range(e0, e1 + 1):
                if nh - ne < 1:
                    continue
                s = run(a.kpde, [file, "--h", f"2^-{nh}", "--eps", f"2^-{ne}", "--no-estimate", "--out", str(out / "grid")])
                entry = {"nu_h": -nh, "nu_eps": -ne}
                if "exit" in s:
                    entry.update(s)
                else:
                    entry.update(error=s.get("linf_error_final"), wall=s["wall_seconds"])
                grid.append(entry)
                print(f"# {file} h=2^-{nh} eps=2^-{ne}: {entry}", file=sys.stderr, flush=True)
        for tol in tols:
            s = run(a.kpde, [file, "--tol", f"{tol:e}", "--out", str(out / "tol")])
            row = {"file": file, "tol": tol}
            if "exit" in s:
                row.update(s)
            else:
                p = s["tolerance"]
                e = s["error_estimate"] or {}
                row.update(
                    achieved=s.get("linf_error_final"),
                    estimate=e.get("value"),
                    vouched=e.get("vouched"),
                    h=s["h"],
                    eps=s["eps"],
                    pilots=len(p["pilots"]),
                    pilot_seconds=p["pilot_seconds"],
                    loop=s["wall_seconds"],
                    total=s["total_seconds"],
                )
            meets = [g for g in grid if g.get("error") is not None and g["error"] <= tol]
            if meets:
                c = min(meets, key=lambda g: g["wall"])
                row["cheapest"] = c
            row["grid"] = grid
            results.append(row)
            print(f"# {file} --tol {tol:e}: { {k: v for k, v in row.items() if k != 'grid'} }", file=sys.stderr, flush=True)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    print("| file | tol | achieved | ≤ 3·tol | estimate (vouched) | h, ε chosen | pilots (s) | total s | cheapest grid entry meeting tol | its wall s | total / cheapest |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        if "exit" in r:
            print(f"| {r['file']} | {r['tol']:.0e} | refused (exit {r['exit']}): {r['stderr'][:160]} | | | | | | | | |")
            continue
        c = r.get("cheapest")
        ctext = f"2^{c['nu_h']}, 2^{c['nu_eps']}: {c['error']:.2e}" if c else "none on the grid"
        cw = f"{c['wall']:.3f}" if c else ""
        ratio = f"{r['total'] / c['wall']:.2f}" if c else ""
        ach = r["achieved"]
        est = f"{r['estimate']:.2e} ({'yes' if r['vouched'] else 'no'})" if r["estimate"] else "none"
        print(
            f"| {Path(r['file']).name} | {r['tol']:.0e} | {ach:.2e} | {'yes' if ach <= 3 * r['tol'] else 'NO'} | {est} | "
            f"{r['h']:.3e}, {r['eps']:.3e} | {r['pilots']} ({r['pilot_seconds']:.3f}) | {r['total']:.3f} | {ctext} | {cw} | {ratio} |"
        )


if __name__ == "__main__":
    main()
