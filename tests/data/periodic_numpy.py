"""Independent reference for periodic transport (issue 17): kpde's scheme re-written in numpy.

∂t ρ + ∂x ρ = 0 on the circle [0, 1), ρ₀ = exp(sin 2πx), three periods. The kernel is the
paper's series-A kernel, built here from its formula (errata §3): φ(r) = (3/2)(1 − r)₊⁵(8r² + 5r + 1)
combined at scales 1 and 4/5 with the n = 1 weights −16/9 and 25/9. Weights w_k = h ζ_ε(kh)
and g_k = h ζ_ε'(kh) on the offsets |k| h < ε; [ρ] and ∂x[ρ] are circular convolutions
(np.fft over exactly N points); RK4 with a fixed dt; the error is the paper's:
max over t_n in (0, T] and grid points of |ρ(t_n, x_i) − [ρ](t_n, x_i)|, with ρ_i(0) = ρ₀(x_i).

Run by hand (numpy needed):  python3 tests/data/periodic_numpy.py > tests/data/periodic_numpy.json
tests/periodic.rs compares kpde's figures with the recorded ones.
"""
import json
import numpy as np


def phi(r):
    r = np.abs(r)
    return np.where(r < 1, 1.5 * (1 - r) ** 5 * (8 * r * r + 5 * r + 1), 0.0)


def dphi(r):
    # d/dr of (3/2)(1 − r)^5 (8r² + 5r + 1) = (3/2)(1 − r)^4 (−56 r² − 14 r)
    a = np.abs(r)
    return np.where(a < 1, 1.5 * (1 - a) ** 4 * (-56 * a * a - 14 * a) * np.sign(r), 0.0)


def zeta(x):
    s = 0.8
    return -16 / 9 * phi(x) + 25 / 9 * phi(x / s) / s


def dzeta(x):
    s = 0.8
    return -16 / 9 * dphi(x) + 25 / 9 * dphi(x / s) / s / s


def run(h, eps, dt, t_end=3.0):
    n = round(1 / h)
    x = np.arange(n) * h
    m = int(np.floor(eps / h))
    if m * h >= eps:
        m -= 1
    k = np.arange(-m, m + 1)
    w = h * zeta(k * h / eps) / eps
    g = h * dzeta(k * h / eps) / eps / eps
    # Circular convolution arrays: entry (k mod n) holds the weight of offset k.
    W = np.zeros(n)
    G = np.zeros(n)
    W[k % n] = w
    G[k % n] = g
    fw, fg = np.fft.rfft(W), np.fft.rfft(G)
    conv = lambda a, f: np.fft.irfft(np.fft.rfft(a) * f, n)
    rhs = lambda r: -conv(r, fg)  # ρ' = −f = −∂x[ρ]
    steps = round(t_end / dt)
    assert abs(steps * dt - t_end) < 1e-12
    r = np.exp(np.sin(2 * np.pi * x))
    err = 0.0
    for s in range(1, steps + 1):
        k1 = rhs(r)
        k2 = rhs(r + dt / 2 * k1)
        k3 = rhs(r + dt / 2 * k2)
        k4 = rhs(r + dt * k3)
        r = r + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t = s * dt
        err = max(err, np.max(np.abs(np.exp(np.sin(2 * np.pi * (x - t))) - conv(r, fw))))
    return {"h": h, "eps": eps, "dt": dt, "steps": steps, "linf_error": float(err)}


if __name__ == "__main__":
    cases = [run(2.0**-10, 2.0**-5, 2.0**-9), run(2.0**-12, 2.0**-6, 2.0**-9)]
    print(json.dumps({"problem": "problems/transport_periodic_1d.kpde", "cases": cases}, indent=2))
