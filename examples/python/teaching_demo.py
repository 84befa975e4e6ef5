"""A teaching demo: transport on a circle with kpde from Python, and its convergence in eps.

    pip install ./python matplotlib
    python examples/python/teaching_demo.py        # writes transport.png and convergence.png

Without matplotlib it prints the numbers only.
"""
import pathlib

import numpy as np

import kpde

ROOT = pathlib.Path(__file__).resolve().parents[2]
problem = kpde.load(str(ROOT / "problems" / "transport_periodic_1d.kpde"))

# One solve: the profile exp(sin 2πx) carried three times round the circle.
r = problem.solve(progress=lambda t, step, err: print(f"  t = {t:.2f}, step {step}, error {err:.2e}"))
print(f"{r.steps} steps, paper's error {r.linf_error:.3e}")

# Convergence in eps with h = eps/64 (the smoothing error dominates): order ≈ 4.
levels = [2.0**-k for k in (4, 5, 6)]
errors = [problem.solve(h=e / 64, eps=e).linf_error for e in levels]
orders = [np.log(errors[i] / errors[i + 1]) / np.log(2) for i in range(len(errors) - 1)]
print("eps:", levels, "errors:", errors, "observed orders:", orders)

try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no pictures")
else:
    (x,) = r.grid
    fig, ax = plt.subplots()
    ax.plot(x, r.exact, "k-", label="exact at t = 3")
    ax.plot(x, r.reconstruction, "r--", label="[ρ] (kpde)")
    ax.set_xlabel("x")
    ax.legend()
    fig.savefig("transport.png", dpi=120)
    fig, ax = plt.subplots()
    ax.loglog(levels, errors, "o-", label="kpde")
    ax.loglog(levels, [errors[0] * (e / levels[0]) ** 4 for e in levels], "k:", label="order 4")
    ax.set_xlabel("eps")
    ax.set_ylabel("max error")
    ax.legend()
    fig.savefig("convergence.png", dpi=120)
    print("wrote transport.png and convergence.png")
