//! The library from Rust: a problem built in code (f, ∂f, ρ₀ and the exact solution as
//! closures), solved with a computed stable step (`cfl`), and its errors read — no problem
//! file.
//!
//!     cargo run --release --example library_api
//!
//! The problem: ∂t ρ + c·∂x ρ = 0 on [−1, 2] with a C⁴ bump; exact ρ(t, x) = ρ₀(x − c t).

use kpde::kernel::Kernel;
use kpde::problem::{field, Boundary, Problem};
use kpde::rhs::{Engine, PointDerivatives, PointFlux};
use kpde::solve::{solve, Discretisation, SolveOptions, TimeStep};
use kpde::stencil::Needs;
use std::sync::Arc;

fn bump(s: f64) -> f64 {
    (1.0 - (s / 0.4).powi(2)).max(0.0).powi(5)
}

fn main() {
    let c = 0.75;
    // f(t, x, ρ, ∇ρ) = c·∂xρ. Declaring what f reads lets the solver skip [ρ] itself.
    let mut needs = Needs::none(1);
    needs.grad[0] = true;
    let flux = PointFlux::with_needs(1, needs, move |_t, _x, _rho, grad| c * grad[0]);
    let problem = Problem {
        title: "transport written in Rust".into(),
        dim: 1,
        lower: vec![-1.0],
        upper: vec![2.0],
        boundary: vec![Boundary::Zero; 1],
        t_end: 1.0,
        flux: Arc::new(flux),
        initial: field(|_t, x| bump(x[0])),
        exact: Some(field(move |t, x| bump(x[0] - c * t))),
        // ∂f/∂ρ = 0 and ∂f/∂ρ_x = c: with them the solver estimates the stable step, so the
        // run below can ask for a fraction of it (cfl) instead of guessing a dt.
        derivatives: Some(Arc::new(PointDerivatives::new(1, move |_t, _x, _rho, _grad, d| {
            d[0] = 0.0;
            d[1] = c;
        }))),
    };
    println!(
        "{:>10} {:>10} {:>12} {:>8} {:>14} {:>14}",
        "h", "eps", "stable dt", "steps", "linf_error", "final L2,h"
    );
    for k in 0..4 {
        let eps = 0.25 / 2f64.powi(k);
        let scheme = Discretisation {
            kernel: Kernel::wendland(1, 2, 4).expect("order 4 has default scales"),
            h: eps / 16.0,
            eps,
            reproduce: 0,
        };
        let options = SolveOptions {
            time_step: TimeStep::Cfl(0.5),
            engine: Engine::Auto,
            ..SolveOptions::default()
        };
        let sol = solve(&problem, &scheme, &options).expect("the run succeeds");
        let e = sol.errors.expect("the problem has an exact solution");
        println!(
            "{:>10.3e} {:>10.3e} {:>12.4e} {:>8} {:>14.4e} {:>14.4e}",
            scheme.h,
            eps,
            sol.stable.as_ref().map_or(f64::NAN, |s| s.dt),
            sol.steps,
            e.linf_error,
            e.l2_error_final
        );
    }
}
