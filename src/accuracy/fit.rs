//! The paper's error model C₁ ε^a + C₂ h^b / ε^c fitted to measured errors (the sweep's
//! table fit, and the tolerance planner's fit of pilot solves).
//!
//! The fit is made in log space without weights: it minimises Σ_i (ln e_i − ln model_i)²,
//! so every entry counts by its relative error whatever its size. Levenberg–Marquardt on
//! the parameters (ln C₁, a, ln C₂, b, c), or on the two constants alone with the exponents
//! held ([`fit_constants`]).

use nalgebra::{DMatrix, DVector};

/// The fitted model C₁ ε^a + C₂ h^b / ε^c.
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorFit {
    /// C₁.
    pub c1: f64,
    /// a.
    pub a: f64,
    /// C₂.
    pub c2: f64,
    /// b.
    pub b: f64,
    /// c.
    pub c: f64,
    /// Root mean square of ln(e_i / model_i).
    pub rms_log_residual: f64,
    /// ln(e_i / model_i) per entry, in input order.
    pub residuals: Vec<f64>,
}

impl ErrorFit {
    /// The model's value.
    pub fn eval(&self, h: f64, eps: f64) -> f64 {
        self.c1 * eps.powf(self.a) + self.c2 * h.powf(self.b) / eps.powf(self.c)
    }
}

fn model_log(p: &[f64], h: f64, eps: f64) -> f64 {
    // ln(e^{p0} ε^{p1} + e^{p2} h^{p3} ε^{-p4}), evaluated stably.
    let t1 = p[0] + p[1] * eps.ln();
    let t2 = p[2] + p[3] * h.ln() - p[4] * eps.ln();
    let m = t1.max(t2);
    m + ((t1 - m).exp() + (t2 - m).exp()).ln()
}

fn cost(p: &[f64], data: &[(f64, f64, f64)]) -> f64 {
    data.iter()
        .map(|&(h, eps, e)| (e.ln() - model_log(p, h, eps)).powi(2))
        .sum()
}

/// Levenberg–Marquardt on the parameters (ln C₁, a, ln C₂, b, c) whose index is in `free`;
/// the others stay at their value in `p`.
fn levenberg_marquardt(mut p: Vec<f64>, data: &[(f64, f64, f64)], free: &[usize]) -> (Vec<f64>, f64) {
    let n = free.len();
    let mut lambda = 1e-3;
    let mut current = cost(&p, data);
    for _ in 0..500 {
        // Residuals r_i = ln e_i − model_i and the Jacobian of the model by central differences.
        let r = DVector::from_iterator(
            data.len(),
            data.iter().map(|&(h, eps, e)| e.ln() - model_log(&p, h, eps)),
        );
        let mut jac = DMatrix::zeros(data.len(), n);
        for (k, &j) in free.iter().enumerate() {
            let step = 1e-6 * (1.0 + p[j].abs());
            let mut up = p.clone();
            let mut down = p.clone();
            up[j] += step;
            down[j] -= step;
            for (i, &(h, eps, _)) in data.iter().enumerate() {
                jac[(i, k)] = (model_log(&up, h, eps) - model_log(&down, h, eps)) / (2.0 * step);
            }
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..20 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] += lambda * (1.0 + jtj[(k, k)]);
            }
            let Some(delta) = a.lu().solve(&jtr) else {
                lambda *= 10.0;
                continue;
            };
            let mut trial = p.clone();
            for (k, &j) in free.iter().enumerate() {
                trial[j] += delta[k];
            }
            let c = cost(&trial, data);
            if c.is_finite() && c < current {
                let gain = current - c;
                p = trial;
                current = c;
                lambda = (lambda / 3.0).max(1e-12);
                improved = gain > 1e-14 * (1.0 + current);
                break;
            }
            lambda *= 4.0;
        }
        if !improved {
            break;
        }
    }
    (p, current)
}

/// The usable entries: errors positive and finite.
fn usable(data: &[(f64, f64, f64)]) -> Vec<(f64, f64, f64)> {
    data.iter().copied().filter(|d| d.2 > 0.0 && d.2.is_finite()).collect()
}

/// Levenberg–Marquardt on the parameters `free` from each starting point in turn; the fit
/// of the first one with the least cost.
fn best_of(starts: impl IntoIterator<Item = Vec<f64>>, data: &[(f64, f64, f64)], free: &[usize]) -> Option<ErrorFit> {
    let mut best: Option<(Vec<f64>, f64)> = None;
    for p0 in starts {
        let (p, cst) = levenberg_marquardt(p0, data, free);
        if best.as_ref().is_none_or(|(_, bc)| cst < *bc) {
            best = Some((p, cst));
        }
    }
    let (p, cst) = best?;
    Some(fit_of(p, cst, data))
}

/// Fit C₁ ε^a + C₂ h^b / ε^c to `(h, ε, error)` triples (at least five, all errors > 0).
pub fn fit_error_model(data: &[(f64, f64, f64)]) -> Option<ErrorFit> {
    let data = usable(data);
    if data.len() < 5 {
        return None;
    }
    // Starting points: a grid over the exponents, constants 1. None is the paper's answer.
    let grid = [1.0, 2.0, 4.0].into_iter().flat_map(|a| {
        [2.0, 4.0, 6.0]
            .into_iter()
            .flat_map(move |b| [2.0, 4.0, 6.0].into_iter().map(move |c| vec![0.0, a, 0.0, b, c]))
    });
    best_of(grid, &data, &[0, 1, 2, 3, 4])
}

/// Fit C₁ and C₂ of C₁ ε^a + C₂ h^b / ε^c with the exponents held (at least two errors > 0),
/// and b too when `free_b` (at least four).
pub fn fit_constants(data: &[(f64, f64, f64)], a: f64, b: f64, c: f64, free_b: bool) -> Option<ErrorFit> {
    let data = usable(data);
    if data.len() < if free_b { 4 } else { 2 } {
        return None;
    }
    let free: &[usize] = if free_b { &[0, 2, 3] } else { &[0, 2] };
    // Starting points: each term alone carrying the largest error, and both alike.
    let starts = [(0.0, 0.0), (5.0, -5.0), (-5.0, 5.0)].map(|(l1, l2)| vec![l1, a, l2, b, c]);
    best_of(starts, &data, free)
}

/// Fit C₁ alone, with C₂ and the exponents held: the model C₁ ε^a + `c2` h^b / ε^c.
pub fn fit_c1(data: &[(f64, f64, f64)], a: f64, c2: f64, b: f64, c: f64) -> Option<ErrorFit> {
    let data = usable(data);
    if data.is_empty() || !(c2 > 0.0 && c2.is_finite()) {
        return None;
    }
    let starts = [0.0, 5.0, -5.0].map(|l1| vec![l1, a, c2.ln(), b, c]);
    best_of(starts, &data, &[0])
}

fn fit_of(p: Vec<f64>, cst: f64, data: &[(f64, f64, f64)]) -> ErrorFit {
    let residuals: Vec<f64> = data.iter().map(|&(h, eps, e)| e.ln() - model_log(&p, h, eps)).collect();
    ErrorFit {
        c1: p[0].exp(),
        a: p[1],
        c2: p[2].exp(),
        b: p[3],
        c: p[4],
        rms_log_residual: (cst / data.len() as f64).sqrt(),
        residuals,
    }
}
