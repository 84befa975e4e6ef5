#!/usr/bin/env python3
"""kpde against a published WENO5 code on the smooth Hamilton-Jacobi tests of the WENO
literature (Osher & Shu 1991; Jiang & Peng 2000), before the gradient kinks:

  1-D convex     phi_t + (phi_x + 1)^2 / 2 = 0,          phi0 = -cos(pi x),         [-1, 1)
  1-D nonconvex  phi_t - cos(phi_x + 1) = 0,              phi0 = -cos(pi x),         [-1, 1)
  2-D convex     phi_t + (phi_x + phi_y + 1)^2 / 2 = 0,  phi0 = -cos(pi (x + y)/2), [-2, 2)^2
  2-D nonconvex  phi_t - cos(phi_x + phi_y + 1) = 0,      phi0 = -cos(pi (x + y)/2), [-2, 2)^2

all periodic, to T = 0.5/pi^2. The peer is hj_reachability (JAX; WENO5 with global
Lax-Friedrichs and TVD-RK3 at its default CFL 0.75, float64), pinned below and installed
into a venv of its own (target/peer-venv, or $KPDE_PEER_VENV) on first use. The truth for both codes is the
method of characteristics, solved here by Newton's method to rounding: never kpde itself.

kpde runs are the release binary (`cargo build --release` first) on generated problem
files, with the plain order-4 kernel and with reproducing kernels (several P and eps/h).
Its error is max |[rho] - exact| at T over the grid points, from the final snapshot's
CSV; hj_reachability's is max |phi - exact| at its grid points. Times:

  kpde solve    the summary's wall_seconds: the time loop (two threads)
  kpde process  the whole `kpde run` process: start, parse, compile f, solve, write output
  peer warm     the second call of hj.solve at that size (JIT compilation excluded),
                after block_until_ready

For each case the script prints the work-precision table of both, then, for each error in
1e-4 ... 1e-7, the time each needs to reach it (log-log interpolation along each
configuration's refinement, the cheapest configuration; kpde's best of plain and
reproducing) and the ratios kpde/peer. Usage:

  cargo build --release && python3 benches/peer_hj.py [--quick] [--cases 2d-convex,...]

--quick runs fewer levels (a smoke test of the script, not a measurement).
"""

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

PINS = ["hj-reachability==0.7.0", "jax==0.10.2", "jaxlib==0.10.2", "numpy==2.4.6"]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.environ.get("KPDE_PEER_VENV", os.path.join(ROOT, "target", "peer-venv"))
T_END = 0.5 / math.pi**2
TARGETS = [1e-4, 1e-5, 1e-6, 1e-7]


def ensure_venv():
    """Re-run this script under the venv that has the pinned peer, creating it if needed."""
    py = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.prefix) == os.path.abspath(VENV):
        return
    if not os.path.exists(py):
        print(f"peer_hj: creating {VENV} with {' '.join(PINS)}", file=sys.stderr)
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "-q", *PINS])
    os.execv(py, [py, *sys.argv])


# ---------------------------------------------------------------------------------------
# The cases: Hamiltonian, its derivative, data, exact solution by characteristics.


def make_cases(np):
    def convex(p):
        return 0.5 * (p + 1.0) ** 2, (p + 1.0)

    def nonconvex(p):
        return -np.cos(p + 1.0), np.sin(p + 1.0)

    cases = {}
    for name, g, f1, f2 in [
        ("convex", convex, "0.5*(rho_x + 1)^2", "0.5*(rho_x + rho_y + 1)^2"),
        ("nonconvex", nonconvex, "-cos(rho_x + 1)", "-cos(rho_x + rho_y + 1)"),
    ]:
        cases["1d-" + name] = dict(dim=1, lower=-1.0, upper=1.0, g=g, f=f1, c=math.pi, coarse=1)
        cases["2d-" + name] = dict(dim=2, lower=-2.0, upper=2.0, g=g, f=f2, c=math.pi / 2, coarse=2)
    return cases


def exact(np, case, t, xi):
    """phi(t, .) at xi (x in 1-D, x + y in 2-D). With psi0(s) = -cos(c s) and q = psi0'(s0),
    a characteristic runs s = s0 + G'(q) t with G(q) = H(q) in 1-D and H(q, q) in 2-D, so
    G'(q) = dim * H1'(dim * q) for H depending on the sum of the gradient's components, and
    psi(t, s) = psi0(s0) + t (q G'(q) - G(q)). Newton on s0, from s0 = s."""
    c, dim, g = case["c"], case["dim"], case["g"]

    def G(q):
        v, d = g(dim * q)
        return v, dim * d

    s0 = xi.copy()
    for _ in range(60):
        q = c * np.sin(c * s0)
        dq = c * c * np.cos(c * s0)
        _, gp = G(q)
        # d G'(q)/dq by a central difference of the analytic G' (only Newton's speed depends on it).
        e = 1e-7
        gpp = (G(q + e)[1] - G(q - e)[1]) / (2 * e)
        F = s0 + gp * t - xi
        step = F / (1.0 + gpp * dq * t)
        s0 = s0 - step
        if np.max(np.abs(step)) < 1e-15:
            break
    q = c * np.sin(c * s0)
    gv, gp = G(q)
    return -np.cos(c * s0) + t * (q * gp - gv)


# ---------------------------------------------------------------------------------------
# The peer.


def peer_runs(np, case, sizes, repeats):
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import hj_reachability as hj

    dim = case["dim"]

    class Sum(hj.dynamics.Dynamics):
        """H(grad) = g(sum of the components); its partials are all g'(sum)."""

        def __init__(self):
            pass

        def __call__(self, state, control, disturbance, time):
            raise NotImplementedError

        def optimal_control_and_disturbance(self, state, time, grad_value):
            return None, None

        def hamiltonian(self, state, time, value, grad_value):
            s = jnp.sum(grad_value)
            if case["f"].startswith("0.5"):
                return 0.5 * (s + 1.0) ** 2
            return -jnp.cos(s + 1.0)

        def partial_max_magnitudes(self, state, time, value, grad_value_box):
            lo, hi = jnp.sum(grad_value_box.lo), jnp.sum(grad_value_box.hi)
            if case["f"].startswith("0.5"):
                m = jnp.maximum(jnp.abs(lo + 1.0), jnp.abs(hi + 1.0))
            else:
                m = jnp.ones_like(lo)
            return m * jnp.ones(dim)

    dyn = Sum()
    settings = hj.SolverSettings.with_accuracy("very_high")
    out = []
    for n in sizes:
        lo, hi = case["lower"], case["upper"]
        grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
            hj.sets.Box(np.full(dim, lo), np.full(dim, hi)), (n,) * dim, periodic_dims=tuple(range(dim))
        )
        xs = np.asarray(grid.coordinate_vectors[0])
        if dim == 1:
            xi = xs
        else:
            xi = xs[:, None] + np.asarray(grid.coordinate_vectors[1])[None, :]
        v0 = jnp.asarray(-np.cos(case["c"] * xi))
        times = jnp.array([0.0, T_END])
        hj.solve(settings, dyn, grid, times, v0, progress_bar=False).block_until_ready()  # compile
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            v = hj.solve(settings, dyn, grid, times, v0, progress_bar=False).block_until_ready()
            best = min(best, time.perf_counter() - t0)
        err = float(np.max(np.abs(np.asarray(v[-1]) - exact(np, case, T_END, xi))))
        out.append(dict(n=n, error=err, solve=best))
        print(f"  WENO5   N = {n:5d}: error {err:.3e}, warm solve {best:.4f} s", file=sys.stderr, flush=True)
    return out


# ---------------------------------------------------------------------------------------
# kpde.

KPDE_FILE = """title = "{title}"
dim = {dim}
[pde]
f = "{f}"
initial = "{initial}"
[domain]
lower = {lower}
upper = {upper}
boundary = "periodic"
t_end = {t_end!r}
[kernel]
k = 2
order = 4
reproduce = {p}
[discretisation]
h = {h!r}
eps = {eps!r}
[time]
cfl = {cfl}
"""

OUTPUT = """[output]
dir = "{out}"
every = {t_end!r}
"""


def kpde_run(np, kpde, case, name, p, ratio, n, cfl, work, repeats):
    """Time `repeats` runs without output (the best of them), then one more with the final
    snapshot for the error (the same solve: the results do not depend on the output)."""
    dim = case["dim"]
    length = case["upper"] - case["lower"]
    h = length / n
    out = os.path.join(work, f"{name}-P{p}-r{ratio}-n{n}-c{cfl}")
    text = KPDE_FILE.format(
        title=name,
        dim=dim,
        f=case["f"],
        initial="-cos(pi*x)" if dim == 1 else "-cos(pi*(x + y)/2)",
        lower=[case["lower"]] * dim,
        upper=[case["upper"]] * dim,
        t_end=T_END,
        p=p,
        h=h,
        eps=ratio * h,
        cfl=cfl,
    )
    path = out + ".kpde"
    with open(path, "w") as fh:
        fh.write(text)
    cmd = [kpde, "run", path, "--json", "--quiet", "--no-estimate"]
    process, solve = math.inf, math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        process = min(process, time.perf_counter() - t0)
        if r.returncode != 0:
            return dict(n=n, error=math.nan, solve=math.nan, process=process, failed=r.stderr.strip()[:200])
        solve = min(solve, json.loads(r.stdout)["wall_seconds"])
    with open(path, "a") as fh:
        fh.write(OUTPUT.format(out=out, t_end=T_END))
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        return dict(n=n, error=math.nan, solve=math.nan, process=process, failed=r.stderr.strip()[:200])
    summary = json.loads(r.stdout)
    snaps = sorted(f for f in os.listdir(out) if f.startswith("snapshot_") and f.endswith(".csv"))
    data = np.loadtxt(os.path.join(out, snaps[-1]), delimiter=",", skiprows=1)
    xi = data[:, 0] if dim == 1 else data[:, 0] + data[:, 1]
    rec = data[:, dim + 1]
    err = float(np.max(np.abs(rec - exact(np, case, summary["t_end"], xi))))
    shutil.rmtree(out, ignore_errors=True)
    return dict(
        n=n,
        error=err,
        solve=solve,
        process=process,
        steps=summary["steps"],
        taps=summary["taps"],
        warnings=len(summary.get("warnings", [])),
    )


# ---------------------------------------------------------------------------------------
# Work-precision.


def time_at(points, target, key):
    """The time a refinement sequence needs for `target`: log-log interpolation between the
    two successive levels whose errors bracket it (None when none do, or a level failed)."""
    best = None
    for a, b in zip(points, points[1:]):
        ea, eb = a["error"], b["error"]
        if not (ea > 0 and eb > 0) or any(math.isnan(v[key]) for v in (a, b)):
            continue
        if eb <= target <= ea:
            if ea == eb:
                tt = a[key]
            else:
                s = (math.log(target) - math.log(ea)) / (math.log(eb) - math.log(ea))
                tt = math.exp(math.log(a[key]) + s * (math.log(b[key]) - math.log(a[key])))
            best = tt if best is None else min(best, tt)
    return best


def best_time(configs, target, key):
    ts = [(time_at(pts, target, key), label) for label, pts in configs.items()]
    ts = [t for t in ts if t[0] is not None]
    return min(ts) if ts else (None, None)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cases", default="1d-convex,1d-nonconvex,2d-convex,2d-nonconvex")
    ap.add_argument("--kpde", default=os.path.join(ROOT, "target", "release", "kpde"))
    ap.add_argument("--json", help="write every measurement to this file")
    args = ap.parse_args()
    ensure_venv()
    import numpy as np

    if not os.path.exists(args.kpde):
        sys.exit(f"peer_hj: {args.kpde} not found; run `cargo build --release` first")
    cases = make_cases(np)
    work = tempfile.mkdtemp(prefix="kpde-peer-")
    record = {}
    for name in args.cases.split(","):
        case = cases[name]
        dim = case["dim"]
        print(f"\n## {name}: H = {case['f']}, T = 0.5/pi^2, periodic, dim {dim}", flush=True)
        if dim == 1:
            peer_sizes = [20, 40, 80, 160, 320, 640, 1280, 2560] if not args.quick else [40, 80]
            kpde_sizes = [16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024] if not args.quick else [32, 64]
            configs = [(0, 8, 0.5), (0, 16, 0.5), (4, 3, 0.5), (6, 4, 0.5), (6, 4, 0.25), (8, 5, 0.25)]
        else:
            peer_sizes = [20, 40, 60, 80, 120, 160, 240, 320, 480, 640] if not args.quick else [40, 80]
            kpde_sizes = [24, 32, 40, 48, 64, 80, 96, 128, 160, 192, 256, 384, 512] if not args.quick else [32, 64]
            configs = [(0, 8, 0.5), (0, 16, 0.5), (4, 3, 0.5), (5, 3, 0.5), (6, 3.2, 0.5), (6, 4, 0.25), (8, 4.5, 0.25)]
        peer = peer_runs(np, case, peer_sizes, 1 if args.quick else 3)
        kp = {}
        for p, ratio, cfl in configs:
            label = ("plain order 4" if p == 0 else f"reproduce P={p}") + f", eps/h={ratio}, cfl {cfl}"
            pts = []
            for n in kpde_sizes:
                r = kpde_run(np, args.kpde, case, name, p, ratio, n, cfl, work, 1 if args.quick else 3)
                pts.append(r)
                extra = f" ({r['failed']})" if "failed" in r else f", {r['taps']} taps, {r['steps']} steps"
                print(
                    f"  kpde {label:40s} N = {n:5d}: error {r['error']:.3e}, solve {r['solve']:.4f} s, "
                    f"process {r['process']:.4f} s{extra}",
                    file=sys.stderr,
                    flush=True,
                )
            kp[label] = pts
        record[name] = dict(peer=peer, kpde=kp)

        print("\nwork-precision (error at T; seconds):")
        print(f"  {'method':48s} {'N':>6s} {'error':>10s} {'solve':>9s} {'process':>9s}")
        for r in peer:
            print(f"  {'hj_reachability WENO5 + TVD-RK3':48s} {r['n']:6d} {r['error']:10.3e} {r['solve']:9.4f} {'':>9s}")
        for label, pts in kp.items():
            for r in pts:
                print(f"  {'kpde ' + label:48s} {r['n']:6d} {r['error']:10.3e} {r['solve']:9.4f} {r['process']:9.4f}")
        print("\nat equal error (kpde: the cheapest configuration that reaches it):")
        print(f"  {'error':>8s} {'peer warm':>10s} {'kpde solve':>11s} {'kpde proc':>10s} {'solve/peer':>11s} "
              f"{'proc/peer':>10s}  kpde configuration")
        peer_cfg = {"peer": peer}
        for target in TARGETS:
            tp, _ = best_time(peer_cfg, target, "solve")
            ts, ls = best_time(kp, target, "solve")
            tq, _ = best_time(kp, target, "process")
            fmt = lambda v: f"{v:.4f}" if v is not None else "-"
            ratio = lambda a, b: f"{a / b:.3f}" if a is not None and b is not None else "-"
            print(f"  {target:8.0e} {fmt(tp):>10s} {fmt(ts):>11s} {fmt(tq):>10s} {ratio(ts, tp):>11s} "
                  f"{ratio(tq, tp):>10s}  {ls or 'not reached'}")
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(record, fh, indent=1)
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
