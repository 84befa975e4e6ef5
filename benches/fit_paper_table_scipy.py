#!/usr/bin/env python3
"""An independent check of kpde's error-model fit (src/sweep.rs, fit_error_model).

    pip install numpy scipy
    python3 benches/fit_paper_table_scipy.py > tests/data/fit_paper_table_scipy.txt

Fits error ≈ C1·eps^a + C2·h^b/eps^c to the paper's printed Table 3 (series A, data/
paper-tables.csv) by unweighted least squares of ln(error) − ln(model) — the residuals kpde
uses — with scipy's least_squares(method="lm") over the parameters (ln C1, a, ln C2, b, c),
from the same grid of 27 starting exponent triples, keeping the best. Printed: the optimum
for the whole table and for the rows h ≥ 2^-14. The unit test `fitting_the_papers_own_table_3`
in src/sweep.rs pins kpde's own fit of the whole table to the first line's exponents.
"""
import csv, itertools, os
import numpy as np
from scipy.optimize import least_squares

root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
rows = [r for r in csv.DictReader(open(os.path.join(root, "data", "paper-tables.csv"))) if r["series"] == "A"]


def fit(min_nu_h):
    data = [(2.0 ** int(r["nu_h"]), 2.0 ** int(r["nu_eps"]), float(r["linf_error"]))
            for r in rows if int(r["nu_h"]) >= min_nu_h]
    h, e, y = (np.array(c) for c in zip(*data))

    def residuals(p):
        lc1, a, lc2, b, c = p
        # Some starts wander into overflow; their non-finite residuals are discarded below.
        with np.errstate(all="ignore"):
            return np.log(y) - np.log(np.exp(lc1) * e ** a + np.exp(lc2) * h ** b / e ** c)

    best = None
    for a0, b0, c0 in itertools.product([2.0, 3.0, 4.0], [3.0, 4.0, 5.0], [3.0, 4.0, 5.0]):
        try:
            r = least_squares(residuals, [0.0, a0, 0.0, b0, c0], method="lm")
        except ValueError:
            continue
        if np.all(np.isfinite(r.fun)) and (best is None or r.cost < best.cost):
            best = r
    lc1, a, lc2, b, c = best.x
    rms = np.sqrt(np.mean(best.fun ** 2))
    return len(data), np.exp(lc1), a, np.exp(lc2), b, c, rms


for label, nu in (("whole Table 3", -18), ("rows h >= 2^-14", -14)):
    n, c1, a, c2, b, c, rms = fit(nu)
    print(f"{label} ({n} entries): C1 = {c1:.4g}, a = {a:.4f}, C2 = {c2:.4g}, b = {b:.4f}, c = {c:.4f}, "
          f"rms ln(error/fit) = {rms:.4f}")
