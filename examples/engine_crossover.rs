//! Both convolution engines on 1-D grids of growing size: milliseconds per evaluation and
//! the ratio of their seconds per model unit ([`kpde::stencil::cost`]), so that one can see
//! whether the cost model's single ratio holds at every size.
//!
//!     cargo run --release --example engine_crossover [reps]
//!
//! The measurement is `kpde calibrate`'s ([`kpde::calibrate::measure_grid`]: a state
//! non-zero everywhere, so the direct engine's empty-window skip finds nothing; values and
//! gradient, the series-A kernel), at more sizes and half-widths: best of `reps` calls
//! (default 5) on all threads. Run it on an otherwise idle machine.
use kpde::calibrate::measure_grid;

fn main() {
    let reps: usize = std::env::args().nth(1).map_or(5, |s| s.parse().expect("reps: a count"));
    println!("points    m       direct ms   fft ms   direct ns/unit  fft ns/unit  ratio");
    for k in [15, 16, 17, 18, 19, 20] {
        for r in measure_grid(2f64.powi(-k), &[32, 128, 256, 512], reps) {
            println!(
                "{:<9} {:<5} {:>11.3} {:>9.3} {:>13.4} {:>12.4} {:>7.3}",
                r.points,
                r.m,
                1e3 * r.direct_seconds,
                1e3 * r.fft_seconds,
                1e9 * r.direct_seconds / r.direct_units,
                1e9 * r.fft_seconds / r.fft_units,
                r.ratio
            );
        }
    }
}
