"""The Burgers benchmark (series A) as a researcher would write it in numpy: the yardstick
of issue 18's "against a numpy script" target.

Same scheme as `kpde run problems/burgers.kpde --h 2^-13 --eps 2^-7 --dt "0.05*2^-7"`:
grid x_i = -1.25 + i h on [-1.25, 0.75] (zero outside), the series-A kernel (Wendland
phi_{1,2} = (3/2)(1 - r)_+^5 (8 r^2 + 5 r + 1), unit integral on the line, combined at
scales 1 and 4/5 with the weights -16/9 and 25/9), value weights w_k = h zeta_eps(k h) and
gradient weights g_k = h zeta_eps'(k h) for |k| h < eps, [rho] and d[rho]/dx by
np.convolve, rho_i' = [rho] d[rho] + (1 - psi(x + t)) psi'(x + t), classical RK4 with a
fixed step, and the paper's error: the largest |psi(x_i + t_n) - [rho](t_n, x_i)| over the
steps t_n in (0, T] (errata section 4).

    python3 benches/numpy_burgers.py [h_exponent eps_exponent]     (numpy needed)

prints one JSON line: wall seconds of the time loop, steps, linf_error.
"""
import json
import sys
import time

import numpy as np

DELTA = 0.5


def phi(r):
    r = np.abs(r)
    return np.where(r < 1, 1.5 * (1 - r) ** 5 * (8 * r * r + 5 * r + 1), 0.0)


def dphi(r):
    a = np.abs(r)
    return np.where(a < 1, 1.5 * (1 - a) ** 4 * (-56 * a * a - 14 * a) * np.sign(r), 0.0)


def zeta(x):
    return -16 / 9 * phi(x) + 25 / 9 * phi(x / 0.8) / 0.8


def dzeta(x):
    return -16 / 9 * dphi(x) + 25 / 9 * dphi(x / 0.8) / 0.8 / 0.8


# Initial data: the phi_{2,2} shape 9/16 (1 - r)_+^6 (35 r^2 + 18 r + 3), combined the same
# way (order 4, n = 1 weights), scaled to half-width DELTA (problems/burgers.kpde).
def shape(r):
    return np.where(r < 1, 9 / 16 * np.maximum(0, 1 - r) ** 6 * (35 * r * r + 18 * r + 3), 0.0)


def dshape(r):
    # d/dr of 9/16 (1 - r)^6 (35 r^2 + 18 r + 3) = 9/16 (1 - r)^5 (-280 r^2 - 56 r)
    return np.where(r < 1, 9 / 16 * np.maximum(0, 1 - r) ** 5 * (-280 * r * r - 56 * r), 0.0)


def psi(s):
    r = np.abs(s) / DELTA
    return (-16 / 9 * shape(r) + 125 / 36 * shape(5 * r / 4)) / DELTA


def dpsi(s):
    r = np.abs(s) / DELTA
    return (-16 / 9 * dshape(r) + 125 / 36 * dshape(5 * r / 4) * 5 / 4) * np.sign(s) / DELTA / DELTA


def run(h, eps, dt, t_end=0.5):
    n = round(2 / h) + 1
    x = -1.25 + np.arange(n) * h
    m = int(np.floor(eps / h))
    if m * h >= eps:
        m -= 1
    k = np.arange(-m, m + 1)
    w = h * zeta(k * h / eps) / eps
    g = h * dzeta(k * h / eps) / eps / eps

    def rhs(t, r):
        v = np.convolve(r, w, "same")
        dv = np.convolve(r, g, "same")
        return v * dv + (1 - psi(x + t)) * dpsi(x + t)

    steps = round(t_end / dt)
    r = psi(x)
    err = 0.0
    start = time.perf_counter()
    for s in range(steps):
        t = s * dt
        k1 = rhs(t, r)
        k2 = rhs(t + dt / 2, r + dt / 2 * k1)
        k3 = rhs(t + dt / 2, r + dt / 2 * k2)
        k4 = rhs(t + dt, r + dt * k3)
        r = r + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        err = max(err, np.max(np.abs(psi(x + t + dt) - np.convolve(r, w, "same"))))
    wall = time.perf_counter() - start
    return {"h": h, "eps": eps, "dt": dt, "steps": steps, "wall_seconds": wall, "linf_error": float(err)}


if __name__ == "__main__":
    he, ee = (int(a) for a in sys.argv[1:3]) if len(sys.argv) >= 3 else (-13, -7)
    h, eps = 2.0**he, 2.0**ee
    print(json.dumps(run(h, eps, 0.05 * eps)))
