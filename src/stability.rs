//! The stable time step, from the spectrum of the stencils, the size of ∂f/∂ρ and
//! ∂f/∂(∇ρ) over the state, and the stability region of the Runge–Kutta method.
//!
//! Linearising ρ_i' = −f(t, x_i, \[ρ\]_i, ∇\[ρ\]_i) about the state and freezing coefficients,
//! a Fourier mode e^{ik·θ} is multiplied by
//!
//! ```text
//! λ(θ) = −( B·V(θ) + i Σ_d A_d·S_d(θ) ),   V(θ) = w_0 + 2 Σ_k w_k cos(k·θ),
//!                                          S_d(θ) = 2 Σ_k g_{k,d} sin(k·θ)
//! ```
//!
//! (sums over the stencil's half-offsets; w, g are the value and gradient weights), with
//! B = ∂f/∂ρ and A_d = ∂f/∂(∂_dρ), frozen at a grid point. There |Re λ| ≤ |B|·σ_0 with
//! σ_0 = max|V|, and |Im λ| = |A·S(θ)| ≤ (Σ_d A_d² σ_d²)^{1/2}, σ_d = max|S_d|: for a radial
//! kernel the continuous symbol of ∇ζ_ε is iξ·ζ̂(ε|ξ|), so max_ξ |A·ξ| |ζ̂(ε|ξ|)| =
//! |A|·max_r r|ζ̂(εr)| — the Euclidean length of A times the one-axis maximum, which is
//! attained along A's direction (the lattice adds only aliasing, small when h ≪ ε). The
//! step is the largest dt with dt·(|B|σ_0/R_re + |Im λ|_max/R_im) ≤ 1 at every grid point,
//! where R_im and R_re are the extents of the method's stability region along the imaginary
//! and the negative real axis (2√2 and 2.785 for RK4).
//!
//! σ_d is taken along the axis θ = θ_d·e_d. This is a linearised, frozen-coefficient
//! estimate; the solver repeats it as the solution evolves.
// `!(a <= b)` is deliberate: it is true for NaN, so a NaN rate is never hidden.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::integrate::Tableau;
use crate::rhs::{Fields, Flux, FluxBlock, FluxDerivatives, SemiDiscrete};
use crate::stencil::Stencil;
use rayon::prelude::*;
use std::sync::Arc;

/// What the stable step is made of.
#[derive(Clone, Debug, PartialEq)]
pub struct StableStep {
    /// The largest stable step by the linearised estimate (∞ if f does not depend on ρ at all).
    pub dt: f64,
    /// max_θ |V(θ)|, the value stencil's symbol.
    pub sigma_values: f64,
    /// max_θ |S_d(θ)| per axis (in 1/length units).
    pub sigma_grad: Vec<f64>,
    /// max over the grid of |∂f/∂ρ| (or its Lipschitz bound).
    pub max_d_rho: f64,
    /// max over the grid of |∂f/∂(∂_d ρ)| (or its Lipschitz bound) per axis.
    pub max_d_grad: Vec<f64>,
    /// Points where a derivative was not finite (non-differentiable points such as |∇ρ| at
    /// ∇ρ = 0); a difference-quotient Lipschitz bound was used there.
    pub non_finite: usize,
    /// The method's stability extent along the imaginary axis.
    pub r_imag: f64,
    /// Along the negative real axis.
    pub r_real: f64,
}

/// Warnings for discretisations the method paper shows not to converge.
///
/// At a fixed ratio ε/h the quadrature error of the discrete convolution does not vanish
/// as h → 0 (the paper's "stationary setting", §6): on the diagonal ε/h = 8 of its Table 3
/// the error grows from 7.1e-3 to 2.5e-2 as h goes from 2⁻¹⁰ to 2⁻¹³, and ε/h = 16 behaves
/// alike (1.5e-3 → 5.3e-3); only with h refined faster than ε (Theorem 2.2) does the error
/// go to zero. kpde warns below ε/h = 8, where the quadrature term dominates every entry of
/// Tables 3 and 4 (and at 8 and 16 it already grows along the diagonal).
///
/// A reproducing stencil (`reproduce` = P > 0, [`crate::stencil::reproduce`]) has exact
/// discrete moments of degree < P, so that quadrature term is gone and it converges at fixed
/// eps/h: no warning for it.
pub fn regime_warnings(h: f64, eps: f64, reproduce: usize, stable_dt: Option<f64>, dt: Option<f64>) -> Vec<String> {
    let mut w = Vec::new();
    let ratio = eps / h;
    if ratio < 8.0 && reproduce == 0 {
        w.push(format!(
            "eps/h = {ratio:.3} is below 8: the quadrature error of the convolution dominates here and does \
             not vanish when h and eps are refined together (the paper's stationary setting: at eps/h = 8 its \
             Table 3 error grows from 7.1e-3 to 2.5e-2 as h goes from 2^-10 to 2^-13); refine h faster than eps"
        ));
    }
    if let (Some(s), Some(dt)) = (stable_dt, dt) {
        if s.is_finite() && dt > s {
            w.push(format!(
                "dt = {dt:.4e} is {:.1} × the estimated stable step {s:.4e}; expect the run to blow up",
                dt / s
            ));
        }
    }
    w
}

/// The stability polynomial R(z) = Σ c_j z^j of an explicit method: c_j = bᵀA^{j−1}𝟙.
pub fn stability_polynomial(t: &Tableau) -> Vec<f64> {
    let s = t.stages();
    let mut coeffs = vec![1.0];
    // v = A^{j-1} 𝟙
    let mut v = vec![1.0; s];
    for _ in 0..s {
        coeffs.push(t.b.iter().zip(&v).map(|(b, x)| b * x).sum());
        let mut next = vec![0.0; s];
        for (i, row) in t.a.iter().enumerate() {
            next[i] = row.iter().zip(&v).map(|(a, x)| a * x).sum();
        }
        v = next;
    }
    while coeffs.len() > 1 && *coeffs.last().unwrap() == 0.0 {
        coeffs.pop();
    }
    coeffs
}

fn r_abs(coeffs: &[f64], re: f64, im: f64) -> f64 {
    // Horner in complex arithmetic.
    let (mut a, mut b) = (0.0, 0.0);
    for &c in coeffs.iter().rev() {
        let (na, nb) = (a * re - b * im + c, a * im + b * re);
        a = na;
        b = nb;
    }
    (a * a + b * b).sqrt()
}

/// Extent of the stability region {|R(z)| ≤ 1} from 0 along a direction (scan, then bisect).
fn extent(coeffs: &[f64], dir: (f64, f64)) -> f64 {
    let inside = |r: f64| r_abs(coeffs, r * dir.0, r * dir.1) <= 1.0 + 1e-12;
    let step = 1e-3;
    let mut r = 0.0;
    while r < 100.0 && inside(r + step) {
        r += step;
    }
    let (mut lo, mut hi) = (r, r + step);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if inside(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // The tolerance 1e-12 on |R| lets a region that is empty along the axis (Euler on the
    // imaginary axis: |1 + iy|² = 1 + y²) reach ~1e-6; such an extent is zero.
    if lo < 1e-4 {
        0.0
    } else {
        lo
    }
}

/// (R_im, R_re) of a method. The scans take some 6000 evaluations of R, tens of
/// microseconds: a solve of a few hundred points spends as long in its time loop, so the
/// result is kept per stability polynomial (the same computation, so the same values).
pub fn stability_extents(t: &Tableau) -> (f64, f64) {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    /// The extents by the bits of the polynomial's coefficients.
    type Known = Mutex<HashMap<Vec<u64>, (f64, f64)>>;
    static KNOWN: OnceLock<Known> = OnceLock::new();
    let c = stability_polynomial(t);
    let key: Vec<u64> = c.iter().map(|v| v.to_bits()).collect();
    let known = KNOWN.get_or_init(Default::default);
    if let Some(&e) = known.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
        return e;
    }
    let e = (extent(&c, (0.0, 1.0)), extent(&c, (-1.0, 0.0)));
    known.lock().unwrap_or_else(|e| e.into_inner()).insert(key, e);
    e
}

/// (σ_0, σ_1 … σ_n) of a stencil.
pub fn symbol_maxima(st: &Stencil) -> (f64, Vec<f64>) {
    let dim = st.dim();
    let m = st.half_width().max(1);
    let samples = 32 * m + 64;
    let theta = |j: usize| std::f64::consts::PI * j as f64 / samples as f64;
    // f(k·θ) for every offset k in −m..=m, computed once per θ and looked up by the pairs
    // (the same arguments as in the pairs' own calls, so the same values, bitwise).
    let table =
        |f: fn(f64) -> f64, th: f64| -> Vec<f64> { (-(m as i64)..=m as i64).map(|k| f(k as f64 * th)).collect() };
    let at = |k: i64| (k + m as i64) as usize;
    let sigma0 = (0..=samples)
        .into_par_iter()
        .map(|j| {
            let cos = table(f64::cos, theta(j));
            let mut v = st.center();
            for p in 0..st.pairs() {
                // Along the first axis; the value symbol is radial to the same accuracy.
                v += 2.0 * st.value_weight(p) * cos[at(st.offset(p)[0])];
            }
            v.abs()
        })
        .reduce(|| 0.0, f64::max);
    let sigma = (0..dim)
        .map(|d| {
            (0..=samples)
                .into_par_iter()
                .map(|j| {
                    let sin = table(f64::sin, theta(j));
                    let mut s = 0.0;
                    for p in 0..st.pairs() {
                        s += 2.0 * st.grad_weight(p)[d] * sin[at(st.offset(p)[d])];
                    }
                    s.abs()
                })
                .reduce(|| 0.0, f64::max)
        })
        .collect();
    (sigma0, sigma)
}

/// Whether every estimate equals `first`, the one at t = 0: the derivatives read only the
/// coordinates ([`FluxDerivatives::reads_only_x`]) and were finite everywhere (the
/// difference quotients that replace non-finite ones read the state).
pub fn frozen(derivatives: &dyn FluxDerivatives, first: &StableStep) -> bool {
    first.non_finite == 0 && derivatives.reads_only_x()
}

/// Estimates the stable step as the solution evolves: the stencil symbols and the method's
/// stability extents are computed once; each [`estimate`](Self::estimate) evaluates ∂f/∂ρ and
/// ∂f/∂(∇ρ) over the current state.
///
/// The bound is taken point by point, rate(x) = (Σ_d (∂f/∂(∂_dρ)(x)·σ_d)²)^{1/2}/R_im +
/// |∂f/∂ρ(x)|·σ_0/R_re, and dt = 1/max_x rate(x). Where a derivative is not finite (f is
/// not differentiable there, e.g. |∇ρ| at ∇ρ = 0) the one-sided difference quotients of f
/// itself, max(|f(p+δ) − f(p)|, |f(p) − f(p−δ)|)/δ, give a local Lipschitz bound instead
/// (for |∇ρ| at 0 this is 1 in each component).
pub struct StabilityEstimator {
    sigma0: f64,
    sigma: Vec<f64>,
    r_imag: f64,
    r_real: f64,
    derivatives: Arc<dyn FluxDerivatives>,
    flux: Arc<dyn Flux>,
}

impl StabilityEstimator {
    /// Precompute what does not depend on the state.
    pub fn new(
        semi: &SemiDiscrete,
        tableau: &Tableau,
        derivatives: Arc<dyn FluxDerivatives>,
        flux: Arc<dyn Flux>,
    ) -> Self {
        let (sigma0, sigma) = symbol_maxima(semi.stencil());
        let (r_imag, r_real) = stability_extents(tableau);
        assert_eq!(derivatives.dim(), semi.grid().dim());
        StabilityEstimator {
            sigma0,
            sigma,
            r_imag,
            r_real,
            derivatives,
            flux,
        }
    }

    /// The stable step for the state whose convolutions `semi` holds (after a right-hand-side
    /// evaluation at time `t`).
    pub fn estimate(&self, semi: &SemiDiscrete, t: f64) -> StableStep {
        self.estimate_where(semi, t, &|_| true)
    }

    /// [`estimate`](Self::estimate) over the grid points `include` accepts (flat indices of
    /// `semi`'s grid): a process of a distributed run counts only the points it owns.
    pub fn estimate_where(&self, semi: &SemiDiscrete, t: f64, include: &(dyn Fn(usize) -> bool + Sync)) -> StableStep {
        let grid = semi.grid();
        let dim = grid.dim();
        let n = grid.len();
        let (values, grad) = (semi.reconstruction(), semi.gradient());
        let coords = semi.coordinates();
        const CH: usize = 4096;
        let part = |c: usize| -> Part {
            let start = c * CH;
            let len = CH.min(n - start);
            let mut bufs = vec![vec![0.0; len]; dim + 1];
            let mut refs: Vec<&mut [f64]> = bufs.iter_mut().map(|b| b.as_mut_slice()).collect();
            let x = Fields::new(coords, n, start, len);
            let rho = &values[start..start + len];
            let g = Fields::new(grad, n, start, len);
            self.derivatives.eval_block(t, x, rho, g, &mut refs);
            let bad = (0..len)
                .filter(|&p| include(start + p) && bufs.iter().any(|b| !b[p].is_finite()))
                .count();
            if bad > 0 {
                self.lipschitz_fallback(t, x, rho, g, &mut bufs);
            }
            let mut out = Part {
                rate: 0.0,
                max: vec![0.0; dim + 1],
                non_finite: bad,
            };
            for p in (0..len).filter(|&p| include(start + p)) {
                let imag: f64 = (0..dim)
                    .map(|d| (bufs[d + 1][p] * self.sigma[d]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let real = bufs[0][p].abs() * self.sigma0;
                let r = ratio(imag, self.r_imag) + ratio(real, self.r_real);
                if !(r <= out.rate) {
                    out.rate = r;
                }
                for (m, b) in out.max.iter_mut().zip(&bufs) {
                    if b[p].is_finite() {
                        *m = m.max(b[p].abs());
                    }
                }
            }
            out
        };
        let total = (0..n.div_ceil(CH)).into_par_iter().map(part).reduce(
            || Part {
                rate: 0.0,
                max: vec![0.0; dim + 1],
                non_finite: 0,
            },
            |a, b| Part {
                rate: if !(b.rate <= a.rate) { b.rate } else { a.rate },
                max: a.max.iter().zip(&b.max).map(|(p, q)| p.max(*q)).collect(),
                non_finite: a.non_finite + b.non_finite,
            },
        );
        StableStep {
            dt: if total.rate == 0.0 {
                f64::INFINITY
            } else {
                1.0 / total.rate
            },
            sigma_values: self.sigma0,
            sigma_grad: self.sigma.clone(),
            max_d_rho: total.max[0],
            max_d_grad: total.max[1..].to_vec(),
            non_finite: total.non_finite,
            r_imag: self.r_imag,
            r_real: self.r_real,
        }
    }

    /// Replace non-finite derivatives by difference quotients of f: for ρ the larger
    /// one-sided quotient, for ∇ρ the largest one-sided quotient over the axis and diagonal
    /// directions, max_u |f(p + δu) − f(p)|/δ with |u| = 1 — an estimate of the Lipschitz
    /// constant of f in ∇ρ (1 for |∇ρ| at 0). It is stored as the first gradient component
    /// (the others 0): the step depends only on the vector's length, every σ_d being equal.
    fn lipschitz_fallback(&self, t: f64, x: Fields<'_>, rho: &[f64], g: Fields<'_>, bufs: &mut [Vec<f64>]) {
        let dim = x.dim();
        let len = rho.len().max(if dim > 0 { x.axis(0).len() } else { 0 });
        let grad: Vec<f64> = if g.dim() == dim {
            (0..dim).flat_map(|d| g.axis(d).to_vec()).collect()
        } else {
            vec![0.0; dim * len]
        };
        let r: Vec<f64> = if rho.len() == len { rho.to_vec() } else { vec![0.0; len] };
        let eval = |r: &[f64], gr: &[f64], out: &mut [f64]| {
            let block = FluxBlock {
                t,
                x,
                rho: r,
                grad: Fields::new(gr, len, 0, len),
                pre: Fields::empty(),
                fold: true,
            };
            self.flux.eval_block(&block, out);
        };
        let mut f0 = vec![0.0; len];
        eval(&r, &grad, &mut f0);
        let mut f1 = vec![0.0; len];
        let scale = |v: f64| 1e-7 * (1.0 + v.abs());

        // ρ: one-sided quotients in both directions.
        if (0..len).any(|p| !bufs[0][p].is_finite()) {
            let mut q = vec![0.0f64; len];
            for sign in [1.0, -1.0] {
                let rp: Vec<f64> = r.iter().map(|v| v + sign * scale(*v)).collect();
                eval(&rp, &grad, &mut f1);
                for p in 0..len {
                    q[p] = q[p].max((f1[p] - f0[p]).abs() / scale(r[p]));
                }
            }
            for p in 0..len {
                if !bufs[0][p].is_finite() {
                    bufs[0][p] = if q[p].is_finite() { q[p] } else { 0.0 };
                }
            }
        }

        // ∇ρ: the largest one-sided quotient over unit directions ±e_i and (±e_i ± e_j)/√2.
        let bad: Vec<usize> = (0..len)
            .filter(|&p| (1..=dim).any(|k| !bufs[k][p].is_finite()))
            .collect();
        if bad.is_empty() {
            return;
        }
        let mut dirs: Vec<Vec<f64>> = Vec::new();
        for i in 0..dim {
            for si in [1.0, -1.0] {
                let mut u = vec![0.0; dim];
                u[i] = si;
                dirs.push(u);
                for j in i + 1..dim {
                    for sj in [1.0, -1.0] {
                        let mut u = vec![0.0; dim];
                        u[i] = si * std::f64::consts::FRAC_1_SQRT_2;
                        u[j] = sj * std::f64::consts::FRAC_1_SQRT_2;
                        dirs.push(u);
                    }
                }
            }
        }
        let size: Vec<f64> = (0..len)
            .map(|p| scale((0..dim).map(|d| grad[d * len + p].powi(2)).sum::<f64>().sqrt()))
            .collect();
        let mut lip = vec![0.0f64; len];
        let mut gp = grad.clone();
        for u in &dirs {
            for d in 0..dim {
                for p in 0..len {
                    gp[d * len + p] = grad[d * len + p] + u[d] * size[p];
                }
            }
            eval(&r, &gp, &mut f1);
            for p in 0..len {
                lip[p] = lip[p].max((f1[p] - f0[p]).abs() / size[p]);
            }
        }
        for p in bad {
            bufs[1][p] = if lip[p].is_finite() { lip[p] } else { 0.0 };
            for b in bufs[2..=dim].iter_mut() {
                b[p] = 0.0;
            }
        }
    }
}

struct Part {
    rate: f64,
    max: Vec<f64>,
    non_finite: usize,
}

fn ratio(part: f64, r: f64) -> f64 {
    if part == 0.0 {
        0.0
    } else if r == 0.0 {
        f64::INFINITY
    } else {
        part / r
    }
}

/// The stable step for the state whose convolutions `semi` holds (one-off convenience for
/// [`StabilityEstimator`]).
pub fn estimate(
    semi: &SemiDiscrete,
    derivatives: Arc<dyn FluxDerivatives>,
    flux: Arc<dyn Flux>,
    t: f64,
    tableau: &Tableau,
) -> StableStep {
    StabilityEstimator::new(semi, tableau, derivatives, flux).estimate(semi, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symbol_maxima_are_the_pairs_own_sums_bitwise() {
        // The oracle: every pair's cosine and sine computed in its own call, as the sums read.
        for (dim, ratio) in [(1usize, 3.0), (1, 16.0), (2, 5.0), (2, 8.0), (3, 4.0)] {
            let kernel = crate::kernel::Kernel::wendland(dim, 2, 4).unwrap();
            let h = 1.0 / 64.0;
            let st = Stencil::new(&kernel, h, ratio * h);
            let m = st.half_width().max(1);
            let samples = 32 * m + 64;
            let (mut s0, mut s) = (0.0f64, vec![0.0f64; dim]);
            for j in 0..=samples {
                let th = std::f64::consts::PI * j as f64 / samples as f64;
                let mut v = st.center();
                for p in 0..st.pairs() {
                    v += 2.0 * st.value_weight(p) * (st.offset(p)[0] as f64 * th).cos();
                }
                s0 = s0.max(v.abs());
                for (d, sd) in s.iter_mut().enumerate() {
                    let mut g = 0.0;
                    for p in 0..st.pairs() {
                        g += 2.0 * st.grad_weight(p)[d] * (st.offset(p)[d] as f64 * th).sin();
                    }
                    *sd = sd.max(g.abs());
                }
            }
            let (g0, g) = symbol_maxima(&st);
            assert_eq!(g0.to_bits(), s0.to_bits(), "dim {dim}, eps/h {ratio}");
            assert_eq!(
                g.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                s.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    #[test]
    fn stability_extents_of_the_tableaux() {
        // Known values: RK4 reaches 2√2 on the imaginary axis and 2.7853 on the real axis;
        // SSPRK3 √3 and 2.5127; forward Euler 0 and 2.
        let (i, r) = stability_extents(&Tableau::rk4());
        assert!((i - 8f64.sqrt()).abs() < 1e-6, "{i}");
        assert!((r - 2.785293563).abs() < 1e-6, "{r}");
        let (i, r) = stability_extents(&Tableau::ssprk3());
        assert!((i - 3f64.sqrt()).abs() < 1e-6, "{i}");
        assert!((r - 2.512745327).abs() < 1e-6, "{r}");
        let (i, r) = stability_extents(&Tableau::euler());
        assert_eq!(i, 0.0);
        assert!((r - 2.0).abs() < 1e-9);
        // Σ b_i = 1/6 + 1/3 + 1/3 + 1/6 rounds to 1 − 2⁻⁵³.
        let p = stability_polynomial(&Tableau::rk4());
        let want = [1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0];
        assert_eq!(p.len(), want.len());
        for (a, b) in p.iter().zip(want) {
            assert!((a - b).abs() < 1e-15, "{p:?}");
        }
    }
}
