//! Periodic axes end to end: kpde against an independent numpy implementation of the same
//! scheme on the circle, the observed order in ε beside a zero-box problem with the same
//! kernel, and the 2-D periodic file at its defaults.

use kpde::metrics::observed_orders;
use kpde::problem::load::{load_str, Overrides};
use kpde::solve::{solve, SolveOptions};

fn linf(text: &str, h: &str, eps: &str, dt: Option<&str>) -> f64 {
    let ov = Overrides {
        h: Some(h.into()),
        eps: Some(eps.into()),
        dt: dt.map(String::from),
        ..Default::default()
    };
    let l = load_str(text, "periodic", &ov).unwrap();
    let options = SolveOptions {
        time_step: l.step,
        ..SolveOptions::default()
    };
    let sol = solve(&l.problem, &l.discretisation(), &options).unwrap();
    // Smooth and periodic (no zero edge): the guards stay silent.
    assert!(sol.warnings.is_empty(), "h = {h}, eps = {eps}: {:?}", sol.warnings);
    sol.errors.unwrap().linf_error
}

#[test]
fn periodic_transport_matches_the_numpy_implementation() {
    // tests/data/periodic_numpy.json was written by tests/data/periodic_numpy.py: kpde's scheme
    // re-implemented with np.fft circular convolutions and the kernel built from the paper's
    // formula, not from kpde. Both sum in different orders, so agreement is to rounding
    // (measured 1.6e-10 and 3.3e-9 relative); 1e-6 leaves room for other machines' FMA use
    // and still fails at any real difference (the issue asks for 10 %).
    let text = std::fs::read_to_string("problems/transport_periodic_1d.kpde").unwrap();
    let data: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string("tests/data/periodic_numpy.json").unwrap()).unwrap();
    for case in data["cases"].as_array().unwrap() {
        let (h, eps, dt) = (
            case["h"].as_f64().unwrap(),
            case["eps"].as_f64().unwrap(),
            case["dt"].as_f64().unwrap(),
        );
        let reference = case["linf_error"].as_f64().unwrap();
        let got = linf(&text, &format!("{h:e}"), &format!("{eps:e}"), Some(&format!("{dt:e}")));
        println!("h = {h}, eps = {eps}, dt = {dt}: kpde {got:e}, numpy {reference:e}");
        approx::assert_relative_eq!(got, reference, max_relative = 1e-6);
    }
}

/// The same order-4 kernel (k = 2) on a zero box: a C⁷ bump carried inside [−1.5, 1.5].
const ZERO_BOX: &str = r#"
dim = 1
[pde]
f = "rho_x"
initial = "max(0, 1 - 4*x^2)^8"
exact = "max(0, 1 - 4*(x - t)^2)^8"
[domain]
lower = [-1.5]
upper = [1.5]
t_end = 0.5
[kernel]
k = 2
order = 4
[discretisation]
h = "2^-10"
eps = "2^-4"
[time]
cfl = 0.5
"#;

#[test]
fn periodic_and_zero_box_transport_converge_at_the_same_order_in_eps() {
    // h = ε/64 keeps the quadrature term below the smoothing term (at ε/16 it is not: the
    // periodic errors then stall at 2.7e-4), so the observed order is the kernel's in ε.
    let periodic = std::fs::read_to_string("problems/transport_periodic_1d.kpde").unwrap();
    let levels = [5, 6, 7];
    let eps: Vec<f64> = levels.iter().map(|&k| 2f64.powi(-k)).collect();
    let run = |text: &str| -> Vec<f64> {
        levels
            .iter()
            .map(|&k| linf(text, &format!("2^-{}", k + 6), &format!("2^-{k}"), None))
            .collect()
    };
    let (ep, ez) = (run(&periodic), run(ZERO_BOX));
    let (op, oz) = (observed_orders(&eps, &ep), observed_orders(&eps, &ez));
    println!("periodic: errors {ep:?}, orders {op:?}");
    println!("zero box: errors {ez:?}, orders {oz:?}");
    // An order-4 kernel: both near 4 (measured: periodic 4.0 and 4.2). The bound 3.5 fails if
    // the wrap-around is wrong (a seam error does not shrink with ε).
    for (name, o) in [("periodic", &op), ("zero box", &oz)] {
        assert!(o.iter().all(|&v| v > 3.5), "{name}: orders {o:?}");
    }
    for (a, b) in op.iter().zip(&oz) {
        assert!((a - b).abs() < 0.6, "orders differ: periodic {op:?}, zero box {oz:?}");
    }
}

#[test]
fn the_2d_periodic_file_runs_at_its_defaults() {
    let text = std::fs::read_to_string("problems/transport_periodic_2d.kpde").unwrap();
    let l = load_str(&text, "problems/transport_periodic_2d.kpde", &Overrides::default()).unwrap();
    assert!(l.problem.boundary.iter().all(|&b| b == kpde::grid::Boundary::Periodic));
    let grid = l.problem.grid(l.h).unwrap();
    assert_eq!(
        grid.shape(),
        &[128, 128],
        "[0, 1) with h = 2⁻⁷: 128 points, the upper end excluded"
    );
    let options = SolveOptions {
        time_step: l.step,
        ..SolveOptions::default()
    };
    let sol = solve(&l.problem, &l.discretisation(), &options).unwrap();
    let e = sol.errors.unwrap();
    println!("2-D periodic: linf_error {:e}", e.linf_error);
    // At t = 2 the profile is back in place; the error is the scheme's (h = 2⁻⁷, ε = 2⁻⁴:
    // measured 5.7e-3).
    assert!(e.linf_error < 1e-2, "{}", e.linf_error);
}
