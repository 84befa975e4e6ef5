//! How much of the box the numerical solution occupies as a run advances — the measurement
//! behind the empty-window skip's limits (BENCHMARKS.md, issue 5).
//!
//! The scheme's domain of dependence grows by one stencil radius ε per Runge–Kutta stage,
//! far faster than the characteristics, so values outside the exact support are the
//! method's own small error, not zero. This example solves a problem file and prints, every
//! `--every` steps, the fraction of grid points where |ρ_i| exceeds τ·max|ρ| for several τ;
//! the skip can only save work on the points below its threshold (2⁻⁶⁰ ≈ 8.7e-19).
//!
//!     cargo run --release --example support_spread -- problems/transport_rotation_2d.kpde --t-end 3
//!     cargo run --release --example support_spread -- problems/burgers.kpde

use clap::Parser;
use kpde::problem::load::{load_file, Overrides};
use kpde::solve::{solve_observed, Observer, SolveOptions, TimeStep};

#[derive(Parser)]
struct Args {
    /// Problem file.
    file: String,
    /// End time (default: the file's).
    #[arg(long)]
    t_end: Option<String>,
    /// Print every this many steps.
    #[arg(long, default_value_t = 10)]
    every: u64,
}

const TAUS: [f64; 6] = [0.0, 1e-18, 1e-16, 1e-14, 1e-12, 1e-8];

struct Spread {
    every: u64,
    step: u64,
}

impl Observer for Spread {
    fn step(&mut self, _t: f64, step: u64, _dt: f64, _e: Option<f64>) {
        self.step = step;
    }
    fn wants_snapshot(&self, _t: f64, last: bool) -> bool {
        last || self.step.is_multiple_of(self.every)
    }
    fn snapshot(&mut self, t: f64, step: u64, state: &[f64], _recon: &[f64], _exact: Option<&[f64]>) {
        let max = state.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let frac = |tau: f64| state.iter().filter(|v| v.abs() > tau * max).count() as f64 / state.len() as f64;
        let cols: Vec<String> = TAUS.iter().map(|&tau| format!("{:>8.3}", frac(tau))).collect();
        println!("{step:>6} {t:>9.4} {}", cols.join(" "));
    }
}

fn main() {
    let args = Args::parse();
    let overrides = Overrides {
        t_end: args.t_end.clone(),
        ..Overrides::default()
    };
    let l = load_file(args.file.as_ref(), &overrides).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(2)
    });
    let grid = l.problem.grid(l.h).expect("the file's grid");
    println!(
        "{}: fraction of the {} grid points with |rho_i| > tau * max|rho|",
        args.file,
        grid.len()
    );
    let head: Vec<String> = TAUS.iter().map(|tau| format!("{:>8}", format!("{tau:.0e}"))).collect();
    println!("{:>6} {:>9} {}", "step", "t", head.join(" "));
    let options = SolveOptions {
        tableau: l.tableau.clone(),
        time_step: TimeStep::Cfl(0.8),
        track_errors: false,
        ..SolveOptions::default()
    };
    let mut obs = Spread {
        every: args.every,
        step: 0,
    };
    solve_observed(&l.problem, &l.discretisation(), &options, &mut obs).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(3)
    });
}
