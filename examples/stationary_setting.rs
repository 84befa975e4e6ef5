//! A teaching demo of the method paper's observation (§6): refining h and ε together at a
//! fixed ratio ε/h — the "stationary setting" — does not converge; refining h faster does.
//!
//!     cargo run --release --example stationary_setting
//!
//! Series A of the Burgers benchmark (the paper's Table 3 set-up, dt = 0.05·ε). Along the
//! diagonal ε/h = 8 the error grows as both shrink (Table 3: 7.09e-3, 1.05e-2, 1.62e-2,
//! 2.47e-2); with h = ε²·2 (h refined like ε², as Theorem 2.2 asks for h ≤ ε^{1+…}) it falls.

use kpde::problem::benchmarks::{burgers, kernel, Series};
use kpde::solve::{solve, Discretisation, SolveOptions};

fn main() {
    let problem = burgers(Series::A);
    let run = |h: f64, eps: f64| {
        let scheme = Discretisation {
            kernel: kernel(Series::A),
            h,
            eps,
            reproduce: 0,
        };
        solve(&problem, &scheme, &SolveOptions::default())
            .expect("the run succeeds")
            .errors
            .expect("exact solution known")
            .linf_error
    };
    println!("fixed ratio eps/h = 8 (the stationary setting):");
    println!("{:>8} {:>8} {:>12} {:>12}", "h", "eps", "linf_error", "paper");
    for (k, paper) in [(10, 7.09e-3), (11, 1.05e-2), (12, 1.62e-2), (13, 2.47e-2)] {
        let h = 2f64.powi(-k);
        let e = run(h, 8.0 * h);
        println!(
            "{:>8} {:>8} {:>12.3e} {:>12.3e}",
            format!("2^-{k}"),
            format!("2^-{}", k - 3),
            e,
            paper
        );
    }
    println!("\nh refined like eps^2 (h = 2·eps^2):");
    println!("{:>8} {:>8} {:>12}", "h", "eps", "linf_error");
    for j in [5, 6, 7] {
        let eps = 2f64.powi(-j);
        let h = 2.0 * eps * eps;
        let e = run(h, eps);
        println!(
            "{:>8} {:>8} {:>12.3e}",
            format!("2^-{}", 2 * j - 1),
            format!("2^-{j}"),
            e
        );
    }
}
