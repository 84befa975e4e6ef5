//! The problem files shipped in `problems/` are well-formed and say what their comments
//! claim (read by the raw loader; the expression layer checks the formulas).

use kpde::problem::spec::{from_str, NumberOrExpr};

#[test]
fn shipped_burgers_files_parse() {
    for (file, k, order, eps) in [
        ("problems/burgers.kpde", 2, 4, "2^-7"),
        ("problems/burgers_b.kpde", 1, 2, "2^-8"),
    ] {
        let text = std::fs::read_to_string(file).unwrap();
        let spec = from_str(&text).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(spec.dim, 1);
        assert_eq!(spec.kernel.k, Some(k));
        assert_eq!(spec.kernel.order, Some(order));
        assert_eq!(spec.discretisation.eps, NumberOrExpr::Expr(eps.into()));
        assert_eq!(spec.domain.lower, vec![NumberOrExpr::Number(-1.25)]);
        assert_eq!(spec.domain.upper, vec![NumberOrExpr::Number(0.75)]);
        // Helpers keep file order (psi before dpsi, which differentiates it).
        let names: Vec<&String> = spec.functions.keys().collect();
        let psi = names.iter().position(|n| n.starts_with("psi(")).unwrap();
        let dpsi = names.iter().position(|n| n.starts_with("dpsi(")).unwrap();
        assert!(psi < dpsi);
        // Every expression in the file is syntactically valid.
        for v in spec.functions.values() {
            kpde::expr::parse(v.as_str().unwrap()).unwrap();
        }
        for e in [&spec.pde.f, &spec.pde.initial, spec.pde.exact.as_ref().unwrap()] {
            kpde::expr::parse(e).unwrap();
        }
    }
}

/// Evaluate a helper call `name(args)` from the file's `[functions]` with the oracle
/// evaluator (helpers may call helpers; `diff` is not evaluated here).
fn call(spec: &kpde::problem::spec::Spec, name: &str, args: &[f64]) -> Option<f64> {
    let delta = spec.params.get("delta")?.as_float()?;
    for (sig, body) in &spec.functions {
        let (fname, rest) = sig.split_once('(')?;
        if fname != name {
            continue;
        }
        let params: Vec<&str> = rest.trim_end_matches(')').split(',').map(str::trim).collect();
        let expr = kpde::expr::parse(body.as_str()?).ok()?;
        let vars = |v: &str| {
            if v == "delta" {
                return Some(delta);
            }
            params.iter().position(|p| *p == v).map(|i| args[i])
        };
        return kpde::expr::eval(&expr, &vars, &|f, a| call(spec, f, a)).ok();
    }
    None
}

#[test]
fn the_files_initial_data_equal_the_library_benchmark() {
    use kpde::problem::benchmarks::{burgers, Series};
    for (file, series) in [
        ("problems/burgers.kpde", Series::A),
        ("problems/burgers_b.kpde", Series::B),
    ] {
        let spec = from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        let lib = burgers(series);
        for i in 0..=200 {
            let x = -1.25 + 2.0 * i as f64 / 200.0;
            let from_file = call(&spec, "psi", &[x]).expect("psi evaluates");
            let from_lib = lib.initial.at(0.0, &[x]);
            assert!(
                (from_file - from_lib).abs() < 1e-13,
                "{file}: psi({x}) = {from_file} vs library {from_lib}"
            );
        }
    }
}

/// The Hamilton–Jacobi file writes its source g out (from the verified derivation); kpde's
/// symbolic `diff` must produce the same g from the exact solution: g = ∂tρ + ½|∇ρ|².
#[test]
fn symbolic_source_equals_the_verified_source_of_p2a() {
    use kpde::expr::{eval, Allowed, Definitions};
    let spec = from_str(&std::fs::read_to_string("problems/hamilton_jacobi_2d.kpde").unwrap()).unwrap();
    let mut d = Definitions::new(2);
    for (sig, body) in &spec.functions {
        d.add_helper(sig, body.as_str().unwrap()).unwrap();
    }
    d.add_helper("rho_ex(t, x, y)", "amp(t)*w(x + 0.3 - 0.4*t, y - 0.2*t)^5")
        .unwrap();
    d.add_helper(
        "g_sym(t, x, y)",
        "diff(rho_ex(t, x, y), t) + 0.5*(diff(rho_ex(t, x, y), x)^2 + diff(rho_ex(t, x, y), y)^2)",
    )
    .unwrap();
    d.check_helpers().unwrap();
    let written = d.lower_text("test", "g(t, x, y)", Allowed::EXACT).unwrap();
    let symbolic = d.lower_text("test", "g_sym(t, x, y)", Allowed::EXACT).unwrap();
    let mut s = 12345u64;
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut inside = 0;
    for _ in 0..2000 {
        let (t, x, y) = (1.5 * next(), 2.0 * next() - 1.2, 2.0 * next() - 1.0);
        let at = |e| {
            eval(
                e,
                &|n| match n {
                    "t" => Some(t),
                    "x" => Some(x),
                    "y" => Some(y),
                    _ => None,
                },
                &|_, _| None,
            )
            .unwrap()
        };
        let (a, b) = (at(&written), at(&symbolic));
        assert!(
            (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
            "t={t} x={x} y={y}: written {a}, symbolic {b}"
        );
        inside += (a != 0.0) as usize;
    }
    assert!(inside > 300, "most samples should hit the bump's support: {inside}");
}

/// A problem written with closures gets the stable step from its closure derivatives: the
/// same as the file route's symbolic derivatives of the same f (2-D Burgers-like
/// f = ρ·(a ρ_x + b ρ_y), whose step depends on the state through ∂f/∂∇ρ = ρ·(a, b) and
/// ∂f/∂ρ = a ρ_x + b ρ_y), and a `cfl` run is possible.
#[test]
fn closure_derivatives_give_the_file_routes_stable_step() {
    use kpde::problem::{field, Boundary, Problem};
    use kpde::rhs::{PointDerivatives, PointFlux};
    use kpde::solve::{initial_stable_step, solve, SolveOptions, TimeStep};
    use std::sync::Arc;
    let text = r#"
dim = 2
[pde]
f = "rho*(0.5*rho_x - 0.25*rho_y)"
initial = "max(0, 1 - (x^2 + y^2))^4"
[domain]
lower = [-1.5, -1.5]
upper = [1.5, 1.5]
t_end = 0.1
[discretisation]
h = 0.05
eps = 0.3
[time]
cfl = 0.5
"#;
    let l = kpde::problem::load::load_str(text, "inline.kpde", &Default::default()).unwrap();
    let disc = l.discretisation();
    let (a, b) = (0.5, -0.25);
    let closures = Problem {
        title: "closures".into(),
        dim: 2,
        lower: vec![-1.5, -1.5],
        upper: vec![1.5, 1.5],
        boundary: vec![Boundary::Zero; 2],
        t_end: 0.1,
        flux: Arc::new(PointFlux::new(2, move |_t, _x, r, g| r * (a * g[0] + b * g[1]))),
        initial: field(|_t, x| (1.0 - (x[0] * x[0] + x[1] * x[1])).max(0.0).powi(4)),
        exact: None,
        derivatives: Some(Arc::new(PointDerivatives::new(2, move |_t, _x, r, g, out| {
            out[0] = a * g[0] + b * g[1];
            out[1] = a * r;
            out[2] = b * r;
        }))),
    };
    let from_file = initial_stable_step(&l.problem, &disc, &l.tableau).unwrap();
    let from_closures = initial_stable_step(&closures, &disc, &l.tableau).unwrap();
    assert!(from_file.dt.is_finite() && from_file.dt > 0.0);
    approx::assert_relative_eq!(from_closures.dt, from_file.dt, max_relative = 1e-12);
    // Without derivatives the closure problem cannot use cfl; with them it runs.
    let options = SolveOptions {
        time_step: TimeStep::Cfl(0.5),
        ..SolveOptions::default()
    };
    let none = Problem {
        derivatives: None,
        ..closures.clone()
    };
    assert!(matches!(
        solve(&none, &disc, &options),
        Err(kpde::solve::SolveError::NoDerivatives)
    ));
    let sol = solve(&closures, &disc, &options).unwrap();
    approx::assert_relative_eq!(sol.stable.unwrap().dt, from_file.dt, max_relative = 1e-12);
}

#[test]
fn derivatives_that_read_only_the_coordinates_are_recognised() {
    // The stable step is then the same at every time, and the run does not re-estimate it;
    // a derivative that reads t, rho or a gradient component must keep the re-estimates.
    use kpde::problem::load::{load_file, load_str, Overrides};
    let ov = Overrides::default();
    for (file, only_x) in [
        ("problems/transport_rotation_2d.kpde", true),
        ("problems/transport_3d.kpde", true),
        ("problems/lyapunov_pendulum_2d.kpde", true),
        ("problems/burgers.kpde", false),
        ("problems/hamilton_jacobi_2d.kpde", false),
        ("problems/eikonal_2d.kpde", false),
    ] {
        let l = load_file(std::path::Path::new(file), &ov).unwrap();
        let d = l.problem.derivatives.as_ref().expect("symbolic derivatives");
        assert_eq!(d.reads_only_x(), only_x, "{file}");
    }
    let text = std::fs::read_to_string("problems/transport_periodic_1d.kpde").unwrap();
    for (f, only_x) in [
        ("(1 + x^2)*rho_x", true),
        ("t*rho_x", false),
        ("rho_x + 0*rho", true),
        ("sin(rho)*rho_x", false),
    ] {
        let changed = text.replace("f       = \"rho_x\"", &format!("f       = \"{f}\""));
        assert_ne!(changed, text, "the file's f line changed");
        let l = load_str(&changed, "test.kpde", &ov).unwrap();
        assert_eq!(
            l.problem.derivatives.as_ref().unwrap().reads_only_x(),
            only_x,
            "f = {f}"
        );
    }
}
