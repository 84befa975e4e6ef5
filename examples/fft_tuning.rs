//! Times the FFT engine on the grids where it is chosen: best of `reps` calls of `apply`
//! (default 5) per case, on all threads, printed in milliseconds with the transform sizes.
//!
//!     cargo run --release --example fft_tuning [reps]
//!
//! The 3-D case is transport_3d at h = 2⁻⁶, ε = 2⁻³ (153³ points, gradient only, as its f
//! reads); the 2-D one a 1025² grid with a 32-point half-width. Run on a quiet machine:
//! the figures are wall times of memory-bound passes.
use kpde::grid::Grid;
use kpde::kernel::Kernel;
use kpde::stencil::{ConvolutionEngine, FftEngine, Needs, Stencil};
use std::time::Instant;

fn main() {
    let reps: usize = std::env::args().nth(1).map_or(5, |s| s.parse().expect("reps: a count"));
    let cases: &[(&str, usize, f64, f64, f64, bool)] = &[
        ("3-D transport_3d, grad", 3, 1.2, 2f64.powi(-6), 2f64.powi(-3), false),
        ("3-D transport_3d, all", 3, 1.2, 2f64.powi(-6), 2f64.powi(-3), true),
        (
            "2-D 1025², m = 32, all",
            2,
            1.0,
            2f64.powi(-9),
            32.5 * 2f64.powi(-9),
            true,
        ),
        (
            "1-D 2^18 + 1, m = 1024, all",
            1,
            1.0,
            2f64.powi(-17),
            1024.5 * 2f64.powi(-17),
            true,
        ),
    ];
    for &(name, dim, half, h, eps, all) in cases {
        let grid = Grid::new(&vec![-half; dim], &vec![half; dim], h).unwrap();
        let kernel = Kernel::wendland(dim, 2, 4).unwrap();
        let st = Stencil::new(&kernel, h, eps);
        let n = grid.len();
        let mut x = vec![0.0; dim];
        let rho: Vec<f64> = (0..n)
            .map(|i| {
                grid.point(i, &mut x);
                let r2: f64 = x.iter().map(|v| v * v).sum();
                (1.0 - r2 / 0.25).max(0.0).powi(5)
            })
            .collect();
        let mut eng = FftEngine::new(&grid, &st);
        let needs = if all {
            Needs::all(dim)
        } else {
            let mut nd = Needs::none(dim);
            nd.grad = vec![true; dim];
            nd
        };
        let (mut v, mut g) = (vec![0.0; n], vec![0.0; dim * n]);
        eng.apply(&rho, &needs, &mut v, &mut g);
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            let t = Instant::now();
            eng.apply(&rho, &needs, &mut v, &mut g);
            best = best.min(t.elapsed().as_secs_f64());
        }
        println!("{name:32} {:?} points {n:>9}: best {:8.2} ms", grid.shape(), 1e3 * best);
    }
}
