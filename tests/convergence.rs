//! Convergence in ε with h refined along (h = ε/R), in 1-D, 2-D and 3-D: the error must
//! decrease at every level and its observed order with the order-4 kernel must reach what
//! each case measures less a margin (the bounds are at the calls).
//!
//! Why a fixed ratio is enough here: the error splits into a smoothing term ∝ ε^a and a
//! quadrature term ∝ hᵇ/εᶜ = (h/ε)ᵇ ε^{b−c} (paper §6; its fit for series A gives a = 3.2,
//! b = 3.8, c = 4.4). At fixed h/ε = 1/R the quadrature term grows only like ε^{−0.6}, and at
//! R = 32 (1-D) or 16 (2-D) it is below the smoothing term on the levels used here — the
//! test would see the floor as an order collapse otherwise (at R = 32 in 1-D it appears one
//! level further, at ε = 2⁻⁶). The 3-D case and the problem library's 2-D problems are run
//! by `kpde sweep … --ratio` (README, BENCHMARKS.md): too slow for the default test run.

use kpde::metrics::observed_orders;
use kpde::problem::load::{load_str, Overrides};
use kpde::solve::{solve, SolveOptions};

fn errors(text: &str, levels: &[f64], ratio: f64) -> Vec<f64> {
    levels
        .iter()
        .map(|&eps| {
            let ov = Overrides {
                h: Some(format!("{:e}", eps / ratio)),
                eps: Some(format!("{eps:e}")),
                ..Default::default()
            };
            let l = load_str(text, "convergence", &ov).unwrap();
            let scheme = l.discretisation();
            let options = SolveOptions {
                time_step: l.step,
                engine: kpde::rhs::Engine::Auto,
                ..SolveOptions::default()
            };
            let sol = solve(&l.problem, &scheme, &options).unwrap();
            // Smooth problems: the validity guards stay silent at every level.
            assert!(sol.warnings.is_empty(), "eps = {eps}: {:?}", sol.warnings);
            sol.errors.unwrap().linf_error
        })
        .collect()
}

fn pow2(ks: &[i32]) -> Vec<f64> {
    ks.iter().map(|&k| 2f64.powi(k)).collect()
}

/// Every observed order between successive levels must reach `min_order`: what the case
/// measures (given at each call, with the orders seen when the bound was set) less a margin
/// of about a quarter order, so a change that costs the scheme a quarter of an order fails.
fn check(name: &str, eps: &[f64], errs: &[f64], min_order: f64) {
    let orders = observed_orders(eps, errs);
    println!("{name}: errors {errs:?}, observed orders {orders:?}");
    for w in errs.windows(2) {
        assert!(w[1] < w[0], "{name}: the error must decrease: {errs:?}");
    }
    assert!(
        orders.iter().all(|&o| o >= min_order),
        "{name}: orders {orders:?} below {min_order} (errors {errs:?})"
    );
}

#[test]
fn burgers_bump_in_1d_converges_at_order_above_3() {
    let text = std::fs::read_to_string("problems/burgers_bump.kpde").unwrap();
    let levels = pow2(&[-2, -3, -4, -5]);
    let errs = errors(&text, &levels, 32.0);
    // Measured 3.26, 3.62, 3.64.
    check("P4, 1-D", &levels, &errs, 3.0);
}

#[test]
fn transport_in_2d_converges_at_order_above_3_3() {
    // A wide C⁴ bump (radius 1) translated obliquely: at ε = 2⁻¹ … 2⁻³ the kernel is already
    // small against the bump, as for the library's P1 at ε = 2⁻³ … 2⁻⁵ (whose finest levels
    // take minutes).
    let text = r#"
dim = 2
[pde]
f = "0.5*rho_x + 0.3*rho_y"
initial = "max(0, 1 - (x^2 + y^2))^5"
exact = "max(0, 1 - ((x - 0.5*t)^2 + (y - 0.3*t)^2))^5"
[domain]
lower = [-2.0, -2.0]
upper = [2.0, 2.0]
t_end = 0.5
[discretisation]
h = 0.1
eps = 0.5
"#;
    let levels = pow2(&[-1, -2, -3]);
    let errs = errors(text, &levels, 16.0);
    // Measured 3.58, 3.98.
    check("transport, 2-D", &levels, &errs, 3.3);
}

#[test]
fn transport_in_3d_converges_at_order_above_2_9() {
    // The same wide bump in 3-D. Levels a factor √2 apart and h = ε/8 keep the finest grid at
    // 103³ points (the FFT engine makes it a few seconds); at ε/h = 8 the quadrature term is
    // already visible in 1-D at the finest levels of the paper's table, so this is the
    // coarsest ratio a convergence test can use — the orders here are what it shows.
    let text = r#"
dim = 3
[pde]
f = "0.5*rho_x + 0.3*rho_y - 0.2*rho_z"
initial = "max(0, 1 - (x^2 + y^2 + z^2))^5"
exact = "max(0, 1 - ((x - 0.5*t)^2 + (y - 0.3*t)^2 + (z + 0.2*t)^2))^5"
[domain]
lower = [-1.6, -1.6, -1.6]
upper = [1.6, 1.6, 1.6]
t_end = 0.5
[discretisation]
h = 0.1
eps = 0.8
"#;
    let levels = [0.5, 0.5 / 2f64.sqrt(), 0.25];
    let errs = errors(text, &levels, 8.0);
    // Measured 3.14, 4.06.
    check("transport, 3-D", &levels, &errs, 2.9);
}
