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
//! B = ∂f/∂ρ and A_d = ∂f/∂(∂_dρ). Bounding B and A_d by their maxima over the grid, the
//! spectrum lies in |Re λ| ≤ B·σ_0, |Im λ| ≤ Σ_d A_d·σ_d with σ_0 = max|V|, σ_d = max|S_d|.
//! The step is the largest dt with dt·B·σ_0/R_re + dt·Σ A_d σ_d/R_im ≤ 1, where R_im and
//! R_re are the extents of the method's stability region along the imaginary and the
//! negative real axis (2√2 and 2.785 for RK4).
//!
//! σ_d is taken along the axis θ = θ_d·e_d. For a radial kernel this is where the symbol
//! is largest: the continuous symbol of ∂_d ζ_ε is ξ_d·ζ̂(ε|ξ|), and |ξ_d| ≤ |ξ|, so its
//! maximum over ξ is its maximum along the axis (the lattice adds only aliasing, small
//! when h ≪ ε). This is a linearised, frozen-coefficient estimate made from the state at
//! the start of the run.

use crate::expr::Program;
use crate::integrate::Tableau;
use crate::rhs::{Fields, SemiDiscrete};
use crate::stencil::Stencil;
use rayon::prelude::*;

/// What the stable step is made of.
#[derive(Clone, Debug, PartialEq)]
pub struct StableStep {
    /// The largest stable step by the linearised estimate (∞ if f does not depend on ρ at all).
    pub dt: f64,
    /// max_θ |V(θ)|, the value stencil's symbol.
    pub sigma_values: f64,
    /// max_θ |S_d(θ)| per axis (in 1/length units).
    pub sigma_grad: Vec<f64>,
    /// max over the grid of |∂f/∂ρ|.
    pub max_d_rho: f64,
    /// max over the grid of |∂f/∂(∂_d ρ)| per axis.
    pub max_d_grad: Vec<f64>,
    /// Points where a derivative was not finite (non-differentiable points such as |∇ρ| at
    /// ∇ρ = 0); they are left out of the maxima.
    pub non_finite: usize,
    /// The method's stability extent along the imaginary axis.
    pub r_imag: f64,
    /// Along the negative real axis.
    pub r_real: f64,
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

/// (R_im, R_re) of a method.
pub fn stability_extents(t: &Tableau) -> (f64, f64) {
    let c = stability_polynomial(t);
    (extent(&c, (0.0, 1.0)), extent(&c, (-1.0, 0.0)))
}

/// (σ_0, σ_1 … σ_n) of a stencil.
pub fn symbol_maxima(st: &Stencil) -> (f64, Vec<f64>) {
    let dim = st.dim();
    let m = st.half_width().max(1);
    let samples = 32 * m + 64;
    let theta = |j: usize| std::f64::consts::PI * j as f64 / samples as f64;
    let sigma0 = (0..=samples)
        .into_par_iter()
        .map(|j| {
            let th = theta(j);
            let mut v = st.center();
            for p in 0..st.pairs() {
                let k = st.offset(p);
                // Along the first axis; the value symbol is radial to the same accuracy.
                v += 2.0 * st.value_weight(p) * (k[0] as f64 * th).cos();
            }
            v.abs()
        })
        .reduce(|| 0.0, f64::max);
    let sigma = (0..dim)
        .map(|d| {
            (0..=samples)
                .into_par_iter()
                .map(|j| {
                    let th = theta(j);
                    let mut s = 0.0;
                    for p in 0..st.pairs() {
                        s += 2.0 * st.grad_weight(p)[d] * (st.offset(p)[d] as f64 * th).sin();
                    }
                    s.abs()
                })
                .reduce(|| 0.0, f64::max)
        })
        .collect();
    (sigma0, sigma)
}

/// The stable step for the state whose convolutions `semi` holds (after a right-hand-side
/// evaluation at time `t`), with `derivatives` computing ∂f/∂ρ, ∂f/∂(∂_1ρ), … ∂f/∂(∂_nρ).
pub fn estimate(semi: &SemiDiscrete, derivatives: &Program, t: f64, tableau: &Tableau) -> StableStep {
    let grid = semi.grid();
    let dim = grid.dim();
    let n = grid.len();
    assert_eq!(derivatives.outputs(), dim + 1);
    let coords = grid.coordinates_axis_major();
    let (values, grad) = (semi.reconstruction(), semi.gradient());
    const CH: usize = 4096;
    let (maxima, non_finite) = (0..n.div_ceil(CH))
        .into_par_iter()
        .map(|c| {
            let start = c * CH;
            let len = CH.min(n - start);
            let mut bufs = vec![vec![0.0; len]; dim + 1];
            let mut refs: Vec<&mut [f64]> = bufs.iter_mut().map(|b| b.as_mut_slice()).collect();
            derivatives.eval(
                t,
                Fields::new(&coords, n, start, len),
                &values[start..start + len],
                Fields::new(grad, n, start, len),
                &mut refs,
            );
            let mut bad = 0usize;
            let maxima: Vec<f64> = bufs
                .iter()
                .map(|b| {
                    b.iter().fold(0.0f64, |m, v| {
                        if v.is_finite() {
                            m.max(v.abs())
                        } else {
                            bad += 1;
                            m
                        }
                    })
                })
                .collect();
            (maxima, bad)
        })
        .reduce(
            || (vec![0.0; dim + 1], 0),
            |(a, x), (b, y)| (a.iter().zip(&b).map(|(p, q)| p.max(*q)).collect(), x + y),
        );
    let (sigma0, sigma) = symbol_maxima(semi.stencil());
    let (r_imag, r_real) = stability_extents(tableau);
    let imag: f64 = (0..dim).map(|d| maxima[d + 1] * sigma[d]).sum();
    let real = maxima[0] * sigma0;
    let rate = |part: f64, r: f64| {
        if part == 0.0 {
            0.0
        } else if r == 0.0 {
            f64::INFINITY
        } else {
            part / r
        }
    };
    let total = rate(imag, r_imag) + rate(real, r_real);
    StableStep {
        dt: if total == 0.0 { f64::INFINITY } else { 1.0 / total },
        sigma_values: sigma0,
        sigma_grad: sigma,
        max_d_rho: maxima[0],
        max_d_grad: maxima[1..].to_vec(),
        non_finite,
        r_imag,
        r_real,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
