#!/usr/bin/env python3
"""For each problem file: the cheapest (h, eps) of the plain kernel and of reproducing kernels
that reach the file's own error at its defaults (its linf_error, the paper's error: the
maximum over the steps of |rho - [rho]| against the file's exact solution).

  cargo build --release && python3 benches/kernel_choice.py [FILE ...] [--markdown out.md]

Each file is run as it is (its [output] section left out, so that no snapshots are timed), then
  plain:        eps = eps0 * 2^(j/2), j = -2 … 2, at eps/h = 8, 16, 32 in 1-D, 8 and 16 in 2-D,
                8 in 3-D (h = eps / ratio)
  reproducing:  (P, eps/h) = (4, 3), (6, 4), (8, 5) in 1-D; (4, 3), (6, 3.2), (8, 4.5) in 2-D;
                (4, 3), (5, 3) in 3-D, with h refined by factors of sqrt 2 from 32 h0 (or the
                grid of 16 points on the shortest side) until two successive levels reach the
                error; the coarser counts (on a periodic axis h = L/N for the nearest whole N)
and the fastest run whose linf_error is at most the defaults' is reported, with its wall time
(the summary's wall_seconds: the time loop, two threads). A run that warns (a guard fired) is
listed with its warning count; runs that fail or take over 120 s are skipped.
"""

import json
import math
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KPDE = os.path.join(ROOT, "target", "release", "kpde")


def strip_output(text):
    """The file without its [output] table."""
    out, skip = [], False
    for line in text.splitlines():
        if re.match(r"^\s*\[", line):
            skip = line.strip().startswith("[output]")
        if not skip:
            out.append(line)
    return "\n".join(out) + "\n"


def run(path, h, eps, p=0, extra=()):
    cmd = [KPDE, "run", path, "--h", repr(h), "--eps", repr(eps), "--json", "--quiet", "--no-estimate",
           "--set", f"kernel.reproduce={p}", *extra]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return None
    if r.returncode != 0:
        return None
    s = json.loads(r.stdout)
    return dict(h=h, eps=eps, p=p, error=s.get("linf_error"), seconds=s["wall_seconds"], taps=s["taps"],
                points=s["points"], warnings=len(s.get("warnings", [])))


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    md = None
    if "--markdown" in sys.argv:
        md = sys.argv[sys.argv.index("--markdown") + 1]
        args = [a for a in args if a != md]
    files = args or sorted(os.path.join("problems", f) for f in os.listdir(os.path.join(ROOT, "problems")))
    work = tempfile.mkdtemp(prefix="kpde-choice-")
    rows = []
    for f in files:
        text = open(os.path.join(ROOT, f)).read()
        path = os.path.join(work, os.path.basename(f))
        with open(path, "w") as fh:
            fh.write(strip_output(text))
        dim = int(re.search(r"^dim\s*=\s*(\d+)", text, re.M).group(1))
        periodic = re.search(r'^boundary\s*=\s*"periodic"', text, re.M) is not None
        lengths = None
        if periodic:
            lo = json.loads(re.search(r"^lower\s*=\s*(\[.*?\])", text, re.M).group(1))
            up = json.loads(re.search(r"^upper\s*=\s*(\[.*?\])", text, re.M).group(1))
            lengths = [u - l for l, u in zip(lo, up)]
        # The file's defaults: h and eps as the file gives them.
        r = subprocess.run([KPDE, "run", path, "--json", "--quiet", "--no-estimate"], capture_output=True, text=True)
        if r.returncode != 0 or "linf_error" not in json.loads(r.stdout):
            print(f"{f}: skipped (no error at its defaults)", file=sys.stderr)
            continue
        s = json.loads(r.stdout)
        h0, e0, target = s["h"], s["eps"], s["linf_error"]
        base = dict(h=h0, eps=e0, p=0, error=target, seconds=s["wall_seconds"], taps=s["taps"],
                    points=s["points"], warnings=len(s.get("warnings", [])))
        print(f"{f}: defaults h = {h0:g}, eps = {e0:g}: linf_error {target:.3e} in {base['seconds']:.3f} s",
              file=sys.stderr, flush=True)

        def snap(h):
            if not periodic:
                return h
            n = max(8, round(lengths[0] / h))
            return lengths[0] / n

        plain = [base]
        # eps/h = 32 in 2-D and 16 in 3-D need 3000–17000 taps: minutes a run, never the cheapest.
        for ratio in {1: (8, 16, 32), 2: (8, 16), 3: (8,)}[dim]:
            for j in range(-2, 3):
                eps = e0 * 2 ** (j / 2)
                h = snap(eps / ratio)
                if abs(h - h0) < 1e-12 * h0 and abs(eps - e0) < 1e-12 * e0:
                    continue
                res = run(path, h, eps)
                if res:
                    plain.append(res)
        configs = {1: [(4, 3), (6, 4), (8, 5)], 2: [(4, 3), (6, 3.2), (8, 4.5)], 3: [(4, 3), (5, 3)]}[dim]
        lo = json.loads(re.search(r"^lower\s*=\s*(\[.*?\])", text, re.M).group(1))
        up = json.loads(re.search(r"^upper\s*=\s*(\[.*?\])", text, re.M).group(1))
        width = min(u - l for l, u in zip(lo, up))
        repro = []
        for p, ratio in configs:
            # From the coarsest grid with 16 points on the shortest side, finer by sqrt 2; a
            # level counts only if the next finer one reaches the error too (it converges:
            # on a solution with kinks the error of a reproducing stencil can grow instead).
            prev = None
            for k in range(10, -9, -1):
                h = snap(h0 * 2 ** (k / 2))
                if h > width / 16:
                    continue
                res = run(path, h, ratio * h, p)
                if res is None:
                    continue
                print(f"  P = {p}, eps/h = {ratio}, h = {h:.4g}: {res['error']:.3e} in {res['seconds']:.3f} s",
                      file=sys.stderr, flush=True)
                if prev is not None and prev["error"] <= target and res["error"] <= target:
                    repro.append(prev)
                    break
                prev = res

        def cheapest(cands):
            ok = [c for c in cands if c["error"] is not None and c["error"] <= target]
            return min(ok, key=lambda c: c["seconds"]) if ok else None

        bp, br = cheapest(plain), cheapest(repro)
        rows.append((f, base, bp, br))
        print(f"  plain: {bp}\n  reproducing: {br}", file=sys.stderr, flush=True)

    def fmt(c):
        if c is None:
            return "not reached", "-"
        kind = "plain" if c["p"] == 0 else f"P = {c['p']}"
        w = f", {c['warnings']} warning(s)" if c["warnings"] else ""
        return (f"{kind}, h = {c['h']:.4g}, eps = {c['eps']:.4g} (eps/h = {c['eps'] / c['h']:.3g}, {c['taps']} taps): "
                f"{c['error']:.2e}{w}"), f"{c['seconds']:.3f}"

    lines = ["| file | defaults: linf_error, wall (s) | cheapest plain | wall (s) | cheapest reproducing | wall (s) | plain / reproducing |",
             "|---|---|---|---|---|---|---|"]
    for f, base, bp, br in rows:
        a, ta = fmt(bp)
        b, tb = fmt(br)
        ratio = f"{bp['seconds'] / br['seconds']:.1f}" if bp and br else "-"
        lines.append(f"| {os.path.basename(f)} | {base['error']:.2e}, {base['seconds']:.3f} | {a} | {ta} | {b} | {tb} | {ratio} |")
    out = "\n".join(lines)
    print(out)
    if md:
        with open(md, "w") as fh:
            fh.write(out + "\n")


if __name__ == "__main__":
    main()
