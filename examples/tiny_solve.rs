//! The fixed cost of a small solve: a problem file loaded once and solved many times, the
//! median time of one solve printed (for profiling the loop's set-up on tiny grids).
//!
//!     cargo run --release --example tiny_solve -- FILE [REPEATS [THREADS]]

fn main() {
    let mut args = std::env::args().skip(1);
    let file = args.next().expect("usage: tiny_solve FILE [REPEATS]");
    let repeats: usize = args.next().map_or(200, |r| r.parse().expect("a count"));
    let threads: Option<usize> = args.next().map(|t| t.parse().expect("a thread count"));
    let l = kpde::problem::load::load_file(std::path::Path::new(&file), &Default::default()).expect("loads");
    let options = kpde::solve::SolveOptions {
        tableau: l.tableau.clone(),
        time_step: l.step,
        threads,
        ..Default::default()
    };
    let disc = l.discretisation();
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t0 = std::time::Instant::now();
            let sol = kpde::solve::solve(&l.problem, &disc, &options).expect("solves");
            std::hint::black_box(&sol);
            t0.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let sol = kpde::solve::solve(&l.problem, &disc, &options).expect("solves");
    println!(
        "{file}: {} points, {} steps, {} right-hand sides; median solve {:.1} µs, loop {:.1} µs",
        sol.points,
        sol.steps,
        sol.rhs_evaluations,
        1e6 * times[times.len() / 2],
        1e6 * sol.wall_seconds
    );
}
