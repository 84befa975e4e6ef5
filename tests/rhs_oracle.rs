//! The fast right-hand side against the naive O(N·window) loop, in 1, 2 and 3 dimensions.

mod common;

use common::SplitMix;
use kpde::grid::Grid;
use kpde::kernel::Kernel;
use kpde::rhs::{Flux, PointFlux, SemiDiscrete};
use kpde::stencil::{
    naive_convolution, piece_length, ConvolutionEngine, DirectEngine, DirectIsa, FftEngine, Needs, Stencil,
};
use std::sync::Arc;

/// A flux that reads everything, nonlinearly.
fn test_flux(dim: usize) -> Arc<dyn Flux> {
    Arc::new(PointFlux::new(dim, move |t: f64, x: &[f64], rho: f64, g: &[f64]| {
        let mut v = t * x[0] + rho * rho;
        for d in 0..x.len() {
            v += (d as f64 + 1.0) * g[d] * (x[d]).sin();
        }
        v
    }))
}

fn setup(dim: usize) -> (Grid, Kernel, f64) {
    match dim {
        1 => (
            Grid::new(&[-1.0], &[1.0], 0.01).unwrap(),
            Kernel::wendland(1, 2, 4).unwrap(),
            0.203,
        ),
        2 => (
            Grid::new(&[-1.0, -0.6], &[1.0, 0.8], 0.05).unwrap(),
            Kernel::wendland(2, 2, 6).unwrap(),
            0.31,
        ),
        3 => (
            Grid::new(&[-0.5, -0.4, -0.3], &[0.5, 0.6, 0.4], 0.08).unwrap(),
            Kernel::wendland(3, 1, 4).unwrap(),
            0.29,
        ),
        _ => unreachable!(),
    }
}

/// The setups of the direct engine's loop tests: `setup(1 … 3)`, whose 2-D stencil (m = 6)
/// takes the row loop, and a 2-D one narrow enough (m = 3) to keep the pair loop.
fn direct_setups() -> Vec<(Grid, Kernel, f64)> {
    let mut s: Vec<_> = (1..=3).map(setup).collect();
    let (grid, kernel, eps) = setup(2);
    let m = |eps: f64| Stencil::new(&kernel, grid.h(), eps).half_width();
    assert_eq!(
        (m(eps), m(0.17)),
        (6, 3),
        "one 2-D stencil on each side of the row loop's threshold"
    );
    s.push((grid, kernel, 0.17));
    s
}

fn random_state(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix(seed);
    (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

fn max_rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

#[test]
fn skipping_empty_windows_changes_nothing() {
    // Supports cut along the first axis (whole rows empty) and along the last axis (rows
    // non-zero only in part of their columns, which the skip trims per row).
    type Support = fn(&[f64]) -> bool;
    let cuts: [Support; 2] = [
        |x| x[0] <= -0.1,
        |x| {
            let l = x[x.len() - 1];
            l > -0.3 && l < 0.1 && x[0] < 0.4
        },
    ];
    for (dim, cut) in (1..=3).flat_map(|d| cuts.iter().map(move |c| (d, c))) {
        let (grid, kernel, eps) = setup(dim);
        // A state with compact support (most windows empty) and an isolated spike.
        let n = grid.len();
        let mut rho = random_state(n, 23 + dim as u64);
        let mut x = vec![0.0; dim];
        for (i, v) in rho.iter_mut().enumerate() {
            grid.point(i, &mut x);
            if !cut(&x) && i != n - 1 {
                *v = 0.0;
            }
        }
        let st = Stencil::new(&kernel, grid.h(), eps);
        let mut out = Vec::new();
        for skip in [true, false] {
            let mut eng = DirectEngine::new(&grid, &st);
            eng.set_skip_empty(skip);
            let mut v = vec![1.0; n];
            let mut g = vec![1.0; dim * n];
            eng.apply(&rho, &Needs::all(dim), &mut v, &mut g);
            out.push((v, g));
        }
        // Identical (== treats the skipped +0 and a computed −0 alike).
        assert!(
            out[0].0.iter().zip(&out[1].0).all(|(a, b)| a == b),
            "dim {dim}: values differ"
        );
        assert!(
            out[0].1.iter().zip(&out[1].1).all(|(a, b)| a == b),
            "dim {dim}: gradients differ"
        );
        let (nv, _) = naive_convolution(&grid, &kernel, eps, &rho);
        assert!(max_rel_diff(&out[0].0, &nv) < 1e-12, "dim {dim}");
        let zeros = out[0].0.iter().filter(|&&v| v == 0.0).count();
        assert!(
            zeros > n / 10,
            "dim {dim}: the test must have empty windows ({zeros} of {n})"
        );
    }
}

#[test]
fn kept_output_buffers_give_what_fresh_ones_do() {
    // An engine told that its caller keeps the output buffers leaves outputs that were zero
    // and stay zero unwritten. Over states whose supports move, shrink, grow and vanish, with
    // the needs changing once, every output must be bitwise what a fresh engine writes into
    // NaN-filled buffers; and `done`'s live range must only ever exclude exact zeros.
    for dim in 1..=3 {
        let (grid, kernel, eps) = setup(dim);
        let st = Stencil::new(&kernel, grid.h(), eps);
        let n = grid.len();
        let full = random_state(n, 91 + dim as u64);
        let mut x = vec![0.0; dim];
        // Supports: an interval of the last coordinate, then of the first, centred at c.
        let state = |c: f64, axis: usize, w: f64| -> Vec<f64> {
            let mut x = vec![0.0; dim];
            (0..n)
                .map(|i| {
                    grid.point(i, &mut x);
                    if (x[axis] - c).abs() < w {
                        full[i]
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        let last = dim - 1;
        let states = [
            state(-0.2, last, 0.3),
            state(0.1, last, 0.3),  // moved
            state(0.1, last, 0.1),  // shrunk
            state(0.0, 0, 0.2),     // other axis
            vec![0.0; n],           // nothing
            state(0.0, 0, 0.2),     // back
            full.clone(),           // everywhere
            state(0.3, last, 0.15), // small again
        ];
        let all = Needs::all(dim);
        let grad_only = Needs {
            values: false,
            grad: vec![true; dim],
        };
        let values_only = Needs {
            values: true,
            grad: vec![false; dim],
        };
        let last_axis = Needs {
            values: true,
            grad: (0..dim).map(|d| d == dim - 1).collect(),
        };
        // The needs change between calls as a Runge–Kutta step's do when only its first
        // stage is observed (values and gradients, then gradients only), and otherwise: each
        // buffer's record must follow the calls that write that buffer.
        let needs_of = [
            &all,
            &grad_only,
            &grad_only,
            &all,
            &values_only,
            &grad_only,
            &last_axis,
            &all,
        ];
        let mut kept = DirectEngine::new(&grid, &st);
        kept.keep_outputs();
        let (mut kv, mut kg) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
        let mut excluded = 0usize;
        for (k, rho) in states.iter().enumerate() {
            let needs = needs_of[k];
            let bad = std::sync::atomic::AtomicUsize::new(0);
            let out = std::sync::atomic::AtomicUsize::new(0);
            let done = |start: usize, vals: &[f64], grads: &[&[f64]], live: std::ops::Range<usize>| {
                for j in (0..vals.len()).filter(|j| !live.contains(j)) {
                    out.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let zero = (!needs.values || vals[j] == 0.0)
                        && grads.iter().zip(&needs.grad).all(|(g, &want)| !want || g[j] == 0.0);
                    if !zero {
                        bad.fetch_add(start + j + 1, std::sync::atomic::Ordering::Relaxed);
                    }
                }
            };
            kept.apply_then(rho, needs, &mut kv, &mut kg, &done);
            assert_eq!(
                bad.into_inner(),
                0,
                "dim {dim} state {k}: a non-zero output outside the live range"
            );
            excluded += out.into_inner();
            let mut fresh = DirectEngine::new(&grid, &st);
            let (mut fv, mut fg) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
            fresh.apply(rho, needs, &mut fv, &mut fg);
            if needs.values {
                assert!(
                    kv.iter().zip(&fv).all(|(a, b)| a.to_bits() == b.to_bits()),
                    "dim {dim} state {k}: values differ"
                );
            }
            for d in (0..dim).filter(|&d| needs.grad[d]) {
                let (a, b) = (&kg[d * n..(d + 1) * n], &fg[d * n..(d + 1) * n]);
                assert!(
                    a.iter().zip(b).all(|(a, b)| a.to_bits() == b.to_bits()),
                    "dim {dim} state {k}: gradient {d} differs"
                );
            }
        }
        assert!(
            excluded > n,
            "dim {dim}: the live ranges excluded only {excluded} outputs"
        );

        // The record is used (so the comparison above is not vacuous): break the promise by
        // writing into an output that is zero and stays zero, and the engine leaves it.
        let zero_state = state(0.3, last, 0.15);
        kept.apply(&zero_state, &all, &mut kv, &mut kg);
        let i = kv.iter().position(|&v| v == 0.0).expect("a zero output");
        grid.point(i, &mut x);
        kv[i] = 7.0;
        kept.apply(&zero_state, &all, &mut kv, &mut kg);
        assert_eq!(kv[i], 7.0, "dim {dim}: the kept engine rewrote a known zero at {x:?}");
    }
}

#[test]
fn outputs_handed_on_only_are_those_of_the_buffers_and_leave_the_buffers_alone() {
    // With `hand_on_only(true)` the 2-D row loop computes into scratch of its own: `done`
    // must see bitwise what a fresh engine writes into its buffers, for every instruction
    // set, segment length and request, with supports that move and vanish; the caller's
    // buffers (and the engine's records of them, with kept outputs) must stay as they
    // were, so that a later buffered call still writes exactly the fresh engine's outputs.
    let mut untouched = 0;
    for (grid, kernel, eps) in direct_setups() {
        let dim = grid.dim();
        let n = grid.len();
        let st = Stencil::new(&kernel, grid.h(), eps);
        let full = random_state(n, 311 + dim as u64);
        let mut x = vec![0.0; dim];
        let mut band = |c: f64, w: f64| -> Vec<f64> {
            (0..n)
                .map(|i| {
                    grid.point(i, &mut x);
                    if (x[dim - 1] - c).abs() < w && (x[0] + 0.2).abs() < 0.5 {
                        full[i]
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        let grad_only = Needs {
            values: false,
            grad: vec![true; dim],
        };
        let first_axis = Needs {
            values: false,
            grad: (0..dim).map(|d| d == 0).collect(),
        };
        // (state, needs, handed on only): a Runge–Kutta step's pattern and others.
        let calls: [(Vec<f64>, &Needs, bool); 7] = [
            (band(-0.2, 0.3), &Needs::all(dim), false),
            (band(-0.1, 0.3), &grad_only, true),
            (band(0.0, 0.2), &grad_only, true),
            (vec![0.0; n], &first_axis, true),
            (band(0.1, 0.3), &Needs::all(dim), false),
            (full.clone(), &Needs::all(dim), true),
            (band(0.3, 0.1), &grad_only, false),
        ];
        for isa in [DirectIsa::Scalar, DirectIsa::Avx2, DirectIsa::Avx512] {
            for segment in [None, Some(7)] {
                let mut eng = DirectEngine::new(&grid, &st);
                if eng.set_isa(isa) != isa && !common::isa_runs(&format!("{isa:?}").to_lowercase(), false) {
                    continue; // not on this CPU
                }
                if let Some(s) = segment {
                    eng.set_segment(s);
                }
                eng.keep_outputs();
                let (mut kv, mut kg) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
                for (k, (rho, needs, only)) in calls.iter().enumerate() {
                    let what = format!(
                        "dim {dim}, m {}, {isa:?}, segment {segment:?}, call {k}",
                        st.half_width()
                    );
                    let mut fresh = DirectEngine::new(&grid, &st);
                    fresh.set_isa(isa);
                    let (mut fv, mut fg) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
                    fresh.apply(rho, needs, &mut fv, &mut fg);
                    let (before_v, before_g) = (kv.clone(), kg.clone());
                    let wrong = std::sync::atomic::AtomicUsize::new(0);
                    let seen = std::sync::atomic::AtomicUsize::new(0);
                    let done = |start: usize, vals: &[f64], grads: &[&[f64]], _live: std::ops::Range<usize>| {
                        seen.fetch_add(vals.len(), std::sync::atomic::Ordering::Relaxed);
                        for j in 0..vals.len() {
                            let i = start + j;
                            let mut same = !needs.values || vals[j].to_bits() == fv[i].to_bits();
                            for d in (0..dim).filter(|&d| needs.grad[d]) {
                                same &= grads[d][j].to_bits() == fg[d * n + i].to_bits();
                            }
                            if !same {
                                wrong.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            }
                        }
                    };
                    eng.hand_on_only(*only);
                    eng.apply_then(rho, needs, &mut kv, &mut kg, &done);
                    assert_eq!(seen.into_inner(), n, "{what}: every output handed on once");
                    assert_eq!(wrong.into_inner(), 0, "{what}: outputs handed on differ");
                    let bits = |a: &[f64]| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    // The row loop (2-D from m = 5) leaves them alone; other loops may write.
                    if *only && dim == 2 && st.half_width() >= 5 {
                        assert!(
                            bits(&kv) == bits(&before_v) && bits(&kg) == bits(&before_g),
                            "{what}: the buffers changed"
                        );
                        untouched += 1;
                    }
                    if !*only {
                        assert!(
                            (!needs.values || bits(&kv) == bits(&fv))
                                && (0..dim)
                                    .filter(|&d| needs.grad[d])
                                    .all(|d| bits(&kg[d * n..(d + 1) * n]) == bits(&fg[d * n..(d + 1) * n])),
                            "{what}: the buffers differ from a fresh engine's"
                        );
                    }
                }
            }
        }
    }
    // Not vacuous: the row loop's setup ran its handed-on calls (three per engine).
    assert!(untouched >= 3, "only {untouched} calls of the row loop were checked");
}

#[test]
fn fft_engine_equals_naive_loop_in_1_2_3_d() {
    for dim in 1..=3 {
        let (grid, kernel, eps) = setup(dim);
        let rho = random_state(grid.len(), 11 + dim as u64);
        let (nv, ng) = naive_convolution(&grid, &kernel, eps, &rho);
        let st = Stencil::new(&kernel, grid.h(), eps);
        let mut eng = FftEngine::new(&grid, &st);
        let n = grid.len();
        let mut v = vec![0.0; n];
        let mut g = vec![0.0; dim * n];
        eng.apply(&rho, &Needs::all(dim), &mut v, &mut g);
        // Rounding of the transforms: ~1e-16 × log L relative to the largest output.
        assert!(
            max_rel_diff(&v, &nv) < 1e-12,
            "dim {dim}: values {:e}",
            max_rel_diff(&v, &nv)
        );
        for d in 0..dim {
            let e = max_rel_diff(&g[d * n..(d + 1) * n], &ng[d * n..(d + 1) * n]);
            assert!(e < 1e-12, "dim {dim}: grad {d} {e:e}");
        }
        // Only the requested outputs are written.
        let mut needs = Needs::none(dim);
        needs.grad[dim - 1] = true;
        let mut v2 = vec![7.0; n];
        let mut g2 = vec![7.0; dim * n];
        eng.apply(&rho, &needs, &mut v2, &mut g2);
        assert!(v2.iter().all(|&x| x == 7.0));
        assert!(g2[..(dim - 1) * n].iter().all(|&x| x == 7.0));
        assert_eq!(&g2[(dim - 1) * n..], &g[(dim - 1) * n..]);
        // And the values alone are those of the call with everything: in 1-D that call runs
        // its two inverse transforms side by side, this one a single transform.
        let mut needs = Needs::none(dim);
        needs.values = true;
        let mut v4 = vec![7.0; n];
        let mut g4 = vec![7.0; dim * n];
        eng.apply(&rho, &needs, &mut v4, &mut g4);
        assert_eq!(v4, v, "dim {dim}: values alone");
        assert!(g4.iter().all(|&x| x == 7.0));
        // The engine's buffers hold the last call's transforms (and, pruned, stale lines
        // outside the grid's box): a second state must not see any of them.
        let rho3 = random_state(n, 97 + dim as u64);
        let (nv3, ng3) = naive_convolution(&grid, &kernel, eps, &rho3);
        eng.apply(&rho3, &Needs::all(dim), &mut v, &mut g);
        assert!(max_rel_diff(&v, &nv3) < 1e-12, "dim {dim}: second state, values");
        assert!(max_rel_diff(&g, &ng3) < 1e-12, "dim {dim}: second state, gradient");
    }
}

#[test]
fn fft_pieces_of_long_lines_equal_the_naive_loop() {
    // Lines longer than one piece's transform, zero and periodic, two half-widths (pieces
    // of 4096 and 8192 points); full random states and compact ones (middle, both ends,
    // nothing), with and without the skip, every subset of the outputs.
    use kpde::grid::Boundary::{Periodic, Zero};
    let kernel = Kernel::wendland(1, 2, 4).unwrap();
    let h = 1e-4;
    for boundary in [Zero, Periodic] {
        let grid = Grid::with_boundary(&[-1.0], &[1.0], h, &[boundary]).unwrap();
        let n = grid.len();
        for eps in [8.5 * h, 200.5 * h] {
            let st = Stencil::new(&kernel, h, eps);
            let m = st.half_width();
            assert!(n > 2 * piece_length(m), "the line takes several pieces");
            let full = random_state(n, 5 + m as u64);
            let keep = |r: std::ops::Range<usize>| -> Vec<f64> {
                (0..n)
                    .map(|i| {
                        if r.contains(&i) || i + r.start == 0 {
                            full[i]
                        } else {
                            0.0
                        }
                    })
                    .collect()
            };
            let mut ends = keep(0..40);
            ends[n - 30..].copy_from_slice(&full[n - 30..]);
            let states = [full.clone(), keep(9000..9100), ends, vec![0.0; n]];
            for (k, rho) in states.iter().enumerate() {
                let (nv, ng) = naive_convolution(&grid, &kernel, eps, rho);
                for skip in [true, false] {
                    for (values, grad) in [(true, true), (true, false), (false, true)] {
                        let mut eng = FftEngine::new(&grid, &st);
                        eng.set_skip_empty(skip);
                        let needs = Needs {
                            values,
                            grad: vec![grad],
                        };
                        let mut v = vec![7.0; n];
                        let mut g = vec![7.0; n];
                        eng.apply(rho, &needs, &mut v, &mut g);
                        let what = format!("{boundary:?} m {m} state {k} skip {skip} needs ({values}, {grad})");
                        for (want, got, want_ref) in [(values, &v, &nv), (grad, &g, &ng)] {
                            if !want {
                                assert!(
                                    got.iter().all(|&x| x == 7.0),
                                    "{what}: an output not asked for was written"
                                );
                                continue;
                            }
                            // Rounding of the transforms only.
                            let d = if want_ref.iter().all(|&x| x == 0.0) {
                                got.iter().fold(0.0f64, |a, x| a.max(x.abs()))
                            } else {
                                max_rel_diff(got, want_ref)
                            };
                            assert!(d < 1e-12, "{what}: {d:e}");
                            if skip && boundary == Zero {
                                // Where no input is within m, the exact sum is zero, and
                                // so is the skipped output.
                                for (i, &x) in got.iter().enumerate() {
                                    let lo = i.saturating_sub(m);
                                    let hi = (i + m).min(n - 1);
                                    if rho[lo..=hi].iter().all(|&x| x == 0.0) {
                                        assert_eq!(x, 0.0, "{what}: output {i}");
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn direct_engine_equals_naive_loop_scalar_avx2_and_avx512() {
    for (grid, kernel, eps) in direct_setups() {
        let dim = grid.dim();
        let rho = random_state(grid.len(), 7 + dim as u64);
        let (nv, ng) = naive_convolution(&grid, &kernel, eps, &rho);
        let st = Stencil::new(&kernel, grid.h(), eps);
        assert!(st.half_width() >= 3, "the test must exercise a real stencil");
        let mut fused: Vec<(DirectIsa, Vec<f64>, Vec<f64>)> = Vec::new();
        for isa in [DirectIsa::Scalar, DirectIsa::Avx2, DirectIsa::Avx512] {
            let mut eng = DirectEngine::new(&grid, &st);
            if eng.set_isa(isa) != isa && !common::isa_runs(&format!("{isa:?}").to_lowercase(), false) {
                continue; // not on this CPU
            }
            let fma = isa != DirectIsa::Scalar;
            let mut v = vec![0.0; grid.len()];
            let mut g = vec![0.0; dim * grid.len()];
            eng.apply(&rho, &Needs::all(dim), &mut v, &mut g);
            // The work-item length changes no bit either (odd, to leave short tails).
            let mut short = DirectEngine::new(&grid, &st);
            short.set_isa(isa);
            short.set_segment(37);
            let (mut v2, mut g2) = (vec![0.0; grid.len()], vec![0.0; dim * grid.len()]);
            short.apply(&rho, &Needs::all(dim), &mut v2, &mut g2);
            let bits = |a: &[f64]| a.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert!(
                bits(&v2) == bits(&v) && bits(&g2) == bits(&g),
                "dim {dim} {isa:?}: segment 37 differs"
            );
            if fma {
                // The AVX2 and AVX-512 builds do the same operations: the same bits.
                if let Some((first, v0, g0)) = fused.first() {
                    let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(
                        same(&v, v0) && same(&g, g0),
                        "dim {dim}: {isa:?} differs from {first:?}"
                    );
                }
                fused.push((isa, v.clone(), g.clone()));
            }
            assert!(
                max_rel_diff(&v, &nv) < 1e-12,
                "dim {dim} {isa:?}: values {:e}",
                max_rel_diff(&v, &nv)
            );
            for d in 0..dim {
                let n = grid.len();
                let e = max_rel_diff(&g[d * n..(d + 1) * n], &ng[d * n..(d + 1) * n]);
                assert!(e < 1e-12, "dim {dim} {isa:?}: grad {d} {e:e}");
            }
        }
    }
}

#[test]
fn every_subset_of_outputs_is_bitwise_that_component_of_the_full_call() {
    // The direct engine computes only the requested components (the value, some gradient
    // axes), each with its own blocks and accumulators. Every subset must give, bitwise, the
    // components of the call that computes all of them, on every code path and with short
    // work items (tails of 4 and of single outputs), and leave the others unwritten.
    for (grid, kernel, eps) in direct_setups() {
        let dim = grid.dim();
        let rho = random_state(grid.len(), 41 + dim as u64);
        let st = Stencil::new(&kernel, grid.h(), eps);
        let n = grid.len();
        let bits = |a: &[f64]| a.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for isa in [DirectIsa::Scalar, DirectIsa::Avx2, DirectIsa::Avx512] {
            for segment in [512, 37, 6] {
                let engine = || {
                    let mut e = DirectEngine::new(&grid, &st);
                    e.set_isa(isa);
                    e.set_segment(segment);
                    e
                };
                let (mut fv, mut fg) = (vec![0.0; n], vec![0.0; dim * n]);
                engine().apply(&rho, &Needs::all(dim), &mut fv, &mut fg);
                for mask in 1..(1u32 << (dim + 1)) {
                    let needs = Needs {
                        values: mask & 1 != 0,
                        grad: (0..dim).map(|d| mask >> (d + 1) & 1 != 0).collect(),
                    };
                    let mut eng = engine();
                    let (mut v, mut g) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
                    // Twice: the packed weights of a subset are made once and then reused.
                    for _ in 0..2 {
                        eng.apply(&rho, &needs, &mut v, &mut g);
                    }
                    let what = format!("dim {dim} {:?} segment {segment} needs {needs:?}", eng.isa());
                    if needs.values {
                        assert!(bits(&v) == bits(&fv), "{what}: values differ");
                    } else {
                        assert!(v.iter().all(|x| x.is_nan()), "{what}: values written");
                    }
                    for d in 0..dim {
                        let (a, b) = (&g[d * n..(d + 1) * n], &fg[d * n..(d + 1) * n]);
                        if needs.grad[d] {
                            assert!(bits(a) == bits(b), "{what}: gradient {d} differs");
                        } else {
                            assert!(a.iter().all(|x| x.is_nan()), "{what}: gradient {d} written");
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn only_requested_outputs_are_written() {
    let (grid, kernel, eps) = setup(2);
    let rho = random_state(grid.len(), 3);
    let st = Stencil::new(&kernel, grid.h(), eps);
    let mut eng = DirectEngine::new(&grid, &st);
    let n = grid.len();
    let mut v = vec![f64::NAN; n];
    let mut g = vec![f64::NAN; 2 * n];
    let needs = Needs {
        values: false,
        grad: vec![false, true],
    };
    eng.apply(&rho, &needs, &mut v, &mut g);
    assert!(v.iter().all(|x| x.is_nan()));
    assert!(g[..n].iter().all(|x| x.is_nan()));
    let (_, ng) = naive_convolution(&grid, &kernel, eps, &rho);
    assert!(max_rel_diff(&g[n..], &ng[n..]) < 1e-12);
}

#[test]
fn semi_discrete_rhs_equals_naive_reference_in_1_2_3_d() {
    for dim in 1..=3 {
        let (grid, kernel, eps) = setup(dim);
        let n = grid.len();
        let rho = random_state(n, 11 * dim as u64);
        let flux = test_flux(dim);
        let t = 0.37;
        // Reference: naive convolutions, then f point by point.
        let (nv, ng) = naive_convolution(&grid, &kernel, eps, &rho);
        let mut expected = vec![0.0; n];
        let mut x = vec![0.0; dim];
        for i in 0..n {
            grid.point(i, &mut x);
            let g: Vec<f64> = (0..dim).map(|d| ng[d * n + i]).collect();
            let rho_i = nv[i];
            let mut v = t * x[0] + rho_i * rho_i;
            for d in 0..dim {
                v += (d as f64 + 1.0) * g[d] * x[d].sin();
            }
            expected[i] = -v;
        }
        let mut semi = SemiDiscrete::new(grid.clone(), &kernel, eps, flux.clone());
        let mut out = vec![0.0; n];
        semi.rhs_into(t, &rho, &mut out);
        let e = max_rel_diff(&out, &expected);
        assert!(
            e < 1e-12,
            "dim {dim}: parallel RHS differs from the naive loop by {e:e}"
        );

        // One thread and two threads give bitwise the same result.
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let mut o1 = vec![0.0; n];
        let mut o2 = vec![0.0; n];
        let mut s1 = SemiDiscrete::new(grid.clone(), &kernel, eps, flux.clone());
        let mut s2 = SemiDiscrete::new(grid.clone(), &kernel, eps, flux.clone());
        one.install(|| s1.rhs_into(t, &rho, &mut o1));
        two.install(|| s2.rhs_into(t, &rho, &mut o2));
        assert!(
            o1.iter().zip(&o2).all(|(a, b)| a.to_bits() == b.to_bits()),
            "dim {dim}: thread count changed the result"
        );
    }
}

#[test]
fn output_sets_compute_exactly_their_boxes() {
    // Two disjoint sets of boxes (one of them several boxes, one reaching the grid's edge);
    // a selected set writes its points with the values of the full computation, bitwise, and
    // leaves every other point alone; done() sees each of its points once.
    for dim in 1..=3 {
        let (grid, kernel, eps) = setup(dim);
        let n = grid.len();
        let shape = grid.shape().to_vec();
        let rho = random_state(n, 41 + dim as u64);
        let st = Stencil::new(&kernel, grid.h(), eps);
        let needs = Needs::all(dim);
        let mut full = DirectEngine::new(&grid, &st);
        let (mut fv, mut fg) = (vec![0.0; n], vec![0.0; dim * n]);
        full.apply(&rho, &needs, &mut fv, &mut fg);

        let mid: Vec<usize> = shape.iter().map(|s| s / 3).collect();
        let rest: Vec<usize> = shape.iter().zip(&mid).map(|(s, m)| s - m).collect();
        let first = vec![(vec![0; dim], mid.clone())];
        let mut second = vec![(mid.clone(), rest.clone())];
        if dim > 1 {
            // A thin slab on the last axis as well.
            let mut lo = vec![0; dim];
            let mut sh = mid.clone();
            lo[dim - 1] = mid[dim - 1];
            sh[dim - 1] = 1;
            second.push((lo, sh));
        }
        let mut eng = DirectEngine::new(&grid, &st);
        assert!(eng.set_output_sets(vec![first.clone(), second.clone()]));
        for (k, set) in [first, second].iter().enumerate() {
            let mut inside = vec![false; n];
            for (lo, sh) in set {
                let mut idx = vec![0usize; dim];
                'pts: loop {
                    let flat = (0..dim).fold(0, |a, d| a * shape[d] + lo[d] + idx[d]);
                    inside[flat] = true;
                    for d in (0..dim).rev() {
                        idx[d] += 1;
                        if idx[d] < sh[d] {
                            continue 'pts;
                        }
                        idx[d] = 0;
                    }
                    break;
                }
            }
            eng.select_output_set(Some(k));
            let (mut v, mut g) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
            let seen: Vec<std::sync::atomic::AtomicUsize> = (0..n).map(|_| Default::default()).collect();
            let done = |start: usize, vals: &[f64], _: &[&[f64]], _: std::ops::Range<usize>| {
                for c in &seen[start..start + vals.len()] {
                    c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            };
            eng.apply_then(&rho, &needs, &mut v, &mut g, &done);
            for i in 0..n {
                let count = seen[i].load(std::sync::atomic::Ordering::Relaxed);
                if inside[i] {
                    assert_eq!(v[i].to_bits(), fv[i].to_bits(), "dim {dim} set {k} point {i}");
                    for d in 0..dim {
                        assert_eq!(g[d * n + i].to_bits(), fg[d * n + i].to_bits());
                    }
                    assert_eq!(count, 1, "dim {dim} set {k} point {i}");
                } else {
                    assert!(v[i].is_nan() && (0..dim).all(|d| g[d * n + i].is_nan()));
                    assert_eq!(count, 0, "dim {dim} set {k} point {i}");
                }
            }
        }
        // Back to everything.
        eng.select_output_set(None);
        let (mut v, mut g) = (vec![f64::NAN; n], vec![f64::NAN; dim * n]);
        eng.apply(&rho, &needs, &mut v, &mut g);
        assert!(v.iter().zip(&fv).all(|(a, b)| a.to_bits() == b.to_bits()));
    }
}

#[test]
fn long_lines_are_filled_in_parallel_pieces_without_changing_anything() {
    // A 1-D line longer than the pieces the padded copy is split into (8192 values): the
    // non-zero range found piece by piece must be the whole line's (support across piece
    // boundaries, a spike far away), so the skip still only skips empty windows.
    let grid = Grid::new(&[-1.0], &[1.0], 5e-5).unwrap();
    let kernel = Kernel::wendland(1, 2, 4).unwrap();
    let eps = 0.002;
    let n = grid.len();
    assert!(n > 4 * 8192);
    let mut rho = random_state(n, 77);
    let mut x = [0.0];
    for (i, v) in rho.iter_mut().enumerate() {
        grid.point(i, &mut x);
        if !(-0.3..0.2).contains(&x[0]) && i != n - 3 {
            *v = 0.0;
        }
    }
    let st = Stencil::new(&kernel, grid.h(), eps);
    let mut out = Vec::new();
    for skip in [true, false] {
        let mut eng = DirectEngine::new(&grid, &st);
        eng.set_skip_empty(skip);
        let (mut v, mut g) = (vec![1.0; n], vec![1.0; n]);
        eng.apply(&rho, &Needs::all(1), &mut v, &mut g);
        out.push((v, g));
    }
    assert!(out[0].0.iter().zip(&out[1].0).all(|(a, b)| a == b));
    assert!(out[0].1.iter().zip(&out[1].1).all(|(a, b)| a == b));
    let (nv, ng) = naive_convolution(&grid, &kernel, eps, &rho);
    assert!(max_rel_diff(&out[0].0, &nv) < 1e-12);
    assert!(max_rel_diff(&out[0].1, &ng) < 1e-12);
    // The spike's neighbourhood is computed, the gap before it is not.
    assert!(out[0].0[n - 3] != 0.0 && out[0].0[n - 200] == 0.0);
}

#[test]
fn blocks_with_zero_inputs_skip_f_only_where_f_vanishes() {
    use kpde::problem::load::{load_file, load_str, Overrides};
    use kpde::rhs::Engine;
    let semi_of = |l: &kpde::problem::load::Loaded| {
        let grid = l.problem.grid(l.h).unwrap();
        SemiDiscrete::with_engine(grid, &l.kernel, l.eps, l.problem.flux.clone(), Engine::Direct)
    };
    // P1: f = −y ρ_x + x ρ_y vanishes with its inputs; the initial bump covers 5 % of the box.
    let p1 = load_file(
        std::path::Path::new("problems/transport_rotation_2d.kpde"),
        &Overrides::default(),
    )
    .unwrap();
    let mut semi = semi_of(&p1);
    assert!(semi.skips_zero_blocks());
    let n = semi.grid().len();
    let coords = semi.coordinates().to_vec();
    let mut rho = vec![0.0; n];
    p1.problem
        .initial
        .eval_block(0.0, kpde::rhs::Fields::new(&coords, n, 0, n), &mut rho);
    let mut with = vec![f64::NAN; n];
    semi.rhs_into(0.3, &rho, &mut with);
    semi.set_skip_empty(false);
    assert!(!semi.skips_zero_blocks());
    let mut without = vec![f64::NAN; n];
    semi.rhs_into(0.3, &rho, &mut without);
    // Equal (== takes a skipped +0 and an evaluated −0 alike), and the test is not vacuous.
    assert!(with.iter().zip(&without).all(|(a, b)| a == b));
    assert!(with.iter().filter(|&&v| v == 0.0).count() > n / 2);
    // f = 0.5|∇ρ|² − g(t, x, y) does not vanish; ln(ρ)·ρ simplifies to 0 with ρ = 0 but is
    // NaN there, which the check on the grid catches.
    let hj = load_file(
        std::path::Path::new("problems/hamilton_jacobi_2d.kpde"),
        &Overrides::default(),
    )
    .unwrap();
    assert!(!semi_of(&hj).skips_zero_blocks());
    let text = std::fs::read_to_string("problems/transport_rotation_2d.kpde")
        .unwrap()
        .replace(
            "f       = \"-y*rho_x + x*rho_y\"",
            "f       = \"-y*rho_x + x*rho_y + ln(rho)*rho\"",
        );
    assert!(text.contains("ln(rho)*rho"));
    let lnp = load_str(&text, "ln.kpde", &Overrides::default()).unwrap();
    assert!(!semi_of(&lnp).skips_zero_blocks());
}

/// Grids with periodic axes (box lengths whole multiples of h) and their kernels.
fn periodic_setups() -> Vec<(Grid, Kernel, f64)> {
    use kpde::grid::Boundary::{Periodic as P, Zero as Z};
    let g = |lo: &[f64], hi: &[f64], h: f64, b: &[kpde::grid::Boundary]| Grid::with_boundary(lo, hi, h, b).unwrap();
    vec![
        (
            g(&[-1.0], &[1.0], 0.01, &[P]),
            Kernel::wendland(1, 2, 4).unwrap(),
            0.203,
        ),
        (
            g(&[-1.0, -0.6], &[1.0, 0.8], 0.05, &[P, Z]),
            Kernel::wendland(2, 2, 6).unwrap(),
            0.31,
        ),
        (
            g(&[-1.0, -0.6], &[1.0, 0.8], 0.05, &[Z, P]),
            Kernel::wendland(2, 2, 6).unwrap(),
            0.31,
        ),
        (
            g(&[-1.0, -0.6], &[1.0, 0.8], 0.05, &[P, P]),
            Kernel::wendland(2, 2, 6).unwrap(),
            0.31,
        ),
        (
            g(&[-0.48, -0.4, -0.32], &[0.48, 0.56, 0.4], 0.08, &[P, Z, P]),
            Kernel::wendland(3, 1, 4).unwrap(),
            0.29,
        ),
        (
            g(&[-0.48, -0.4, -0.32], &[0.48, 0.56, 0.4], 0.08, &[P, P, P]),
            Kernel::wendland(3, 1, 4).unwrap(),
            0.29,
        ),
    ]
}

#[test]
fn periodic_oracle_equals_the_zero_oracle_on_a_tiled_grid() {
    // Independent check of the periodic naive loop: on a zero grid three periods long
    // along the periodic axis, holding the state three times, the middle period's
    // convolution is the periodic one (the stencil is shorter than a period).
    for (grid, kernel, eps) in periodic_setups().into_iter().filter(|(g, _, _)| g.dim() <= 2) {
        let dim = grid.dim();
        let a = (0..dim).find(|&d| grid.periodic(d)).unwrap();
        if (0..dim).filter(|&d| grid.periodic(d)).count() > 1 {
            continue;
        }
        let rho = random_state(grid.len(), 5);
        let (pv, pg) = naive_convolution(&grid, &kernel, eps, &rho);
        let h = grid.h();
        let n = grid.shape()[a];
        let period = n as f64 * h;
        let lower: Vec<f64> = (0..dim)
            .map(|d| grid.coord(d, 0) - if d == a { period } else { 0.0 })
            .collect();
        let upper: Vec<f64> = (0..dim)
            .map(|d| grid.coord(d, grid.shape()[d] - 1) + if d == a { period } else { 0.0 })
            .collect();
        let big = Grid::new(&lower, &upper, h).unwrap();
        assert_eq!(big.shape()[a], 3 * n);
        let mut tiled = vec![0.0; big.len()];
        let mut ix = vec![0usize; dim];
        for (p, v) in tiled.iter_mut().enumerate() {
            big.unflatten(p, &mut ix);
            ix[a] %= n;
            *v = rho[(0..dim).map(|d| ix[d] * grid.strides()[d]).sum::<usize>()];
        }
        let (zv, zg) = naive_convolution(&big, &kernel, eps, &tiled);
        let (nb, np) = (big.len(), grid.len());
        for p in 0..np {
            grid.unflatten(p, &mut ix);
            ix[a] += n;
            let q: usize = (0..dim).map(|d| ix[d] * big.strides()[d]).sum();
            approx::assert_abs_diff_eq!(pv[p], zv[q], epsilon = 1e-12);
            for d in 0..dim {
                approx::assert_abs_diff_eq!(pg[d * np + p], zg[d * nb + q], epsilon = 1e-10);
            }
        }
    }
}

#[test]
fn engines_wrap_around_periodic_axes_as_the_oracle_does() {
    for (grid, kernel, eps) in periodic_setups() {
        let dim = grid.dim();
        let n = grid.len();
        let st = Stencil::new(&kernel, grid.h(), eps);
        // A random state, and states with compact supports at the start, at the end and on
        // both sides of the seam of each periodic axis (the skip must keep the windows that
        // read them across the seam).
        let full = random_state(n, 41 + dim as u64);
        let mut states = vec![full.clone()];
        let mut ix = vec![0usize; dim];
        for a in (0..dim).filter(|&d| grid.periodic(d)) {
            let na = grid.shape()[a];
            let keeps: [&dyn Fn(usize) -> bool; 3] = [&|i| i <= 2, &|i| i + 3 >= na, &|i| i <= 2 || i + 3 >= na];
            for keep in keeps {
                let mut s = full.clone();
                for (p, v) in s.iter_mut().enumerate() {
                    grid.unflatten(p, &mut ix);
                    if !keep(ix[a]) {
                        *v = 0.0;
                    }
                }
                states.push(s);
            }
        }
        for rho in &states {
            let (nv, ng) = naive_convolution(&grid, &kernel, eps, rho);
            let mut outs = Vec::new();
            for (fma, skip) in [(true, true), (false, true), (true, false)] {
                let mut eng = DirectEngine::new(&grid, &st);
                eng.set_fma(fma);
                eng.set_skip_empty(skip);
                let mut v = vec![7.0; n];
                let mut g = vec![7.0; dim * n];
                eng.apply(rho, &Needs::all(dim), &mut v, &mut g);
                outs.push((format!("direct fma={fma} skip={skip}"), v, g));
            }
            let mut eng = FftEngine::new(&grid, &st);
            let mut v = vec![7.0; n];
            let mut g = vec![7.0; dim * n];
            eng.apply(rho, &Needs::all(dim), &mut v, &mut g);
            outs.push(("fft".into(), v, g));
            for (name, v, g) in &outs {
                // The engines sum in another order than the oracle: rounding only.
                let dv = max_rel_diff(v, &nv);
                let dg = max_rel_diff(g, &ng);
                assert!(dv < 1e-12 && dg < 1e-12, "{:?} {name}: {dv:e} {dg:e}", grid.boundary());
            }
        }
    }
}

/// RK4 steps of a problem text with the timed cache (hoisting on) and without it, both
/// engines: the states must agree bitwise; returns the points the cache computed with the
/// direct engine and with the FFT engine, the points it prefilled as constants (direct,
/// FFT), and the grid points.
fn timed_run(text: &str, h: f64, eps: f64, steps: u64) -> (u64, u64, [u64; 2], u64) {
    use kpde::integrate::{Integrator, Tableau};
    use kpde::problem::load::{load_str, Overrides};
    use kpde::rhs::{Engine, Fields};
    let loaded = load_str(text, "timed.kpde", &Overrides::default()).unwrap();
    let p = &loaded.problem;
    let grid = p.grid(h).unwrap();
    let n = grid.len();
    let coords = grid.coordinates_axis_major();
    let mut y0 = vec![0.0; n];
    p.initial.eval_block(0.0, Fields::new(&coords, n, 0, n), &mut y0);
    let mut computed = [0; 2];
    let mut prefilled = [0; 2];
    for (e, engine) in [Engine::Direct, Engine::Fft].into_iter().enumerate() {
        let make = |hoist: bool| {
            let mut s = SemiDiscrete::with_engine(grid.clone(), &loaded.kernel, eps, p.flux.clone(), engine);
            s.set_hoist(hoist);
            s
        };
        let (mut a, mut b) = (make(true), make(false));
        assert!(a.timed_fields() > 0, "the flux has timed parts");
        assert_eq!(b.timed_fields(), 0);
        let mut ia = Integrator::new(Tableau::rk4(), 0.0, y0.clone());
        let mut ib = Integrator::new(Tableau::rk4(), 0.0, y0.clone());
        let dt = 0.05 * eps;
        for _ in 0..steps {
            ia.step(&mut a, dt);
            ib.step(&mut b, dt);
        }
        assert!(ia.state() != &y0[..], "the state moved");
        for (i, (u, v)) in ia.state().iter().zip(ib.state()).enumerate() {
            assert_eq!(
                u.to_bits(),
                v.to_bits(),
                "{engine:?}: point {i}: cached {u}, uncached {v}"
            );
        }
        assert_eq!(b.timed_points_computed(), 0);
        computed[e] = a.timed_points_computed();
        prefilled[e] = a.timed_points_prefilled();
    }
    (computed[0], computed[1], prefilled, n as u64)
}

#[test]
fn timed_fields_are_computed_once_per_distinct_t_and_change_nothing() {
    // Series-A Burgers: the source term is the timed field, f never vanishes, so every
    // point needs it at each distinct t: the first t, then t + dt/2 and t + dt per step
    // (stage 3 repeats stage 2's t, and the next step starts at stage 4's).
    let text = std::fs::read_to_string("problems/burgers.kpde").unwrap();
    let steps = 12;
    let (direct, fft, prefilled, n) = timed_run(&text, 2f64.powi(-9), 2f64.powi(-5), steps);
    // 1025 points: one stretch, which the source does not vanish on, so nothing prefilled.
    assert_eq!(prefilled, [0, 0]);
    assert_eq!(direct, (1 + 2 * steps) * n, "not one evaluation per distinct t");
    assert_eq!(fft, (1 + 2 * steps) * n, "not one evaluation per distinct t");
}

#[test]
fn timed_stretches_where_the_source_vanishes_are_filled_not_evaluated() {
    // The same at h = 2^-14 (32 769 points, nine stretches of 4096): ψ(x + t) is supported
    // on |x + t| < 1/2, so the stretches below x = −1/2 − t hold exact zeros of the source
    // term, proven by the interval analysis; every other point is evaluated. The states
    // agree bitwise with the uncached evaluation (inside timed_run), and each distinct t
    // accounts for every point exactly once, evaluated or prefilled.
    let text = std::fs::read_to_string("problems/burgers.kpde").unwrap();
    let steps = 6;
    let (direct, fft, prefilled, n) = timed_run(&text, 2f64.powi(-14), 2f64.powi(-9), steps);
    let times = 1 + 2 * steps;
    for (name, computed, pre) in [("direct", direct, prefilled[0]), ("fft", fft, prefilled[1])] {
        assert!(pre >= times * 4096, "{name}: only {pre} points prefilled");
        assert_eq!(
            computed + pre,
            times * n,
            "{name}: {computed} computed + {pre} prefilled"
        );
    }
}

#[test]
fn timed_fields_follow_the_zero_skip() {
    // Transport with a velocity of t and x and data of small support: f vanishes where
    // the state does, so blocks far from the bump neither evaluate f nor its timed field
    // (with the direct engine, whose empty windows give exact zeros; the FFT's round-off
    // does not).
    let text = r#"
dim = 1
[pde]
f = "(1 + 0.5*cos(3*t + x))*rho_x"
initial = "max(0, 1 - 16*x^2)^4"
[domain]
lower = [-2]
upper = [2]
t_end = 1
[kernel]
base = "wendland"
k = 2
order = 4
[discretisation]
h = "2^-9"
eps = "2^-5"
[time]
scheme = "rk4"
cfl = 0.5
"#;
    let steps = 12;
    let (computed, _, _, n) = timed_run(text, 2f64.powi(-9), 2f64.powi(-5), steps);
    assert!(computed > 0);
    assert!(
        computed < (1 + 2 * steps) * n / 4,
        "the skipped blocks computed their timed fields: {computed} of {}",
        (1 + 2 * steps) * n
    );
}

#[test]
fn a_stage_state_read_by_the_engine_equals_the_stored_stage() {
    // A Runge–Kutta stage's state y + dt Σ a_j k_j handed to the right-hand side unevaluated
    // (the direct engine computes it while copying its input) must give the same bits as
    // the state written to a vector first and evaluated from there, on both engines.
    // Supports with empty parts (so the copy's non-zero ranges matter): a 1-D line longer
    // than the copy's pieces, non-zero on a window and at one far point; a 2-D grid cut
    // along both axes; a periodic 2-D grid whose support straddles the seam.
    use kpde::integrate::{Combination, OdeSystem};
    use kpde::rhs::Engine;
    type Support = fn(&[f64]) -> bool;
    let cases: Vec<(Grid, Kernel, f64, Support)> = vec![
        (
            Grid::new(&[-1.0], &[1.0], 5e-5).unwrap(),
            Kernel::wendland(1, 2, 4).unwrap(),
            0.002,
            |x| (-0.3..0.2).contains(&x[0]) || x[0] > 0.99985,
        ),
        (
            Grid::new(&[-1.0, -0.6], &[1.0, 0.8], 0.05).unwrap(),
            Kernel::wendland(2, 2, 6).unwrap(),
            0.31,
            |x| x[0] <= -0.1 && x[1] > 0.2,
        ),
        (
            periodic_setups()[3].0.clone(),
            Kernel::wendland(2, 2, 6).unwrap(),
            0.31,
            |x| x[0].abs() > 0.7,
        ),
    ];
    for (case, (grid, kernel, eps, support)) in cases.into_iter().enumerate() {
        let n = grid.len();
        let dim = grid.dim();
        let mut x = vec![0.0; dim];
        let mut masked = |seed: u64| {
            let mut v = random_state(n, seed);
            for (i, v) in v.iter_mut().enumerate() {
                grid.point(i, &mut x);
                if !support(&x) {
                    *v = 0.0;
                }
            }
            v
        };
        let y = masked(3);
        let k: Vec<Vec<f64>> = (0..3).map(|j| masked(10 + j)).collect();
        // RK4's last stage (a zero coefficient among them) and a general one.
        for coef in [[0.0, 0.0, 1.0], [0.25, -0.5, 0.125]] {
            let c = Combination {
                y: &y,
                dt: 0.01,
                coef: &coef,
                k: &k,
                zero: None,
            };
            let mut results = Vec::new();
            for engine in [Engine::Direct, Engine::Fft] {
                let mut semi = SemiDiscrete::with_engine(grid.clone(), &kernel, eps, test_flux(dim), engine);
                let mut stored = vec![0.0; n];
                c.write_all(&mut stored);
                let mut want = vec![0.0; n];
                semi.rhs_into(0.3, &stored, &mut want);
                let mut stage = vec![f64::NAN; n];
                let mut got = vec![0.0; n];
                OdeSystem::rhs_of(&mut semi, 0.3, &c, &mut stage, &mut got);
                let same = got.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(
                    same,
                    "case {case}, {engine:?}, coefficients {coef:?}: not bitwise equal"
                );
                // The direct engine never needed the stage vector; the FFT engine filled it.
                match engine {
                    Engine::Direct => assert!(stage.iter().all(|v| v.is_nan())),
                    _ => assert!(stage.iter().zip(&stored).all(|(a, b)| a.to_bits() == b.to_bits())),
                }
                results.push(got);
            }
            // And the direct engine's reading of the stage, with its skip of empty windows,
            // agrees with the FFT engine's (which skips nothing) to rounding.
            let d = max_rel_diff(&results[0], &results[1]);
            assert!(
                d < 1e-12,
                "case {case}, coefficients {coef:?}: direct against FFT {d:e}"
            );
        }
    }
}

/// The system without its zero marks: the integrator's combinations then read every value.
struct Unmarked<'a>(&'a mut SemiDiscrete);

impl kpde::integrate::OdeSystem for Unmarked<'_> {
    fn len(&self) -> usize {
        kpde::integrate::OdeSystem::len(self.0)
    }
    fn rhs_into(&mut self, t: f64, y: &[f64], dydt: &mut [f64]) {
        kpde::integrate::OdeSystem::rhs_into(self.0, t, y, dydt)
    }
    fn rhs_of(&mut self, t: f64, c: &kpde::integrate::Combination<'_>, stage: &mut [f64], dydt: &mut [f64]) {
        kpde::integrate::OdeSystem::rhs_of(self.0, t, c, stage, dydt)
    }
}

/// The system with its marks, counting the blocks it marks zero, and checking each mark
/// against the values it claims.
struct Counting<'a>(&'a mut SemiDiscrete, usize);

impl Counting<'_> {
    fn check(&mut self, marked: bool, dydt: &[f64], zero: &[bool]) {
        assert!(marked, "a full-grid evaluation marks its zero blocks");
        for (b, &z) in zero.iter().enumerate() {
            let block = &dydt[b * kpde::integrate::ZERO_BLOCK..]
                [..kpde::integrate::ZERO_BLOCK.min(dydt.len() - b * kpde::integrate::ZERO_BLOCK)];
            assert_eq!(z, block.iter().all(|&v| v == 0.0), "block {b} marked {z}");
            self.1 += z as usize;
        }
    }
}

impl kpde::integrate::OdeSystem for Counting<'_> {
    fn len(&self) -> usize {
        kpde::integrate::OdeSystem::len(self.0)
    }
    fn rhs_into(&mut self, t: f64, y: &[f64], dydt: &mut [f64]) {
        kpde::integrate::OdeSystem::rhs_into(self.0, t, y, dydt)
    }
    fn rhs_into_marked(&mut self, t: f64, y: &[f64], dydt: &mut [f64], zero: &mut [bool]) -> bool {
        let m = kpde::integrate::OdeSystem::rhs_into_marked(self.0, t, y, dydt, zero);
        self.check(m, dydt, zero);
        m
    }
    fn rhs_of_marked(
        &mut self,
        t: f64,
        c: &kpde::integrate::Combination<'_>,
        stage: &mut [f64],
        dydt: &mut [f64],
        zero: &mut [bool],
    ) -> bool {
        let m = kpde::integrate::OdeSystem::rhs_of_marked(self.0, t, c, stage, dydt, zero);
        self.check(m, dydt, zero);
        m
    }
}

#[test]
fn zero_blocks_skipped_by_the_integrator_change_no_bit() {
    // A bump transported and steepened (f vanishes where ρ and ∇ρ do), so much of the grid
    // stays exactly zero: the marked run's combinations skip those blocks without reading
    // them. Its states must be bitwise those of a run whose combinations read everything,
    // with a fixed-step scheme and with an adaptive FSAL one; and the marks must be exact.
    use kpde::integrate::{Integrator, PiController, Tableau, Tolerance};
    for dim in 1..=2 {
        // Grids of many zero-map blocks (4001 and 201² points).
        let (_, kernel, _) = setup(dim);
        let (grid, eps) = match dim {
            1 => (Grid::new(&[-1.0], &[1.0], 0.0005).unwrap(), 0.02),
            _ => (Grid::new(&[-1.0, -1.0], &[1.0, 1.0], 0.01).unwrap(), 0.06),
        };
        let n = grid.len();
        let flux: Arc<dyn Flux> = Arc::new(PointFlux::new(dim, |_t: f64, x: &[f64], rho: f64, g: &[f64]| {
            (1.0 + x[0]) * g[0] + rho * rho - 0.5 * g[g.len() - 1]
        }));
        let mut x = vec![0.0; dim];
        let y0: Vec<f64> = (0..n)
            .map(|i| {
                grid.point(i, &mut x);
                let r2: f64 = x.iter().map(|v| (v - 0.1) * (v - 0.1)).sum();
                // A smooth bump of radius 0.35, with an exact zero outside; −0 on part of it.
                if r2 < 0.35 * 0.35 {
                    (1.0 - r2 / (0.35 * 0.35)).powi(4)
                } else if x[0] < -0.5 {
                    -0.0
                } else {
                    0.0
                }
            })
            .collect();
        for tableau in [Tableau::rk4(), Tableau::bs32()] {
            let adaptive = tableau.b_hat.is_some();
            let mut runs = Vec::new();
            for marked in [true, false] {
                let mut semi = SemiDiscrete::new(grid.clone(), &kernel, eps, flux.clone());
                let mut it = Integrator::new(tableau.clone(), 0.0, y0.clone());
                let mut zeros = 0;
                let mut ctl = PiController::new(2);
                let mut dt = 0.2 * eps;
                // One step (or attempt) of either scheme.
                fn advance(
                    it: &mut Integrator,
                    sys: &mut dyn kpde::integrate::OdeSystem,
                    dt: &mut f64,
                    ctl: &mut PiController,
                    adaptive: bool,
                ) {
                    if !adaptive {
                        return it.step(sys, *dt);
                    }
                    let err = it.try_step(sys, *dt, Tolerance { rtol: 1e-4, atol: 1e-6 });
                    if err <= 1.0 {
                        it.accept(sys, *dt);
                        *dt = ctl.accepted(*dt, err);
                    } else {
                        *dt = ctl.rejected(*dt, err);
                    }
                }
                for _ in 0..12 {
                    if marked {
                        let mut sys = Counting(&mut semi, 0);
                        advance(&mut it, &mut sys, &mut dt, &mut ctl, adaptive);
                        zeros += sys.1;
                    } else {
                        advance(&mut it, &mut Unmarked(&mut semi), &mut dt, &mut ctl, adaptive);
                    }
                }
                runs.push((it.state().to_vec(), it.t(), zeros));
            }
            let (a, b) = (&runs[0], &runs[1]);
            assert_eq!(a.1.to_bits(), b.1.to_bits(), "dim {dim}: the step sizes differ");
            assert!(
                a.0.iter().zip(&b.0).all(|(u, v)| u.to_bits() == v.to_bits()),
                "dim {dim}, adaptive {adaptive}: the states differ"
            );
            // Not vacuous: many blocks were marked zero.
            let blocks = n.div_ceil(kpde::integrate::ZERO_BLOCK);
            assert!(a.2 > blocks, "dim {dim}: only {} zero blocks marked", a.2);
        }
    }
}

/// A source that says which whole lines it knows to be zero (and writes +0 there).
struct LinesKnownZero<'a> {
    values: &'a [f64],
    last: usize,
    zero_lines: &'a [bool],
}

impl kpde::stencil::Source for LinesKnownZero<'_> {
    fn len(&self) -> usize {
        self.values.len()
    }
    fn write_into(&self, at: usize, out: &mut [f64]) {
        out.copy_from_slice(&self.values[at..at + out.len()]);
    }
    fn known_zero(&self, at: usize, len: usize) -> bool {
        (at / self.last..(at + len).div_ceil(self.last)).all(|l| self.zero_lines[l])
    }
}

#[test]
fn rows_a_source_knows_zero_are_copied_again_only_when_they_change() {
    // The direct engine leaves a padded row alone when the source knows it zero and the
    // last copy wrote it as zeros. Calls on one engine whose zero lines grow, shrink and
    // move must give, bitwise, what a fresh engine gives from the stored values.
    let (grid, kernel, eps) = setup(2);
    let st = Stencil::new(&kernel, grid.h(), eps);
    let (n, last) = (grid.len(), grid.shape()[1]);
    let lines = n / last;
    let mut eng = DirectEngine::new(&grid, &st);
    let bits = |a: &[f64]| a.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    // Zero lines: the first half; the first quarter; none; all but a band; the second half.
    let patterns: Vec<Box<dyn Fn(usize) -> bool>> = vec![
        Box::new(move |l| l < lines / 2),
        Box::new(move |l| l < lines / 4),
        Box::new(|_| false),
        Box::new(move |l| !(lines / 3..lines / 3 + 4).contains(&l)),
        Box::new(move |l| l >= lines / 2),
    ];
    for (k, zero) in patterns.iter().enumerate() {
        let zero_lines: Vec<bool> = (0..lines).map(zero).collect();
        let mut values = random_state(n, 90 + k as u64);
        for (l, &z) in zero_lines.iter().enumerate() {
            if z {
                values[l * last..(l + 1) * last].fill(0.0);
            }
        }
        let src = LinesKnownZero {
            values: &values,
            last,
            zero_lines: &zero_lines,
        };
        let (mut v, mut g) = (vec![0.0; n], vec![0.0; 2 * n]);
        eng.apply_source_then(&src, &Needs::all(2), &mut v, &mut g, &|_, _, _, _| {});
        let (mut fv, mut fg) = (vec![0.0; n], vec![0.0; 2 * n]);
        DirectEngine::new(&grid, &st).apply(&values, &Needs::all(2), &mut fv, &mut fg);
        assert!(bits(&v) == bits(&fv) && bits(&g) == bits(&fg), "pattern {k}");
    }
}
