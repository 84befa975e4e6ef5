//! Helpers and shared sub-expressions stay shared through lowering, simplification, `diff`,
//! the compilers and printing (issue 44): an exact solution by eight nested Newton steps,
//! each using its argument four times, is a few hundred distinct nodes, not 4⁸ copies.
//! Truth: the same Newton iteration written directly in Rust.

use kpde::expr::{diff, eval, Allowed, Definitions, Program};
use kpde::problem::load::{load_file, Overrides};
use std::f64::consts::PI;
use std::path::Path;
use std::process::Command;

const FIXTURE: &str = "tests/data/hj_newton8_2d.kpde";

/// ξ with ξ + t a′(ξ) = x, a′(s) = sin(πs)/π, by the file's eight Newton steps from ξ₀ = x.
fn xi(x: f64, t: f64) -> f64 {
    let mut s = x;
    for _ in 0..8 {
        s -= (s + t * (PI * s).sin() / PI - x) / (1.0 + t * (PI * s).cos());
    }
    s
}

/// The file's exact solution, directly.
fn exact(t: f64, x: f64, y: f64) -> f64 {
    let a = |s: f64| -(PI * s).cos() / (PI * PI);
    let da = |s: f64| (PI * s).sin() / PI;
    let big_a = |s: f64| a(s) + t * da(s) * da(s) / 2.0;
    big_a(xi(x, t)) + big_a(xi(y, t))
}

#[test]
fn eight_nested_newton_steps_load_as_a_small_dag_and_agree_with_the_direct_iteration() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let loaded = load_file(&root.join(FIXTURE), &Overrides::default()).expect("the file loads");
    let e = loaded.exact_expr.as_ref().unwrap();
    let (distinct, expanded) = (e.size(), e.tree_size());
    println!("exact: {distinct} distinct nodes, {expanded} as a tree");
    // Before sharing the loader refused it: 961199 nodes, more than the limit of 500000.
    assert!(expanded > 500_000, "{expanded}");
    assert!(distinct < 1_000, "{distinct}");
    let program = Program::compile(std::slice::from_ref(e), 2).unwrap();
    for &(t, x, y) in &[
        (0.0, 0.3, -0.7),
        (0.25, -0.9, 0.1),
        (0.5, 0.45, 0.95),
        (0.5, -0.999, 0.5),
    ] {
        let want = exact(t, x, y);
        let compiled = program.eval_point(t, &[x, y], 0.0, &[0.0, 0.0])[0];
        let oracle = eval(
            e,
            &|n| [("t", t), ("x", x), ("y", y)].iter().find(|p| p.0 == n).map(|p| p.1),
            &|_, _| None,
        )
        .unwrap();
        assert!(
            (compiled - want).abs() < 1e-14,
            "({t}, {x}, {y}): compiled {compiled} vs {want}"
        );
        assert!(
            (oracle - want).abs() < 1e-14,
            "({t}, {x}, {y}): eval {oracle} vs {want}"
        );
    }
}

#[test]
fn diff_of_a_shared_expression_is_shared_and_matches_difference_quotients() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let loaded = load_file(&root.join(FIXTURE), &Overrides::default()).unwrap();
    let e = loaded.exact_expr.as_ref().unwrap();
    let dx = diff(e, "x");
    println!("d/dx: {} distinct nodes, {} as a tree", dx.size(), dx.tree_size());
    assert!(dx.size() < 5_000, "{}", dx.size());
    let program = Program::compile(&[dx], 2).unwrap();
    let (t, y) = (0.4, 0.2);
    for x in [-0.6, 0.1, 0.7] {
        let step = 1e-5;
        let fd = (exact(t, x + step, y) - exact(t, x - step, y)) / (2.0 * step);
        let sym = program.eval_point(t, &[x, y], 0.0, &[0.0, 0.0])[0];
        assert!((fd - sym).abs() < 1e-8, "x = {x}: {sym} vs {fd}");
    }
}

#[test]
fn helper_arguments_are_shared_not_copied() {
    // sq(sq(…sq(x)…)) forty deep: one node per level, not 2⁴⁰.
    let mut d = Definitions::new(1);
    d.add_helper("sq(s)", "s*s + 1/s").unwrap();
    d.check_helpers().unwrap();
    let text = (0..40).fold("x".to_string(), |acc, _| format!("sq({acc})"));
    let e = d.lower_text("pde.initial", &text, Allowed::INITIAL).unwrap();
    assert!(e.size() < 200, "{}", e.size());
    // Expanded, the forty levels would be more than 2⁴⁰ nodes.
    assert!(e.tree_size() > 1 << 40, "{}", e.tree_size());
    // Four levels, against the direct recursion.
    let text = (0..4).fold("x".to_string(), |acc, _| format!("sq({acc})"));
    let e = d.lower_text("pde.initial", &text, Allowed::INITIAL).unwrap();
    let x = 0.9f64;
    let want = (0..4).fold(x, |s, _| s * s + 1.0 / s);
    let got = eval(&e, &|n| (n == "x").then_some(x), &|_, _| None).unwrap();
    assert!((got - want).abs() <= 1e-13 * want.abs(), "{got} vs {want}");
}

#[test]
fn check_prints_shared_parts_by_name() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(env!("CARGO_BIN_EXE_kpde"))
        .args(["check", root.join(FIXTURE).to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines = text.lines().count();
    println!("kpde check: {lines} lines, {} bytes", text.len());
    assert!(lines < 200, "{text}");
    assert!(text.len() < 20_000, "{} bytes", text.len());
    // The Newton iterates are named, the last one used by the final expression.
    assert!(text.contains("exact         let _1 = "), "{text}");
    assert!(text.lines().any(|l| l.trim_start().starts_with("in ")), "{text}");
}
