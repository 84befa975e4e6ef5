//! The paper's Burgers benchmark (§6) through the library API, with f written as a Rust
//! closure. It is the baseline that problem files are measured against.
//!
//! ```text
//! cargo run --release --example burgers_native -- --series A --h 2^-12 --eps 2^-7
//! ```

use clap::Parser;
use kpde::problem::benchmarks::{burgers, kernel, Series};
use kpde::solve::{solve, Discretisation, SolveOptions, TimeStep};

/// Run series A or B of the method paper's Burgers benchmark.
#[derive(Parser, Debug)]
struct Args {
    /// Series: A (order-4 kernel, Table 3) or B (order-2 kernel, Table 4).
    #[arg(long, default_value = "A")]
    series: Series,
    /// Grid spacing, a number or a power of two written 2^-12.
    #[arg(long, default_value = "2^-12", value_parser = parse_number)]
    h: f64,
    /// Kernel scale ε, same syntax.
    #[arg(long, default_value = "2^-7", value_parser = parse_number)]
    eps: f64,
    /// Time step as a fraction of ε (the paper's runs: 0.05).
    #[arg(long, default_value_t = 0.05)]
    dt_over_eps: f64,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
}

/// A plain number or `a^b` with numbers a and b.
fn parse_number(s: &str) -> Result<f64, String> {
    let bad = || format!("'{s}' is not a number or a power such as 2^-12");
    let v = match s.split_once('^') {
        Some((a, b)) => {
            let a: f64 = a.trim().parse().map_err(|_| bad())?;
            let b: f64 = b.trim().parse().map_err(|_| bad())?;
            a.powf(b)
        }
        None => s.trim().parse().map_err(|_| bad())?,
    };
    if v > 0.0 && v.is_finite() {
        Ok(v)
    } else {
        Err(format!("'{s}' must be positive and finite"))
    }
}

fn main() {
    let args = Args::parse();
    let problem = burgers(args.series);
    let scheme = Discretisation {
        kernel: kernel(args.series),
        h: args.h,
        eps: args.eps,
        reproduce: 0,
    };
    let options = SolveOptions {
        time_step: TimeStep::EpsFraction(args.dt_over_eps),
        threads: args.threads,
        ..SolveOptions::default()
    };
    let sol = match solve(&problem, &scheme, &options) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("burgers_native: {e}");
            std::process::exit(3);
        }
    };
    let e = sol.errors.expect("the benchmark has an exact solution");
    println!("series           {:?}", args.series);
    println!("h, eps           {:e}, {:e}", args.h, args.eps);
    println!("points           {}", sol.points);
    println!("stencil taps     {} (m = {})", sol.taps, sol.half_width);
    println!("steps            {}", sol.steps);
    println!("dt               {:e}", sol.dt);
    println!("threads          {}", sol.threads);
    println!("wall_seconds     {:.3}", sol.wall_seconds);
    println!(
        "linf_error       {:.6e}   (paper's error: max over steps of |rho - [rho]|)",
        e.linf_error
    );
    println!(
        "linf_coef_error  {:.6e}   (max over steps of |rho - rho_i|)",
        e.linf_coef_error
    );
    println!("linf_error_final {:.6e}   (|rho - [rho]| at t = T)", e.linf_error_final);
    println!(
        "l2_error_final   {:.6e}   (h-weighted L2 of rho - [rho] at t = T)",
        e.l2_error_final
    );
}
