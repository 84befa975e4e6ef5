//! Reproducing (moment-corrected) stencils against independent truth: their discrete
//! moments summed term by term over the full stencil, an oracle that builds the corrected
//! weights its own way (the full stencil, every monomial, nalgebra's pseudo-inverse) and
//! convolves naively, and both engines against that oracle.

mod common;

use common::SplitMix;
use kpde::grid::{Boundary, Grid};
use kpde::kernel::Kernel;
use kpde::stencil::{ConvolutionEngine, DirectEngine, DirectIsa, FftEngine, Needs, ReproduceError, Stencil};
use nalgebra::{DMatrix, DVector};
use std::collections::HashMap;

/// Every multi-index of total degree < p (the oracle's own enumeration: all of {0..p}ⁿ,
/// filtered).
fn alphas(dim: usize, p: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let total = p.pow(dim as u32);
    for flat in 0..total {
        let mut a = vec![0; dim];
        let mut r = flat;
        for v in a.iter_mut() {
            *v = r % p;
            r /= p;
        }
        if a.iter().sum::<usize>() < p {
            out.push(a);
        }
    }
    out
}

fn factorial(n: usize) -> f64 {
    (1..=n).map(|i| i as f64).product()
}

/// (−k h)^α / α!, unscaled.
fn monomial(k: &[i64], h: f64, a: &[usize]) -> f64 {
    k.iter()
        .zip(a)
        .map(|(&k, &a)| (-(k as f64) * h).powi(a as i32) / factorial(a))
        .product()
}

/// The full stencil as a map offset → (w_k, g_k), expanded from the pairs.
fn full(st: &Stencil) -> HashMap<Vec<i64>, (f64, Vec<f64>)> {
    let dim = st.dim();
    let mut m = HashMap::new();
    m.insert(vec![0; dim], (st.center(), vec![0.0; dim]));
    for p in 0..st.pairs() {
        let k = st.offset(p).to_vec();
        let g = st.grad_weight(p).to_vec();
        let neg: Vec<i64> = k.iter().map(|v| -v).collect();
        m.insert(k, (st.value_weight(p), g.clone()));
        m.insert(neg, (st.value_weight(p), g.iter().map(|v| -v).collect()));
    }
    m
}

/// The oracle's corrected weights: sample the kernel on every offset strictly inside the
/// support, then w = w̃ + A⁺ (t − A w̃) with A over the full stencil and all monomials of
/// degree < p (scaled by ε per row, which leaves the least-norm solution unchanged).
fn oracle_weights(kernel: &Kernel, h: f64, eps: f64, p: usize) -> HashMap<Vec<i64>, (f64, Vec<f64>)> {
    let dim = kernel.dim();
    let radius = kernel.support() * eps;
    let m = (radius / h).ceil() as i64;
    let mut offs: Vec<Vec<i64>> = Vec::new();
    let side = (2 * m + 1) as usize;
    for flat in 0..side.pow(dim as u32) {
        let mut k = vec![0i64; dim];
        let mut r = flat;
        for v in k.iter_mut() {
            *v = (r % side) as i64 - m;
            r /= side;
        }
        let x: Vec<f64> = k.iter().map(|&v| v as f64 * h).collect();
        if x.iter().map(|v| v * v).sum::<f64>().sqrt() < radius {
            offs.push(k);
        }
    }
    let hn = h.powi(dim as i32);
    let al = alphas(dim, p);
    let a = DMatrix::from_fn(al.len(), offs.len(), |i, j| {
        monomial(&offs[j], h, &al[i]) / eps.powi(al[i].iter().sum::<usize>() as i32)
    });
    // Rows of unit length (the same constraints, better rounding), then the pseudo-inverse.
    let norms: Vec<f64> = (0..a.nrows()).map(|i| a.row(i).norm()).collect();
    let a = DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)] / norms[i]);
    let pinv = a.clone().pseudo_inverse(1e-14).unwrap();
    let fix = |w: DVector<f64>, target: DVector<f64>| -> DVector<f64> {
        let target = DVector::from_iterator(target.len(), target.iter().zip(&norms).map(|(t, n)| t / n));
        &w + &pinv * (target - &a * &w)
    };
    let mut wv = DVector::from_iterator(
        offs.len(),
        offs.iter().map(|k| {
            let x: Vec<f64> = k.iter().map(|&v| v as f64 * h).collect();
            hn * kernel.zeta_eps(&x, eps)
        }),
    );
    let t0 = DVector::from_iterator(al.len(), al.iter().map(|a| f64::from(a.iter().all(|&v| v == 0))));
    wv = fix(wv, t0);
    let mut grads = vec![vec![0.0; dim]; offs.len()];
    for d in 0..dim {
        let mut gd = DVector::from_iterator(
            offs.len(),
            offs.iter().map(|k| {
                let x: Vec<f64> = k.iter().map(|&v| v as f64 * h).collect();
                let mut g = vec![0.0; dim];
                kernel.grad_zeta_eps(&x, eps, &mut g);
                hn * g[d]
            }),
        );
        // Row α scaled by ε^{−|α|}: the target of α = e_d becomes 1/ε.
        let td = DVector::from_iterator(
            al.len(),
            al.iter().map(|a| {
                if a.iter().enumerate().all(|(e, &v)| v == usize::from(e == d)) {
                    1.0 / eps
                } else {
                    0.0
                }
            }),
        );
        gd = fix(gd, td);
        for (j, g) in grads.iter_mut().enumerate() {
            g[d] = gd[j];
        }
    }
    offs.into_iter()
        .zip(wv.iter().zip(grads))
        .map(|(k, (&w, g))| (k, (w, g)))
        .collect()
}

/// Naive convolution with a full weight map: every output point sums over the map's
/// offsets, reading mod N on periodic axes and zero beyond a zero axis's ends.
fn naive(grid: &Grid, weights: &HashMap<Vec<i64>, (f64, Vec<f64>)>, rho: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n = grid.len();
    let dim = grid.dim();
    let mut v = vec![0.0; n];
    let mut g = vec![0.0; dim * n];
    let mut ii = [0usize; 4];
    for i in 0..n {
        grid.unflatten(i, &mut ii);
        'offsets: for (k, (w, gw)) in weights {
            let mut flat = 0;
            for d in 0..dim {
                let mut j = ii[d] as i64 - k[d];
                let nd = grid.shape()[d] as i64;
                if grid.periodic(d) {
                    j = j.rem_euclid(nd);
                } else if j < 0 || j >= nd {
                    continue 'offsets;
                }
                flat += j as usize * grid.strides()[d];
            }
            v[i] += w * rho[flat];
            for d in 0..dim {
                g[d * n + i] += gw[d] * rho[flat];
            }
        }
    }
    (v, g)
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

/// The cases (kernel, h, ε, P): 1-D eps/h = 3.5 to 6, 2-D 3 to 4.5, 3-D 3; P = 4 to 8.
fn cases() -> Vec<(Kernel, f64, f64, usize)> {
    // (dim, k, order, h, eps/h, P)
    let table: [(usize, usize, usize, f64, f64, usize); 11] = [
        (1, 2, 4, 2f64.powi(-7), 4.0, 4),
        (1, 2, 4, 2f64.powi(-7), 4.0, 6),
        (1, 2, 2, 0.01, 3.5, 7),
        (1, 3, 4, 2f64.powi(-9), 6.0, 8),
        (2, 2, 4, 2f64.powi(-5), 3.0, 5),
        (2, 2, 4, 2f64.powi(-5), 3.2, 6),
        (2, 2, 2, 0.05, 4.0, 4),
        (2, 2, 4, 2f64.powi(-6), 4.0, 7),
        (2, 3, 2, 2f64.powi(-6), 4.5, 8),
        (3, 2, 4, 0.1, 3.0, 4),
        (3, 1, 2, 0.1, 3.0, 5),
    ];
    table
        .iter()
        .map(|&(dim, k, order, h, ratio, p)| (Kernel::wendland(dim, k, order).unwrap(), h, ratio * h, p))
        .collect()
}

#[test]
fn discrete_moments_are_exact_to_rounding() {
    for (kernel, h, eps, p) in cases() {
        let dim = kernel.dim();
        let st = Stencil::build(&kernel, h, eps, p).unwrap();
        assert_eq!(st.reproduce(), p);
        let w = full(&st);
        let plain = full(&Stencil::new(&kernel, h, eps));
        let mut worst_plain = 0.0f64;
        for a in alphas(dim, p) {
            // Σ_k w_k (−k h)^α / α! over the full stencil, and the sum of the terms' sizes
            // (rounding is relative to it).
            let (mut s, mut size) = (0.0, 0.0);
            let (mut sg, mut sizeg) = (vec![0.0; dim], vec![0.0; dim]);
            for (k, (wk, gk)) in &w {
                let m = monomial(k, h, &a);
                s += wk * m;
                size += (wk * m).abs();
                for d in 0..dim {
                    sg[d] += gk[d] * m;
                    sizeg[d] += (gk[d] * m).abs();
                }
            }
            let zero = a.iter().all(|&v| v == 0);
            let target = f64::from(zero);
            assert!(
                (s - target).abs() <= 1e-13 * size.max(1.0),
                "dim {dim} P {p} α {a:?}: value moment {s:e}, expected {target}"
            );
            for d in 0..dim {
                let target = f64::from(a.iter().enumerate().all(|(e, &v)| v == usize::from(e == d)));
                // Gradient sums are of size 1/h-ish terms times h-ish monomials: relative
                // to the terms' sizes, as for the value.
                assert!(
                    (sg[d] - target).abs() <= 1e-13 * sizeg[d].max(1.0),
                    "dim {dim} P {p} α {a:?} axis {d}: gradient moment {:e}, expected {target}",
                    sg[d]
                );
            }
            // The plain stencil's moments are not exact (else the test shows nothing).
            let sp: f64 = plain.iter().map(|(k, (wk, _))| wk * monomial(k, h, &a)).sum();
            worst_plain = worst_plain.max((sp - target).abs() / eps.powi(-(a.iter().sum::<usize>() as i32)));
        }
        assert!(
            worst_plain > 1e-9,
            "dim {dim} P {p}: the plain stencil is already exact ({worst_plain:e})"
        );
        // Symmetry: even values and odd gradients, bitwise.
        for (k, (wk, gk)) in &w {
            let neg: Vec<i64> = k.iter().map(|v| -v).collect();
            let (wn, gn) = &w[&neg];
            assert_eq!(wk.to_bits(), wn.to_bits());
            for d in 0..dim {
                // (== so that the centre's 0 and −0 agree; elsewhere negation is exact.)
                assert!(gk[d] == -gn[d], "k {k:?}: {} and {}", gk[d], gn[d]);
            }
        }
    }
}

#[test]
fn corrected_weights_match_an_independent_construction() {
    for (kernel, h, eps, p) in cases() {
        let dim = kernel.dim();
        let st = Stencil::build(&kernel, h, eps, p).unwrap();
        let ours = full(&st);
        let oracle = oracle_weights(&kernel, h, eps, p);
        assert_eq!(ours.len(), oracle.len(), "dim {dim} P {p}: the same taps");
        let scale_w = oracle.values().fold(0.0f64, |m, (w, _)| m.max(w.abs()));
        let scale_g = oracle
            .values()
            .fold(0.0f64, |m, (_, g)| g.iter().fold(m, |m, v| m.max(v.abs())));
        for (k, (w, g)) in &oracle {
            let (wo, go) = &ours[k];
            assert!(
                (w - wo).abs() <= 1e-11 * scale_w,
                "dim {dim} P {p} k {k:?}: {wo} vs oracle {w}"
            );
            for d in 0..dim {
                assert!(
                    (g[d] - go[d]).abs() <= 1e-11 * scale_g,
                    "dim {dim} P {p} k {k:?} axis {d}: {} vs oracle {}",
                    go[d],
                    g[d]
                );
            }
        }
        let c = st.correction().unwrap();
        eprintln!("dim {dim} P {p} eps/h {:.2}: {} taps, {c:?}", eps / h, st.taps());
        assert!(c.condition >= 1.0 && c.condition < 1e6, "{c:?}");
    }
}

#[test]
fn both_engines_apply_corrected_stencils_as_the_naive_oracle_does() {
    let mut rng = SplitMix(4242);
    for (kernel, h, eps, p) in cases() {
        let dim = kernel.dim();
        let oracle = oracle_weights(&kernel, h, eps, p);
        let st = Stencil::build(&kernel, h, eps, p).unwrap();
        // A small box: periodic on the first axis, zero on the others (and a zero 1-D case).
        let cells = [48usize, 20, 12];
        for first in [Boundary::Periodic, Boundary::Zero] {
            let lower = vec![0.0; dim];
            let upper: Vec<f64> = (0..dim).map(|d| cells[d] as f64 * h).collect();
            let mut bnd = vec![Boundary::Zero; dim];
            bnd[0] = first;
            let grid = Grid::with_boundary(&lower, &upper, h, &bnd).unwrap();
            let n = grid.len();
            let rho: Vec<f64> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let (nv, ng) = naive(&grid, &oracle, &rho);
            let sv = nv.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let sg = ng.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let mut engines: Vec<(String, Box<dyn ConvolutionEngine>)> = Vec::new();
            for isa in [DirectIsa::Scalar, DirectIsa::Avx2, DirectIsa::Avx512] {
                let mut e = DirectEngine::new(&grid, &st);
                if e.set_isa(isa) == isa || common::isa_runs(&format!("{isa:?}").to_lowercase(), false) {
                    engines.push((format!("direct {isa:?}"), Box::new(e)));
                }
            }
            engines.push(("fft".into(), Box::new(FftEngine::new(&grid, &st))));
            for (name, mut e) in engines {
                let mut v = vec![f64::NAN; n];
                let mut g = vec![f64::NAN; dim * n];
                e.apply(&rho, &Needs::all(dim), &mut v, &mut g);
                let (dv, dg) = (max_diff(&v, &nv) / sv, max_diff(&g, &ng) / sg);
                assert!(
                    dv < 1e-10 && dg < 1e-10,
                    "{name}, dim {dim}, P {p}, {first:?}: values {dv:e}, gradients {dg:e} off the oracle"
                );
            }
        }
    }
}

#[test]
fn polynomials_of_degree_below_p_are_reproduced_on_the_grid() {
    // The point of the correction: at interior points [ρ] = ρ and ∇[ρ] = ∇ρ for every
    // polynomial of degree < P, to rounding (the plain stencil misses by its h-term).
    for (kernel, h, eps, p) in cases() {
        let dim = kernel.dim();
        let st = Stencil::build(&kernel, h, eps, p).unwrap();
        let cells = 24usize;
        let lower = vec![-(cells as f64) * h / 2.0; dim];
        let upper: Vec<f64> = lower.iter().map(|l| -l).collect();
        let grid = Grid::new(&lower, &upper, h).unwrap();
        let n = grid.len();
        let deg = p - 1;
        // ρ = (1 + x·c)^deg with a fixed direction c: every degree up to deg appears.
        let c = [0.7, -1.3, 0.4];
        let mut x = vec![0.0; dim];
        let f = |x: &[f64]| (1.0 + x.iter().zip(&c).map(|(a, b)| a * b).sum::<f64>()).powi(deg as i32);
        let df = |x: &[f64], d: usize| {
            deg as f64 * c[d] * (1.0 + x.iter().zip(&c).map(|(a, b)| a * b).sum::<f64>()).powi(deg as i32 - 1)
        };
        let rho: Vec<f64> = (0..n)
            .map(|i| {
                grid.point(i, &mut x);
                f(&x)
            })
            .collect();
        let mut v = vec![0.0; n];
        let mut g = vec![0.0; dim * n];
        DirectEngine::new(&grid, &st).apply(&rho, &Needs::all(dim), &mut v, &mut g);
        let m = st.half_width();
        let mut ii = [0usize; 4];
        let mut worst = 0.0f64;
        for i in 0..n {
            grid.unflatten(i, &mut ii);
            if (0..dim).any(|d| ii[d] < m || ii[d] + m >= grid.shape()[d]) {
                continue; // the stencil reaches past a zero edge here
            }
            grid.point(i, &mut x);
            worst = worst.max((v[i] - f(&x)).abs());
            for d in 0..dim {
                worst = worst.max((g[d * n + i] - df(&x, d)).abs() * eps);
            }
        }
        assert!(
            worst < 1e-11,
            "dim {dim} P {p}: off a polynomial of degree {deg} by {worst:e}"
        );
    }
}

#[test]
fn too_few_taps_and_ill_conditioned_systems_are_errors_with_their_numbers() {
    // 1-D, eps/h = 4: 7 taps; P = 8 needs 8 conditions.
    let k1 = Kernel::wendland(1, 2, 4).unwrap();
    let e = Stencil::build(&k1, 0.01, 0.04, 8).unwrap_err();
    assert!(
        matches!(
            e,
            ReproduceError::TooFewTaps {
                conditions: 8,
                taps: 7,
                ..
            }
        ),
        "{e:?}"
    );
    let text = e.to_string();
    assert!(text.contains("reproduce = 8") && text.contains("7 taps"), "{text}");
    // P = 7 on the same 7 taps is square and fine.
    assert!(Stencil::build(&k1, 0.01, 0.04, 7).is_ok());
    // 2-D, eps/h = 2: the 9 offsets with |k| < 2 (the 3 × 3 square); P = 4 has 10 conditions.
    let k2 = Kernel::wendland(2, 2, 4).unwrap();
    let e = Stencil::build(&k2, 0.1, 0.2, 4).unwrap_err();
    assert!(
        matches!(
            e,
            ReproduceError::TooFewTaps {
                conditions: 10,
                taps: 9,
                ..
            }
        ),
        "{e:?}"
    );
    // 2-D, eps/h = 2.01: the 13 taps with |k| ≤ 2; P = 5 has 15 conditions.
    let e = Stencil::build(&k2, 0.1, 0.201, 5).unwrap_err();
    assert!(
        matches!(
            e,
            ReproduceError::TooFewTaps {
                conditions: 15,
                taps: 13,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(Stencil::build(&k2, 0.1, 0.201, 4).is_ok());
    // Enough taps but a singular system: in 3-D at eps/h = 1.9 the stencil is the cube
    // {−1, 0, 1}³ (27 taps) and P = 4 asks for 20 conditions, but on those points x³ = x, so
    // the gradient stencil's odd conditions (13 on 13 pairs) are rank deficient.
    let k3 = Kernel::wendland(3, 2, 4).unwrap();
    let e = Stencil::build(&k3, 0.1, 0.19, 4).unwrap_err();
    match &e {
        ReproduceError::IllConditioned {
            which,
            conditions,
            unknowns,
            condition,
            ..
        } => {
            assert_eq!((which.as_str(), *conditions, *unknowns), ("gradient (axis 0)", 13, 13));
            assert!(*condition > 1e8, "{condition:e}");
        }
        other => panic!("expected an ill-conditioned system, got {other:?}"),
    }
    assert!(e.to_string().contains("condition number"), "{e}");
    // 2-D eps/h = 3: the 25 taps are the 5 × 5 square, on which x⁵ − 5x³ + 4x vanishes, so
    // P = 6 (x⁵ among the gradient's conditions) cannot be met; the message names P = 5.
    let e = Stencil::build(&k2, 2f64.powi(-5), 3.0 * 2f64.powi(-5), 6).unwrap_err();
    assert!(matches!(e, ReproduceError::IllConditioned { largest: 5, .. }), "{e:?}");
    assert!(e.to_string().contains("reproduce = 5 is the largest"), "{e}");
    // The accepted stencils report a finite condition number ≥ 1.
    let c = Stencil::build(&k2, 0.1, 0.201, 4)
        .unwrap()
        .correction()
        .unwrap()
        .clone();
    assert!(c.condition.is_finite() && c.condition >= 1.0, "{c:?}");
}

/// linf_error (the paper's, max over the steps) of a problem file at (h, ε = ratio·h) with
/// `reproduce = p`, a fixed dt and t_end, through the loader and the library's solve.
fn error_of(path: &str, p: usize, h: f64, ratio: f64, dt: &str, t_end: &str) -> f64 {
    let text = std::fs::read_to_string(path).unwrap();
    let ov = kpde::problem::load::Overrides {
        h: Some(format!("{h:e}")),
        eps: Some(format!("{:e}", ratio * h)),
        dt: Some(dt.into()),
        t_end: Some(t_end.into()),
        set: vec![format!("kernel.reproduce={p}")],
        ..Default::default()
    };
    let l = kpde::problem::load::load_str(&text, path, &ov).unwrap();
    assert_eq!(l.kernel_settings.reproduce, p);
    let options = kpde::solve::SolveOptions {
        time_step: l.step,
        ..Default::default()
    };
    let sol = kpde::solve::solve(&l.problem, &l.discretisation(), &options).unwrap();
    assert_eq!(sol.correction.as_ref().map(|c| c.degree), Some(p));
    assert!(sol.warnings.is_empty(), "{path} P {p} h {h}: {:?}", sol.warnings);
    sol.errors.unwrap().linf_error
}

#[test]
fn periodic_transport_reproduces_the_independent_prototype() {
    // Issue 43's numpy prototype (not project code): exp(sin 2πx) transported once round the
    // circle, RK4 at dt = 0.05ε, P = 6 at ε/h = 4 (7 taps): 1.7e-7, 3.3e-9, 8.7e-11 at
    // h = 2⁻⁷, 2⁻⁸, 2⁻⁹. Within 20 %, as the issue asks.
    for (j, expected) in [(7, 1.7e-7), (8, 3.3e-9), (9, 8.7e-11)] {
        let h = 2f64.powi(-j);
        let e = error_of(
            "problems/transport_periodic_1d.kpde",
            6,
            h,
            4.0,
            &format!("{:e}", 0.05 * 4.0 * h),
            "1",
        );
        println!("h = 2^-{j}: linf_error {e:.3e} (prototype {expected:.1e})");
        assert!(
            (e / expected - 1.0).abs() < 0.2,
            "h = 2^-{j}: {e:e} against {expected:e}"
        );
    }
}

/// Observed orders in h at fixed eps/h; dt is fixed and small so that the time error stays
/// below the finest level's space error (the orders are the stencil's, not RK4's).
fn orders(path: &str, p: usize, ratio: f64, js: &[i32], dt: &str, t_end: &str) -> (Vec<f64>, Vec<f64>) {
    let hs: Vec<f64> = js.iter().map(|&j| 2f64.powi(-j)).collect();
    let errs: Vec<f64> = hs.iter().map(|&h| error_of(path, p, h, ratio, dt, t_end)).collect();
    let ords = kpde::metrics::observed_orders(&hs, &errs);
    println!("{path} P = {p}, eps/h = {ratio}: errors {errs:?}, orders {ords:.2?}");
    (errs, ords)
}

#[test]
fn observed_orders_in_h_at_fixed_eps_over_h_reach_p_in_1d() {
    // Measured (2026-12-24, dt = 2⁻¹²): P = 4: 3.83, 3.93, 3.99, 4.00; P = 6: 5.74, 5.94,
    // 5.98, 5.96; P = 8 (levels up to 2⁻⁸, where 1.2e-11 nears the floor of 4096 steps'
    // rounding): 7.7, 7.9, 6.8. The finest order must reach P − 0.4 and none fall below
    // P − 1.4 (the coarsest levels, 32 points on the circle, are pre-asymptotic).
    let f = "problems/transport_periodic_1d.kpde";
    for (p, js, last_min) in [
        (4, &[5, 6, 7, 8, 9][..], 3.6),
        (6, &[5, 6, 7, 8, 9][..], 5.6),
        (8, &[5, 6, 7][..], 7.6),
    ] {
        let (_, o) = orders(f, p, 5.0, js, "2^-12", "1");
        assert!(*o.last().unwrap() >= last_min, "P = {p}: orders {o:?}");
        assert!(o.iter().all(|&v| v >= p as f64 - 1.4), "P = {p}: orders {o:?}");
    }
}

#[test]
fn observed_orders_in_h_at_fixed_eps_over_h_reach_p_in_2d() {
    // Measured (2026-12-24, eps/h = 4.5, 69 taps, dt = 2⁻¹⁰, t_end = 0.25): P = 4: 3.4, 3.87,
    // 3.97; P = 6: 4.9, 5.76, 5.92; P = 8: 6.8, 7.66, 7.37. The finest order must reach
    // P − 0.65 and every order P − 1.3 (16² points at the coarsest level).
    let f = "problems/transport_periodic_2d.kpde";
    for p in [4usize, 6, 8] {
        let (_, o) = orders(f, p, 4.5, &[4, 5, 6, 7], "2^-10", "0.25");
        assert!(*o.last().unwrap() >= p as f64 - 0.65, "P = {p}: orders {o:?}");
        assert!(o.iter().all(|&v| v >= p as f64 - 1.3), "P = {p}: orders {o:?}");
    }
}

#[test]
fn the_stable_steps_symbol_maxima_lie_on_the_axes_for_reproducing_stencils() {
    // The stable step takes max_θ |S_d(θ)| along axis d only (stability::symbol_maxima). For
    // a corrected 2-D stencil the symbol is no longer exactly radial, so check the axis
    // maxima against a brute-force search over the whole (θ₁, θ₂) square.
    for (p, ratio) in [(4usize, 3.0), (5, 3.0), (6, 3.2), (6, 4.0), (8, 4.5)] {
        let k = Kernel::wendland(2, 2, 4).unwrap();
        let h = 2f64.powi(-6);
        let st = Stencil::build(&k, h, ratio * h, p).unwrap();
        let (s0, sg) = kpde::stability::symbol_maxima(&st);
        let n = 160;
        let (mut f0, mut fg) = (0.0f64, [0.0f64; 2]);
        for i in 0..=n {
            for j in 0..=2 * n {
                let th = [
                    std::f64::consts::PI * i as f64 / n as f64,
                    std::f64::consts::PI * (j as f64 / n as f64 - 1.0),
                ];
                let mut v = st.center();
                let mut g = [0.0; 2];
                for q in 0..st.pairs() {
                    let k = st.offset(q);
                    let ph = k[0] as f64 * th[0] + k[1] as f64 * th[1];
                    v += 2.0 * st.value_weight(q) * ph.cos();
                    for (d, gd) in g.iter_mut().enumerate() {
                        *gd += 2.0 * st.grad_weight(q)[d] * ph.sin();
                    }
                }
                f0 = f0.max(v.abs());
                for d in 0..2 {
                    fg[d] = fg[d].max(g[d].abs());
                }
            }
        }
        println!("P {p} eps/h {ratio}: value {s0} (search {f0}), gradient {sg:?} (search {fg:?})");
        assert!(
            f0 <= s0 * (1.0 + 1e-3),
            "P {p}: value symbol {f0} off the axis above {s0}"
        );
        for d in 0..2 {
            assert!(
                fg[d] <= sg[d] * (1.0 + 1e-3),
                "P {p} axis {d}: {} off the axis above {}",
                fg[d],
                sg[d]
            );
        }
    }
}

#[test]
fn the_command_line_refuses_impossible_reproducing_stencils_with_exit_2() {
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_kpde"))
            .args(["check", "problems/transport_periodic_1d.kpde"])
            .args(args)
            .output()
            .unwrap();
        (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    // Too few taps: the numbers and the largest P that works.
    let (code, err) = run(&["--set", "kernel.reproduce=8", "--eps", "4*2^-10"]);
    assert_eq!(code, Some(2), "{err}");
    for part in [
        "kernel.reproduce",
        "8 moment conditions",
        "only 7 taps",
        "reproduce = 7 is the largest",
    ] {
        assert!(err.contains(part), "{part}: {err}");
    }
    // Out of range, and not a whole number.
    let (code, err) = run(&["--set", "kernel.reproduce=99"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("reproduce = 99") && err.contains("1 … 16"), "{err}");
    let (code, err) = run(&["--set", "kernel.reproduce=1.5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("kernel.reproduce"), "{err}");
    // A workable one checks, and says what the correction did.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_kpde"))
        .args([
            "check",
            "problems/transport_periodic_1d.kpde",
            "--set",
            "kernel.reproduce=6",
            "--eps",
            "4*2^-10",
        ])
        .output()
        .unwrap();
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("reproduce     P = 6") && out.contains("condition number"),
        "{out}"
    );
}
