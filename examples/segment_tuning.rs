//! The direct engine's work-item length (outputs per item along the last axis) against its
//! speed, measured in one process with the sizes interleaved (so the machine's drifting
//! load hits them alike): best of the rounds per size, for 2-D and 3-D grids and several m.
//!
//!     cargo run --release --example segment_tuning [-- ROUNDS [grad|value|all] [avx512|avx2|scalar]]
//!
//! With `grad`, the engine is asked for the gradient only (as for an f that reads ∇ρ but not
//! ρ, on the inner stages of a step); with `value`, for [ρ] only (as at a step's start when f
//! reads only ∇ρ: the error, the guards and the snapshots read [ρ]); `all` (the default)
//! asks for both. The last argument picks the code path (default: the widest this CPU runs;
//! a path the CPU lacks falls back to the next narrower one, and the line says which ran).
//!
//! The results do not depend on the length (each output's operations are the same); this
//! only chooses the default.
use kpde::grid::Grid;
use kpde::kernel::Kernel;
use kpde::stencil::{ConvolutionEngine, DirectEngine, DirectIsa, Needs, Stencil};
use std::time::{Duration, Instant};

fn main() {
    let rounds: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(7);
    let mode = std::env::args().nth(2).unwrap_or_default();
    let (values, grads) = match mode.as_str() {
        "grad" => (false, true),
        "value" => (true, false),
        _ => (true, true),
    };
    let isa = match std::env::args().nth(3).as_deref() {
        Some("scalar") => DirectIsa::Scalar,
        Some("avx2") => DirectIsa::Avx2,
        _ => DirectIsa::Avx512,
    };
    let sizes = [128usize, 256, 512, 1024];
    for (dim, h, ms) in [
        (2usize, 2f64.powi(-8), &[4usize, 8, 16, 32][..]),
        (3, 2f64.powi(-5), &[2, 4, 8][..]),
    ] {
        let grid = Grid::new(&vec![-1.0; dim], &vec![1.0; dim], h).unwrap();
        let n = grid.len();
        let mut x = vec![0.0; dim];
        let rho: Vec<f64> = (0..n)
            .map(|i| {
                grid.point(i, &mut x);
                let r2: f64 = x.iter().map(|v| v * v).sum();
                (1.0 - r2).max(0.0).powi(3) + 0.1 * (7.0 * x[0]).sin()
            })
            .collect();
        let kernel = Kernel::wendland(dim, 2, 4).unwrap();
        for &m in ms {
            let st = Stencil::new(&kernel, h, (m as f64 + 0.5) * h);
            let mut e = DirectEngine::new(&grid, &st);
            let ran = e.set_isa(isa);
            let (mut v, mut g) = (vec![0.0; n], vec![0.0; dim * n]);
            let needs = Needs {
                values,
                grad: vec![grads; dim],
            };
            let mut best = vec![Duration::MAX; sizes.len()];
            for _ in 0..rounds {
                for (k, &s) in sizes.iter().enumerate() {
                    e.set_segment(s);
                    let t0 = Instant::now();
                    e.apply(&rho, &needs, &mut v, &mut g);
                    best[k] = best[k].min(t0.elapsed());
                }
            }
            let line: Vec<String> = sizes
                .iter()
                .zip(&best)
                .map(|(s, b)| format!("{s}: {:.2} ms", b.as_secs_f64() * 1e3))
                .collect();
            println!(
                "{dim}-D, {n} points, m = {m:2} ({} pairs), {ran:?}: {}",
                st.pairs(),
                line.join(", ")
            );
        }
    }
}
