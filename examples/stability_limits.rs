//! Predicted stable time step against the observed limit, by bisection on dt.
//!
//! For each problem file: the stable step kpde estimates at t = 0 (`kpde check` prints the
//! same figure), then runs with a fixed dt = c·ε, bisecting on c between a stable and an
//! unstable value until they are within 1 %. A run lasts until t_end. "Unstable" means the
//! run stopped with a blow-up (max|ρ| beyond 100 × its initial value) or non-finite values.
//!
//! An instability needs steps to show (in two or three steps nothing grows), so the table
//! runs the 2-D problems at ε = 2⁻³ (h = 2⁻⁶) and, where the file's t_end is short, to a later
//! time at which the exact solution is still inside the box: the Hamilton–Jacobi bump (P2a)
//! to t = 3, the regularised eikonal (P2b) to 2π, the eikonal well (P2c) to 2.5 in the box
//! [−3, 3]². Runs are never extended past what the problem means: beyond that the bump
//! would meet the box edge, where the truncation itself blows up whatever dt is.
//!
//!     cargo run --release --example stability_limits
//!     cargo run --release --example stability_limits -- problems/eikonal_2d.kpde --h 2^-6 --eps 2^-2
//!
//! Without arguments it runs the table of BENCHMARKS.md (series A and B at h = 2⁻¹⁰,
//! ε = 2⁻⁶ as in the errata, the 2-D problems at h = 2⁻⁶, ε = 2⁻²).

use clap::Parser;
use kpde::problem::load::{load_file, Loaded, Overrides};
use kpde::solve::{initial_stable_step, solve, SolveError, SolveOptions, TimeStep};

#[derive(Parser)]
struct Args {
    /// Problem files (default: the table's list).
    files: Vec<String>,
    /// Grid spacing for every file given.
    #[arg(long)]
    h: Option<String>,
    /// Kernel scale for every file given.
    #[arg(long)]
    eps: Option<String>,
    /// Relative width at which the bisection stops.
    #[arg(long, default_value_t = 0.01)]
    tolerance: f64,
}

/// (file, h, ε, --set overrides)
type Case = (String, String, String, Vec<String>);

fn stable(l: &Loaded, c: f64) -> bool {
    let scheme = l.discretisation();
    let options = SolveOptions {
        tableau: l.tableau.clone(),
        time_step: TimeStep::Fixed(c * l.eps),
        track_errors: false,
        ..SolveOptions::default()
    };
    match solve(&l.problem, &scheme, &options) {
        Ok(_) => true,
        Err(SolveError::BlowUp { .. } | SolveError::NonFinite { .. }) => false,
        Err(e) => panic!("{}: {e}", l.path.display()),
    }
}

fn main() {
    let args = Args::parse();
    let cases: Vec<Case> = if args.files.is_empty() {
        let mut v: Vec<Case> = ["burgers", "burgers_b"]
            .iter()
            .map(|f| (format!("problems/{f}.kpde"), "2^-10".into(), "2^-6".into(), vec![]))
            .collect();
        for (f, set) in [
            ("transport_rotation_2d", vec![]),
            ("hamilton_jacobi_2d", vec!["domain.t_end=3.0"]),
            ("eikonal_regularised_2d", vec!["domain.t_end=6.283185307179586"]),
            (
                "eikonal_2d",
                vec![
                    "domain.t_end=2.5",
                    "domain.lower=[-3.0, -3.0]",
                    "domain.upper=[3.0, 3.0]",
                ],
            ),
            ("lyapunov_pendulum_2d", vec![]),
        ] {
            v.push((
                format!("problems/{f}.kpde"),
                "2^-6".into(),
                "2^-3".into(),
                set.into_iter().map(String::from).collect(),
            ));
        }
        v
    } else {
        args.files
            .iter()
            .map(|f| {
                (
                    f.clone(),
                    args.h.clone().unwrap_or_default(),
                    args.eps.clone().unwrap_or_default(),
                    vec![],
                )
            })
            .collect()
    };
    println!(
        "| problem | h | ε | t_end | scheme | estimate at t = 0, dt/ε | predicted dt/ε (min over the run) | observed limit dt/ε (stable – unstable) | predicted/observed |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (file, h, eps, set) in cases {
        let ov = Overrides {
            h: (!h.is_empty()).then_some(h.clone()),
            eps: (!eps.is_empty()).then_some(eps.clone()),
            set,
            ..Default::default()
        };
        let l = load_file(file.as_ref(), &ov).unwrap_or_else(|e| panic!("{e}"));
        let scheme = l.discretisation();
        let at_start = initial_stable_step(&l.problem, &scheme, &l.tableau).unwrap().dt / l.eps;
        // What the solver uses: the estimate is repeated every 10 steps; take its minimum
        // over a run with the default cfl (0.8).
        let run = solve(
            &l.problem,
            &scheme,
            &SolveOptions {
                tableau: l.tableau.clone(),
                time_step: TimeStep::Cfl(0.8),
                track_errors: false,
                ..SolveOptions::default()
            },
        )
        .unwrap_or_else(|e| panic!("{}: the default-cfl run failed: {e}", l.path.display()));
        let predicted = run.stable_dt_min.expect("a cfl run records its estimates") / l.eps;
        // Bracket the limit.
        let (mut lo, mut hi) = (0.5 * predicted, 2.0 * predicted);
        while !stable(&l, lo) {
            hi = lo;
            lo *= 0.5;
        }
        while stable(&l, hi) {
            lo = hi;
            hi *= 2.0;
        }
        while hi - lo > args.tolerance * lo {
            let mid = 0.5 * (lo + hi);
            if stable(&l, mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let observed = 0.5 * (lo + hi);
        println!(
            "| {} | {} | {} | {:.4} | {} | {:.4} | {:.4} | {:.4} ({:.4} – {:.4}) | {:.2} |",
            file.trim_start_matches("problems/"),
            l.h,
            l.eps,
            l.problem.t_end,
            l.scheme_name,
            at_start,
            predicted,
            observed,
            lo,
            hi,
            predicted / observed
        );
    }
}
