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

/// (dim, kernel, h, ε, P) of the cases: 1-D ε/h = 4 and 3.5, 2-D ε/h = 3 and 4, 3-D ε/h = 3.
fn cases() -> Vec<(Kernel, f64, f64, usize)> {
    vec![
        (
            Kernel::wendland(1, 2, 4).unwrap(),
            2f64.powi(-7),
            4.0 * 2f64.powi(-7),
            4,
        ),
        (
            Kernel::wendland(1, 2, 4).unwrap(),
            2f64.powi(-7),
            4.0 * 2f64.powi(-7),
            6,
        ),
        (Kernel::wendland(1, 2, 2).unwrap(), 0.01, 0.035, 7),
        (
            Kernel::wendland(1, 3, 4).unwrap(),
            2f64.powi(-9),
            6.0 * 2f64.powi(-9),
            8,
        ),
        (
            Kernel::wendland(2, 2, 4).unwrap(),
            2f64.powi(-5),
            3.0 * 2f64.powi(-5),
            5,
        ),
        (
            Kernel::wendland(2, 2, 4).unwrap(),
            2f64.powi(-5),
            3.2 * 2f64.powi(-5),
            6,
        ),
        (Kernel::wendland(2, 2, 2).unwrap(), 0.05, 0.2, 4),
        (
            Kernel::wendland(2, 2, 4).unwrap(),
            2f64.powi(-6),
            4.0 * 2f64.powi(-6),
            7,
        ),
        (
            Kernel::wendland(2, 3, 2).unwrap(),
            2f64.powi(-6),
            4.5 * 2f64.powi(-6),
            8,
        ),
        (Kernel::wendland(3, 2, 4).unwrap(), 0.1, 0.3, 4),
        (Kernel::wendland(3, 1, 2).unwrap(), 0.1, 0.3, 5),
    ]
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
                if e.set_isa(isa) == isa {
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
