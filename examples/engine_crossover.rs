//! Both convolution engines on 1-D grids of growing size: milliseconds per evaluation and
//! the seconds per model unit of each ([`kpde::stencil::cost`]), so that one can see
//! whether the cost model's single ratio holds at every size.
//!
//!     cargo run --release --example engine_crossover [reps]
//!
//! The state is the one `kpde calibrate` uses (non-zero everywhere, so the direct engine's
//! empty-window skip finds nothing); values and gradient, the series-A kernel, best of
//! `reps` calls (default 5) on all threads. Run it on an otherwise idle machine.
use kpde::grid::Grid;
use kpde::kernel::Kernel;
use kpde::stencil::cost::{direct_units, fft_length, fft_units};
use kpde::stencil::{ConvolutionEngine, DirectEngine, FftEngine, Needs, Stencil};
use std::time::Instant;

fn best(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let reps: usize = std::env::args().nth(1).map_or(5, |s| s.parse().expect("reps: a count"));
    let kernel = Kernel::wendland(1, 2, 4).expect("a valid kernel");
    let needs = Needs::all(1);
    println!("points    m     L       direct ms   fft ms   direct ns/unit  fft ns/unit  ratio");
    for k in [15, 16, 17, 18, 19, 20] {
        let h = 2f64.powi(-k);
        let grid = Grid::new(&[-0.5], &[0.5], h).expect("a valid grid");
        let n = grid.len();
        let rho: Vec<f64> = (0..n)
            .map(|i| {
                let x = grid.coord(0, i);
                (1.0 - 4.0 * x * x).max(0.0).powi(3) + 0.1 * (7.0 * x).sin()
            })
            .collect();
        let (mut v, mut g) = (vec![0.0; n], vec![0.0; n]);
        for m in [32usize, 128, 256, 512] {
            let st = Stencil::new(&kernel, h, (m as f64 + 0.5) * h);
            let mut d = DirectEngine::new(&grid, &st);
            let mut f = FftEngine::new(&grid, &st);
            let td = best(reps, || d.apply(&rho, &needs, &mut v, &mut g));
            let tf = best(reps, || f.apply(&rho, &needs, &mut v, &mut g));
            let l = fft_length(n, st.half_width(), false);
            let du = direct_units(n, st.pairs(), 1);
            let fu = fft_units(l, needs.count());
            println!(
                "{n:<9} {m:<5} {l:<7} {:>9.3} {:>9.3} {:>13.4} {:>12.4} {:>7.3}",
                1e3 * td,
                1e3 * tf,
                1e9 * td / du,
                1e9 * tf / fu,
                (td / du) / (tf / fu)
            );
        }
    }
}
