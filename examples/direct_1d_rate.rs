//! The direct engine's speed on a 1-D grid of 2^19 + 1 points with data non-zero
//! everywhere (no skipping), for several m: pair operations per second and the time per
//! call, best of the rounds, all threads.
//!
//!     cargo run --release --example direct_1d_rate [-- ROUNDS]
use kpde::grid::Grid;
use kpde::kernel::Kernel;
use kpde::stencil::{ConvolutionEngine, DirectEngine, Needs, Stencil};
use std::time::{Duration, Instant};

fn main() {
    let rounds: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(7);
    let h = 2f64.powi(-18);
    let grid = Grid::new(&[-1.0], &[1.0], h).unwrap();
    let n = grid.len();
    let rho: Vec<f64> = (0..n).map(|i| (1e-3 * i as f64).sin() + 1.5).collect();
    let kernel = Kernel::wendland(1, 2, 4).unwrap();
    for m in [8usize, 16, 31, 63] {
        let st = Stencil::new(&kernel, h, (m as f64 + 0.5) * h);
        let mut e = DirectEngine::new(&grid, &st);
        let (mut v, mut g) = (vec![0.0; n], vec![0.0; n]);
        let needs = Needs::all(1);
        let mut best = Duration::MAX;
        for _ in 0..rounds {
            let t0 = Instant::now();
            e.apply(&rho, &needs, &mut v, &mut g);
            best = best.min(t0.elapsed());
        }
        let pairs = st.pairs() as f64;
        let s = best.as_secs_f64();
        println!(
            "m = {m:3} ({pairs} pairs): {:.3} ms per call, {:.2} ns per output, {:.2} G pairs/s",
            1e3 * s,
            1e9 * s / n as f64,
            n as f64 * pairs / s / 1e9
        );
    }
}
