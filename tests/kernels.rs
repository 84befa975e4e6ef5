//! Kernels against independent truth: the paper's Table 1, moments by numerical
//! quadrature, derivatives by finite differences.

use approx::assert_abs_diff_eq;

mod common;

use common::composite_rule;
use kpde::kernel::{Kernel, RadialFunction, Wendland};
use kpde::stencil::Stencil;
use num_bigint::BigInt;
use std::f64::consts::PI;

/// Table 1 of the method paper: (n, k, c_{n,k}, exponent, p coefficients lowest first).
fn table1() -> Vec<(usize, usize, f64, u32, Vec<i64>)> {
    vec![
        (1, 0, 1.0, 1, vec![1]),
        (1, 1, 5.0 / 4.0, 3, vec![1, 3]),
        (1, 2, 3.0 / 2.0, 5, vec![1, 5, 8]),
        (1, 3, 55.0 / 32.0, 7, vec![1, 7, 19, 21]),
        (2, 0, 6.0 / PI, 2, vec![1]),
        (2, 1, 7.0 / PI, 4, vec![1, 4]),
        (2, 2, 3.0 / PI, 6, vec![3, 18, 35]),
        (2, 3, 78.0 / (7.0 * PI), 8, vec![1, 8, 25, 32]),
        (3, 0, 15.0 / (2.0 * PI), 2, vec![1]),
        (3, 1, 21.0 / (2.0 * PI), 4, vec![1, 4]),
        (3, 2, 165.0 / (32.0 * PI), 6, vec![3, 18, 35]),
        (3, 3, 1365.0 / (64.0 * PI), 8, vec![1, 8, 25, 32]),
    ]
}

#[test]
fn table_1_reproduced() {
    for (n, k, c, e, p) in table1() {
        let w = Wendland::new(n, k);
        let got: Vec<BigInt> = p.iter().map(|&v| BigInt::from(v)).collect();
        assert_eq!(w.polynomial(), &got[..], "p_{{{n},{k}}}");
        assert_eq!(w.exponent(), e, "exponent of φ_{{{n},{k}}}");
        let rel = (w.constant() - c).abs() / c;
        assert!(
            rel < 1e-12,
            "c_{{{n},{k}}} = {} vs table {c} (rel {rel:e})",
            w.constant()
        );
        // Values against the printed formula at a few radii.
        for &r in &[0.0f64, 0.13, 0.5, 0.77, 0.999, 1.0, 1.5] {
            let poly: f64 = p.iter().enumerate().map(|(i, &a)| a as f64 * r.powi(i as i32)).sum();
            let table = if r < 1.0 {
                c * (1.0f64 - r).powi(e as i32) * poly
            } else {
                0.0
            };
            let v = w.value(r);
            assert!(
                (v - table).abs() <= 1e-12 * table.abs().max(1e-300),
                "φ_{{{n},{k}}}({r}) = {v} vs {table}"
            );
        }
        assert_eq!(w.smoothness(), Some(2 * k));
    }
}

#[test]
fn the_paper_data_profiles_have_their_line_normalisation() {
    // errata §3: (9/16)(1−r)⁶(35r²+18r+3) and (3/2)(1−r)⁴(4r+1) have unit integral on R.
    let a = Wendland::with_normalisation(2, 2, 1);
    assert_abs_diff_eq!(a.constant(), 9.0 / 16.0, epsilon = 1e-15);
    let b = Wendland::with_normalisation(2, 1, 1);
    assert_abs_diff_eq!(b.constant(), 1.5, epsilon = 1e-15);
}

/// ∫_{Rⁿ} x^α ζ(x) dx for every α with |α| ≤ max_deg, by quadrature in polar/spherical
/// coordinates with ζ evaluated at Cartesian points. Returns (α, value) and ∫|x|^q ζ, ∫|x|^q|ζ|.
fn moments(kernel: &Kernel, max_deg: usize, q: usize) -> (Vec<(Vec<usize>, f64)>, f64, f64) {
    let n = kernel.dim();
    let mut breaks: Vec<f64> = kernel.scales().to_vec();
    breaks.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let radial = composite_rule(0.0, kernel.support(), &breaks, 24);
    // Multi-indices with |α| ≤ max_deg.
    let mut alphas: Vec<Vec<usize>> = vec![vec![]];
    for _ in 0..n {
        alphas = alphas
            .into_iter()
            .flat_map(|a| (0..=max_deg).map(move |j| [a.clone(), vec![j]].concat()))
            .filter(|a| a.iter().sum::<usize>() <= max_deg)
            .collect();
    }
    // Directions with weights (the measure of the unit sphere).
    let dirs: Vec<(Vec<f64>, f64)> = match n {
        1 => vec![(vec![1.0], 1.0), (vec![-1.0], 1.0)],
        2 => {
            let m = 64;
            (0..m)
                .map(|i| {
                    let th = 2.0 * PI * i as f64 / m as f64;
                    (vec![th.cos(), th.sin()], 2.0 * PI / m as f64)
                })
                .collect()
        }
        3 => {
            let (u, wu) = common::gauss_legendre(24);
            let m = 48;
            let mut v = Vec::new();
            for (cu, w) in u.iter().zip(&wu) {
                let s = (1.0 - cu * cu).sqrt();
                for j in 0..m {
                    let ph = 2.0 * PI * j as f64 / m as f64;
                    v.push((vec![s * ph.cos(), s * ph.sin(), *cu], w * 2.0 * PI / m as f64));
                }
            }
            v
        }
        _ => unreachable!(),
    };
    let mut sums = vec![0.0; alphas.len()];
    let (mut mq, mut mq_abs) = (0.0, 0.0);
    let mut x = vec![0.0; n];
    for &(r, wr) in &radial {
        for (dir, wd) in &dirs {
            for d in 0..n {
                x[d] = r * dir[d];
            }
            let z = kernel.zeta(&x);
            let w = wr * wd * r.powi(n as i32 - 1) * z;
            for (s, a) in sums.iter_mut().zip(&alphas) {
                let mono: f64 = a.iter().zip(&x).map(|(&p, &xi)| xi.powi(p as i32)).product();
                *s += w * mono;
            }
            mq += w * r.powi(q as i32);
            mq_abs += wr * wd * r.powi(n as i32 - 1) * z.abs() * r.powi(q as i32);
        }
    }
    (alphas.into_iter().zip(sums).collect(), mq, mq_abs)
}

#[test]
fn moments_by_quadrature_in_one_two_three_dimensions() {
    for n in 1..=3 {
        for order in [2, 4, 6, 8] {
            let kernel = Kernel::wendland(n, 2, order).unwrap();
            let (ms, mq, mq_abs) = moments(&kernel, order - 1, order);
            for (alpha, v) in &ms {
                let deg: usize = alpha.iter().sum();
                let target = if deg == 0 { 1.0 } else { 0.0 };
                assert!(
                    (v - target).abs() < 1e-10,
                    "n={n} order={order} α={alpha:?}: ∫x^α ζ = {v:e}, expected {target}"
                );
            }
            // The order is exactly `order`: the next even moment does not vanish.
            assert!(
                mq.abs() > 1e-4 * mq_abs,
                "n={n} order={order}: ∫|x|^{order} ζ = {mq:e} vanishes (|ζ| moment {mq_abs:e})"
            );
        }
    }
}

#[test]
fn derivatives_match_finite_differences() {
    for n in 1..=3 {
        for k in 1..=3 {
            let w = Wendland::new(n, k);
            for i in 1..40 {
                let r = i as f64 / 40.0;
                let d = 1e-6;
                let fd = (w.value(r + d) - w.value(r - d)) / (2.0 * d);
                assert!(
                    (w.derivative(r) - fd).abs() < 1e-6 * w.constant(),
                    "φ'_{{{n},{k}}}({r})"
                );
                // The fused form factors (1 − r)^e differently: equal up to rounding.
                let (v, dv) = w.value_and_derivative(r);
                assert_abs_diff_eq!(v, w.value(r), epsilon = 1e-14 * w.constant());
                assert_abs_diff_eq!(dv, w.derivative(r), epsilon = 1e-14 * w.constant());
            }
        }
    }
}

#[test]
fn gradient_weights_match_finite_differences_of_values() {
    for n in 1..=3 {
        let kernel = Kernel::wendland(n, 2, 4).unwrap();
        let h = 0.1;
        let eps = [0.75, 0.45, 0.35][n - 1];
        let st = Stencil::new(&kernel, h, eps);
        assert!(st.pairs() > 0);
        let hn = h.powi(n as i32);
        let scale = (0..st.pairs())
            .map(|p| st.grad_weight(p).iter().fold(0.0f64, |m, g| m.max(g.abs())))
            .fold(0.0, f64::max);
        for p in 0..st.pairs() {
            let k = st.offset(p);
            let x: Vec<f64> = k.iter().map(|&kd| kd as f64 * h).collect();
            // Value weight is h^n ζ_ε(kh).
            assert!((st.value_weight(p) - hn * kernel.zeta_eps(&x, eps)).abs() < 1e-15);
            for d in 0..n {
                let del = 1e-6 * eps;
                let mut xp = x.clone();
                let mut xm = x.clone();
                xp[d] += del;
                xm[d] -= del;
                let fd = hn * (kernel.zeta_eps(&xp, eps) - kernel.zeta_eps(&xm, eps)) / (2.0 * del);
                let g = st.grad_weight(p)[d];
                assert!((g - fd).abs() < 1e-7 * scale, "n={n} k={k:?} d={d}: {g} vs FD {fd}");
            }
        }
    }
}

#[test]
fn stencil_stays_inside_the_support_and_its_sum_converges_to_one_at_the_fourier_rate() {
    // Σ_k hⁿ ζ_ε(kh) is the lattice quadrature of ∫ζ_ε = 1. By Poisson summation its error is
    // Σ_{j≠0} ζ̂(2π j ε/h); the Fourier transform of φ_{n,k} decays like |ω|^{-(n+2k+1)}, so
    // the error must fall at that order in ε/h (6 in 1-D, 7 in 2-D for k = 2).
    for n in 1..=2 {
        let k = 2;
        let kernel = Kernel::wendland(n, k, 4).unwrap();
        let ratios = [10.0, 20.0, 40.0];
        let errs: Vec<f64> = ratios
            .iter()
            .map(|&r| {
                let h = 1.0 / r;
                let st = Stencil::new(&kernel, h, 1.0);
                for p in 0..st.pairs() {
                    let rad = st
                        .offset(p)
                        .iter()
                        .map(|&kd| (kd as f64 * h).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    assert!(rad < 1.0, "offset outside the support");
                }
                // m = largest integer with m h < ε: ε/h is an integer here, so m = ε/h − 1.
                assert_eq!(st.half_width(), r as usize - 1);
                let total = st.center() + 2.0 * (0..st.pairs()).map(|p| st.value_weight(p)).sum::<f64>();
                (total - 1.0).abs()
            })
            .collect();
        let hs: Vec<f64> = ratios.iter().map(|r| 1.0 / r).collect();
        for o in kpde::metrics::observed_orders(&hs, &errs) {
            let expected = (n + 2 * k + 1) as f64;
            assert!(
                o > expected - 0.3,
                "n={n}: lattice-sum error order {o:.2} < {expected} (errors {errs:?})"
            );
        }
    }
}
