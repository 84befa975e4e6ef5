//! Property tests of the expression layer against independent oracles, on random
//! expression trees from a fixed seed (deterministic):
//! - the compiled block program against the tree-walking evaluator on the same lowered
//!   expression (the compiler's correctness);
//! - the lowered expression (helpers inlined, params substituted, simplified) against the
//!   original expression evaluated with helpers called by the tree-walker (lowering and
//!   simplification preserve values wherever the original is finite);
//! - symbolic derivatives against Richardson-extrapolated central differences.

mod common;

use approx::assert_abs_diff_eq;

use kpde::expr::{diff, eval, parse, Allowed, Cmp, Definitions, Expr, Program, Slot, Sub};
use kpde::rhs::Fields;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

const VARS: [&str; 6] = ["t", "x", "y", "rho", "rho_x", "rho_y"];

const HELPERS: [(&str, &str); 3] = [
    ("g(a, b)", "a*b - sin(a) + max(a, b)^2"),
    ("h(s)", "g(s, 2*s)/(1 + s^2)"),
    ("k()", "pi/3 + c"),
];

fn definitions() -> Definitions {
    let mut d = Definitions::new(2);
    d.add_param("c", 0.75).unwrap();
    for (sig, body) in HELPERS {
        d.add_helper(sig, body).unwrap();
    }
    d.check_helpers().unwrap();
    d
}

fn b(e: Expr) -> Sub {
    Sub::new(e)
}

fn leaf() -> impl Strategy<Value = Expr> {
    prop_oneof![
        prop::sample::select(vec![1.0, 2.0, 3.0, 0.5, 2.5, -1.25, 0.1]).prop_map(Expr::Num),
        (-3.0..3.0f64).prop_map(Expr::Num),
        prop::sample::select(VARS.to_vec()).prop_map(|v| Expr::Var(v.to_string())),
        Just(Expr::Var("c".into())),
        Just(Expr::Var("pi".into())),
    ]
}

fn call(f: &str, args: Vec<Expr>) -> Expr {
    Expr::Call(f.to_string(), args.into_iter().map(Sub::new).collect())
}

/// Any expression of the language (with helpers and params).
fn any_expr() -> impl Strategy<Value = Expr> {
    leaf().prop_recursive(5, 48, 3, |inner| {
        let unary = prop::sample::select(vec![
            "sin", "cos", "tan", "atan", "tanh", "sinh", "exp", "ln", "log10", "sqrt", "cbrt", "abs", "sign", "floor",
            "ceil", "asin", "acos", "cosh",
        ]);
        let cmp = prop::sample::select(vec![Cmp::Lt, Cmp::Le, Cmp::Gt, Cmp::Ge, Cmp::Eq, Cmp::Ne]);
        prop_oneof![
            inner.clone().prop_map(|a| Expr::Neg(b(a))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Add(b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Sub(b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Mul(b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Div(b(a), b(c))),
            (
                inner.clone(),
                prop::sample::select(vec![2.0, 3.0, 4.0, 6.0, -1.0, -2.0, 0.5, 1.5, 17.0])
            )
                .prop_map(|(a, k)| Expr::Pow(b(a), b(Expr::Num(k)))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Pow(b(a), b(c))),
            (cmp, inner.clone(), inner.clone()).prop_map(|(o, a, c)| Expr::Cmp(o, b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::And(b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Or(b(a), b(c))),
            inner.clone().prop_map(|a| Expr::Not(b(a))),
            (unary, inner.clone()).prop_map(|(f, a)| call(f, vec![a])),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| call("atan2", vec![a, c])),
            prop::collection::vec(inner.clone(), 2..4).prop_map(|v| call("min", v)),
            prop::collection::vec(inner.clone(), 2..4).prop_map(|v| call("max", v)),
            prop::collection::vec(inner.clone(), 1..4).prop_map(|v| call("norm", v)),
            (inner.clone(), inner.clone(), inner.clone()).prop_map(|(c, x, y)| call("if", vec![c, x, y])),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| call("g", vec![a, c])),
            inner.clone().prop_map(|a| call("h", vec![a])),
            Just(call("k", vec![])),
        ]
    })
}

/// Smooth expressions of x (and t), for derivative checks away from kinks.
fn smooth_expr() -> impl Strategy<Value = Expr> {
    let leaf = prop_oneof![
        (-2.0..2.0f64).prop_map(Expr::Num),
        Just(Expr::Var("x".into())),
        Just(Expr::Var("t".into())),
    ];
    leaf.prop_recursive(4, 24, 2, |inner| {
        let unary = prop::sample::select(vec!["sin", "cos", "atan", "tanh", "sinh"]);
        prop_oneof![
            inner.clone().prop_map(|a| Expr::Neg(b(a))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Add(b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Sub(b(a), b(c))),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Mul(b(a), b(c))),
            // Division and non-integer powers on a positive denominator / base.
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Div(
                b(a),
                b(Expr::Add(b(Expr::Num(1.0)), b(Expr::Pow(b(c), b(Expr::Num(2.0))))))
            )),
            (inner.clone(), prop::sample::select(vec![2.0, 3.0, 0.5, 1.5, -1.0])).prop_map(|(a, k)| Expr::Pow(
                b(Expr::Add(b(Expr::Num(1.5)), b(Expr::Call("sin".into(), vec![b(a)])))),
                b(Expr::Num(k))
            )),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| Expr::Pow(
                b(Expr::Add(b(Expr::Num(2.0)), b(Expr::Call("cos".into(), vec![b(a)])))),
                b(Expr::Call("sin".into(), vec![b(c)]))
            )),
            inner.clone().prop_map(|a| call("exp", vec![call("sin", vec![a])])),
            inner.clone().prop_map(|a| call(
                "ln",
                vec![Expr::Add(b(Expr::Num(1.0)), b(Expr::Pow(b(a), b(Expr::Num(2.0)))))]
            )),
            inner.clone().prop_map(|a| call(
                "sqrt",
                vec![Expr::Add(b(Expr::Num(1.0)), b(Expr::Pow(b(a), b(Expr::Num(2.0)))))]
            )),
            (unary, inner.clone()).prop_map(|(f, a)| call(f, vec![a])),
            (inner.clone(), inner.clone()).prop_map(|(a, c)| call("norm", vec![Expr::Num(0.5), a, c])),
        ]
    })
}

fn points(n: usize, seed: u64) -> Vec<[f64; 6]> {
    let mut s = seed | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
    };
    (0..n)
        .map(|_| [next(), next(), next(), next(), next(), next()])
        .collect()
}

fn lookup(p: &[f64; 6]) -> impl Fn(&str) -> Option<f64> + '_ {
    move |n: &str| VARS.iter().position(|v| *v == n).map(|i| p[i])
}

/// Evaluate with helpers called through the tree-walker (not inlined).
fn oracle(e: &Expr, p: &[f64; 6]) -> f64 {
    let helpers: Vec<(String, Vec<String>, Expr)> = HELPERS
        .iter()
        .map(|(sig, body)| {
            let (name, rest) = sig.split_once('(').unwrap();
            let formals = rest
                .trim_end_matches(')')
                .split(',')
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
                .collect();
            (name.to_string(), formals, parse(body).unwrap())
        })
        .collect();
    fn go(e: &Expr, vars: &dyn Fn(&str) -> Option<f64>, helpers: &[(String, Vec<String>, Expr)]) -> f64 {
        let funcs = |name: &str, args: &[f64]| -> Option<f64> {
            let (_, formals, body) = helpers.iter().find(|(n, _, _)| n == name)?;
            let local = |v: &str| {
                formals
                    .iter()
                    .position(|f| f == v)
                    .map(|i| args[i])
                    .or(if v == "c" { Some(0.75) } else { None })
            };
            Some(go(body, &local, helpers))
        };
        let all = |n: &str| if n == "c" { Some(0.75) } else { vars(n) };
        eval(e, &all, &funcs).unwrap()
    }
    go(e, &lookup(p), &helpers)
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    if a.is_nan() || b.is_nan() {
        return a.is_nan() && b.is_nan();
    }
    if a == b {
        return true;
    }
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1.0)
}

fn runner(cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    )
}

/// The points' columns as a program reads them: x and y axis-major, ρ, and the gradient
/// axis-major (t is the first point's, one value per call).
fn columns(pts: &[[f64; 6]]) -> (usize, f64, Vec<f64>, Vec<f64>, Vec<f64>) {
    let col = |k: usize| pts.iter().map(|p| p[k]).collect::<Vec<_>>();
    (
        pts.len(),
        pts[0][0],
        [col(1), col(2)].concat(),
        col(3),
        [col(4), col(5)].concat(),
    )
}

fn compiled_values(e: &Expr, pts: &[[f64; 6]]) -> Vec<f64> {
    let prog = Program::compile(std::slice::from_ref(e), 2).unwrap();
    let (n, t, xs, rho, grads) = columns(pts);
    let mut out = vec![0.0; n];
    prog.eval(
        t,
        Fields::new(&xs, n, 0, n),
        &rho,
        Fields::new(&grads, n, 0, n),
        &mut [&mut out],
    );
    out
}

#[test]
fn compiled_programs_equal_the_tree_walker() {
    let defs = definitions();
    let mut pts = points(300, 7); // more than one chunk of 256
    let t = pts[0][0];
    for p in pts.iter_mut() {
        p[0] = t; // t is one value per call
    }
    runner(400)
        .run(&any_expr(), |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            let got = compiled_values(&lowered, &pts);
            for (p, g) in pts.iter().zip(&got) {
                let want = eval(&lowered, &lookup(p), &|_, _| None).unwrap();
                // The compiled program uses powi for integer exponents up to 16, which may
                // differ from powf in the last bit; deep random trees can amplify that a
                // little, hence 1e-9 rather than exact equality. NaN must match NaN exactly.
                prop_assert!(
                    close(*g, want, 1e-9),
                    "{lowered}\nat {p:?}: compiled {g}, oracle {want}"
                );
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn lowering_and_simplification_preserve_values() {
    let defs = definitions();
    let pts = points(40, 11);
    runner(400)
        .run(&any_expr(), |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            for p in &pts {
                let want = oracle(&e, p);
                if !want.is_finite() {
                    // 0·a → 0 and a^0 → 1 may turn a NaN of the original into a number.
                    continue;
                }
                let got = eval(&lowered, &lookup(p), &|_, _| None).unwrap();
                // Simplification re-associates constant factors (c1·(c2·a) → (c1c2)·a).
                prop_assert!(close(got, want, 1e-9), "{e}\n→ {lowered}\nat {p:?}: {got} vs {want}");
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn symbolic_derivatives_match_central_differences() {
    let defs = Definitions::new(1);
    let pts = [-1.3, -0.4, 0.2, 0.9, 1.7];
    runner(300)
        .run(&smooth_expr(), |e| {
            let f = defs.lower(&e, Allowed::FLUX).unwrap();
            let df = diff(&f, "x");
            let at = |e: &Expr, x: f64| {
                eval(
                    e,
                    &|n| match n {
                        "x" => Some(x),
                        "t" => Some(0.3),
                        _ => None,
                    },
                    &|_, _| None,
                )
                .unwrap()
            };
            for &x in &pts {
                let fd = |h: f64| (at(&f, x + h) - at(&f, x - h)) / (2.0 * h);
                // Richardson: error O(h⁴) ≈ 1e-12·f⁽⁵⁾; rounding ≈ 1e-16·|f|/h ≈ 1e-13.
                let h = 1e-3;
                let richardson = (4.0 * fd(h / 2.0) - fd(h)) / 3.0;
                let sym = at(&df, x);
                let scale = 1.0 + at(&f, x).abs() + sym.abs();
                prop_assert!(
                    (richardson - sym).abs() <= 1e-6 * scale,
                    "d/dx {f} at {x}: symbolic {sym} ({df}), differences {richardson}"
                );
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn parser_semantics() {
    let v = |s: &str| eval(&parse(s).unwrap(), &|n| (n == "x").then_some(3.0), &|_, _| None).unwrap();
    assert_eq!(v("9/16"), 0.5625);
    assert_eq!(v("2^-12"), 0.000244140625);
    assert_eq!(v("2^3^2"), 512.0);
    assert_eq!(v("(2^3)^2"), 64.0);
    assert_eq!(v("-x^2"), -9.0);
    assert_eq!(v("(-x)^2"), 9.0);
    assert_eq!(v("2*-x"), -6.0);
    // The same through lowering and compilation.
    let defs = Definitions::new(1);
    for (s, want) in [
        ("9/16", 0.5625),
        ("2^-12", 2f64.powi(-12)),
        ("2^3^2", 512.0),
        ("-x^2", -9.0),
        ("(2^3)^2", 64.0),
    ] {
        let e = defs.lower_text("pde.f", s, Allowed::FLUX).unwrap();
        let p = Program::compile(&[e], 1).unwrap();
        assert_eq!(p.eval_point(0.0, &[3.0], 0.0, &[0.0])[0], want, "{s}");
    }
}

/// `got` (a split program's values) equals `plain` bitwise at every point, NaN for NaN.
fn same_bits(what: &str, e: &Expr, pts: &[[f64; 6]], got: &[f64], plain: &[f64]) -> Result<(), TestCaseError> {
    for (i, (g, p)) in got.iter().zip(plain).enumerate() {
        prop_assert!(
            g.to_bits() == p.to_bits() || (g.is_nan() && p.is_nan()),
            "{e}\nat {:?}: {what} {g}, plain {p}",
            pts[i]
        );
    }
    Ok(())
}

#[test]
fn hoisted_programs_equal_the_plain_program_bitwise() {
    // Sub-expressions of x and y alone moved into a program evaluated once per point: the
    // main program reading them must give the plain program's bits (NaN for NaN).
    let defs = definitions();
    let mut pts = points(300, 11);
    let t = pts[0][0];
    for p in pts.iter_mut() {
        p[0] = t;
    }
    let (n, _, xs, rho, grads) = columns(&pts);
    let hoisted_trees = std::cell::Cell::new(0);
    runner(400)
        .run(&any_expr(), |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            let plain = compiled_values(&lowered, &pts);
            let Some(h) = Program::compile_hoisted(std::slice::from_ref(&lowered), 2).unwrap() else {
                return Ok(());
            };
            hoisted_trees.set(hoisted_trees.get() + 1);
            let k = h.pre.outputs();
            prop_assert_eq!(h.main.precomputed(), k);
            let mut pre = vec![0.0; k * n];
            {
                let mut outs: Vec<&mut [f64]> = pre.chunks_mut(n).collect();
                h.pre
                    .eval(0.0, Fields::new(&xs, n, 0, n), &[], Fields::empty(), &mut outs);
            }
            let mut got = vec![0.0; n];
            h.main.eval_pre(
                t,
                Fields::new(&xs, n, 0, n),
                Fields::new(&pre, n, 0, n),
                &rho,
                Fields::new(&grads, n, 0, n),
                &mut [&mut got],
            );
            same_bits("hoisted", &lowered, &pts, &got, &plain)
        })
        .unwrap();
    // Not vacuous: many random trees have sub-expressions of the coordinates to hoist.
    let trees = hoisted_trees.get();
    assert!(trees > 40, "only {trees} of 400 trees had something to hoist");
}

/// Trees with timed parts: random trees rarely mix t and x below a node reading ρ, so ρ
/// times a smooth expression of t and x (which often is one), or ρ_y times it, is added to
/// an arbitrary tree.
fn trees_with_timed_parts() -> impl Strategy<Value = Expr> {
    (any_expr(), smooth_expr(), any::<bool>()).prop_map(|(a, s, y)| {
        let r = Expr::Var(if y { "rho_y" } else { "rho" }.into());
        Expr::Add(b(a), b(Expr::Mul(b(r), b(s))))
    })
}

#[test]
fn timed_programs_equal_the_plain_program_bitwise() {
    // Sub-expressions of t and x (no ρ, no ∇ρ) computed by a second program at one t and
    // read, after the precomputed fields, by the timed main program: the plain program's
    // bits again (NaN for NaN).
    let defs = definitions();
    let mut pts = points(300, 17);
    let t = pts[0][0];
    for p in pts.iter_mut() {
        p[0] = t;
    }
    let (n, _, xs, rho, grads) = columns(&pts);
    let timed_trees = std::cell::Cell::new(0);
    let trees = trees_with_timed_parts();
    runner(400)
        .run(&trees, |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            let plain = compiled_values(&lowered, &pts);
            let Some(h) = Program::compile_hoisted(std::slice::from_ref(&lowered), 2).unwrap() else {
                return Ok(());
            };
            let Some(tm) = &h.timed else { return Ok(()) };
            timed_trees.set(timed_trees.get() + 1);
            let (kp, kt) = (h.pre.outputs(), tm.fields.outputs());
            prop_assert!(kt > 0);
            prop_assert_eq!(tm.main.precomputed(), kp + kt);
            prop_assert!(!tm.fields.inputs().iter().any(|s| !matches!(s, Slot::X(_))));
            let x = Fields::new(&xs, n, 0, n);
            let mut fields = vec![0.0; (kp + kt) * n];
            {
                let (pre, timed) = fields.split_at_mut(kp * n);
                let mut outs: Vec<&mut [f64]> = pre.chunks_mut(n).collect();
                h.pre.eval(0.0, x, &[], Fields::empty(), &mut outs);
                let mut outs: Vec<&mut [f64]> = timed.chunks_mut(n).collect();
                tm.fields
                    .eval_pre(t, x, Fields::new(pre, n, 0, n), &[], Fields::empty(), &mut outs);
            }
            let mut got = vec![0.0; n];
            tm.main.eval_pre(
                t,
                x,
                Fields::new(&fields, n, 0, n),
                &rho,
                Fields::new(&grads, n, 0, n),
                &mut [&mut got],
            );
            same_bits("timed", &lowered, &pts, &got, &plain)
        })
        .unwrap();
    // Not vacuous: random trees often combine ρ with sub-expressions of t and x.
    let trees = timed_trees.get();
    assert!(trees > 80, "only {trees} of 400 trees had timed parts");
}

#[test]
fn a_span_proven_constant_holds_that_value_at_every_point() {
    // Program::constant_outputs (the timed-field prefill's analysis) over spans of the
    // folding test's points: where it claims every output is one value, the evaluation at
    // every point of the span gives exactly that value's bits; and the analysis from the
    // span's ranges computed beforehand (constant_outputs_within) answers the same.
    let defs = definitions();
    let pts = foldable_points(29);
    let (n, t, xs, _, _) = columns(&pts);
    let spans: Vec<(usize, usize)> = (0..n)
        .step_by(256)
        .map(|p| (p, 256.min(n - p)))
        .chain([(0, n)])
        .collect();
    let (claims, programs) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
    let trees = trees_with_timed_parts();
    runner(600)
        .run(&trees, |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            let Some(h) = Program::compile_hoisted(std::slice::from_ref(&lowered), 2).unwrap() else {
                return Ok(());
            };
            let Some(tm) = &h.timed else { return Ok(()) };
            programs.set(programs.get() + 1);
            let x = Fields::new(&xs, n, 0, n);
            let pre = hoisted_fields(&h, x, n);
            let k = tm.fields.outputs();
            let mut vals = vec![0.0; k * n];
            {
                let mut outs: Vec<&mut [f64]> = vals.chunks_mut(n).collect();
                tm.fields
                    .eval_pre(t, x, Fields::new(&pre, n, 0, n), &[], Fields::empty(), &mut outs);
            }
            for &(p, len) in &spans {
                let mut c = vec![0.0; k];
                let xs_span = Fields::new(&xs, n, p, len);
                let claim = tm
                    .fields
                    .constant_outputs(t, xs_span, Fields::new(&pre, n, p, len), &mut c);
                // The same answer, bit for bit, from the span's ranges computed beforehand
                // (as the prefill keeps them per stretch).
                let bounds = kpde::expr::SpanBounds::of(xs_span, Fields::new(&pre, n, p, len));
                let mut c2 = vec![f64::NAN; k];
                let claim2 = tm.fields.constant_outputs_within(t, &bounds, &mut c2);
                prop_assert_eq!(claim, claim2, "{}", lowered);
                if claim {
                    prop_assert!(
                        c.iter().zip(&c2).all(|(a, b)| a.to_bits() == b.to_bits()),
                        "{}",
                        lowered
                    );
                }
                if !claim {
                    continue;
                }
                claims.set(claims.get() + 1);
                for (f, &cf) in c.iter().enumerate() {
                    for (i, v) in vals[f * n + p..][..len].iter().enumerate() {
                        prop_assert!(
                            v.to_bits() == cf.to_bits(),
                            "{lowered}\nfield {f}, point {}: evaluated {v}, claimed {cf}",
                            p + i
                        );
                    }
                }
            }
            Ok(())
        })
        .unwrap();
    // Not vacuous: the repeated-point and narrow blocks make many spans constant.
    let (c, np) = (claims.get(), programs.get());
    println!("{c} constant spans claimed over {np} timed programs");
    assert!(
        np > 100 && 2 * c > np,
        "{c} constant spans claimed over {np} timed programs"
    );
}

#[test]
fn a_source_term_is_cached_but_a_flux_without_rho_is_not() {
    let timed = |f: &str| {
        let e = parse(f).unwrap();
        Program::compile_hoisted(std::slice::from_ref(&e), 2)
            .unwrap()
            .and_then(|h| h.timed)
            .map(|tm| (tm.fields.outputs(), tm.main.instructions()))
    };
    // −ρ ρ_x plus a source of (t, x, y): one field, the main program only reads it.
    assert_eq!(timed("-rho*rho_x - sin(x + t)*exp(-y*t)"), Some((1, 3)));
    // Velocities depending on t and x, and a source: three fields.
    assert_eq!(timed("cos(t*x)*rho_x + sin(t)*y*rho_y + exp(x - t)"), Some((3, 4)));
    // Nothing reads ρ: the whole of f would be the field, no gain.
    assert_eq!(timed("sin(x + t)*exp(y)"), None);
    // t alone is a scalar per call already; x alone is hoisted once per point.
    assert_eq!(timed("sin(t)*rho + exp(x)*rho_x"), None);
}

#[test]
fn two_hoisted_fields_keep_their_places() {
    // sin(x) and cos(y)/(1 + x^2) are separate precomputed fields; swapping them would
    // change the result.
    let e = parse("sin(x)*rho_x + cos(y)/(1 + x^2)*rho_y - rho").unwrap();
    let h = Program::compile_hoisted(std::slice::from_ref(&e), 2).unwrap().unwrap();
    assert_eq!(h.pre.outputs(), 2);
    let pts = points(300, 5);
    let (n, _, xs, rho, grads) = columns(&pts);
    let mut pre = vec![0.0; 2 * n];
    {
        let mut outs: Vec<&mut [f64]> = pre.chunks_mut(n).collect();
        h.pre
            .eval(0.0, Fields::new(&xs, n, 0, n), &[], Fields::empty(), &mut outs);
    }
    let mut got = vec![0.0; n];
    h.main.eval_pre(
        0.0,
        Fields::new(&xs, n, 0, n),
        Fields::new(&pre, n, 0, n),
        &rho,
        Fields::new(&grads, n, 0, n),
        &mut [&mut got],
    );
    assert_eq!(got, compiled_values(&e, &pts));
    for (i, p) in pts.iter().enumerate() {
        let want = p[1].sin() * p[4] + p[2].cos() / (1.0 + p[1] * p[1]) * p[5] - p[3];
        assert_abs_diff_eq!(got[i], want, epsilon = 1e-12 * (1.0 + want.abs()));
    }
}

/// Points in blocks of 256 built so that the per-block folding has something to decide:
/// random points, one repeated point, narrow ranges, zero values and gradients (with both
/// signs of zero), and a short last block.
fn foldable_points(seed: u64) -> Vec<[f64; 6]> {
    let rnd = points(2000, seed);
    let mut it = rnd.iter();
    let mut next = || *it.next().unwrap();
    let mut pts = Vec::new();
    // Random points.
    for _ in 0..256 {
        pts.push(next());
    }
    // One point repeated.
    let p = next();
    pts.extend(std::iter::repeat_n(p, 256));
    // Narrow ranges around a point.
    let c = next();
    for _ in 0..256 {
        let j = next();
        pts.push(std::array::from_fn(|k| c[k] + 1e-3 * j[k]));
    }
    // Zero values and gradients, narrow coordinates.
    let c = next();
    for _ in 0..256 {
        let j = next();
        pts.push([c[0], c[1] + 1e-2 * j[1], c[2] + 1e-2 * j[2], 0.0, 0.0, 0.0]);
    }
    // Both signs of zero, coordinates through zero.
    for i in 0..256 {
        let j = next();
        let z = if i % 3 == 0 { -0.0 } else { 0.0 };
        pts.push([c[0], 1e-3 * j[1], if i % 2 == 0 { 0.0 } else { -0.0 }, z, -0.0, -z]);
    }
    // A short block, narrow and negative.
    for _ in 0..100 {
        let j = next();
        pts.push(std::array::from_fn(|k| -1.5 + 1e-4 * j[k]));
    }
    let t = pts[0][0];
    for p in pts.iter_mut() {
        p[0] = t;
    }
    pts
}

/// The precomputed fields of a hoisted program at the points `x` (axis-major, n each).
fn hoisted_fields(h: &kpde::expr::Hoisted, x: Fields<'_>, n: usize) -> Vec<f64> {
    let mut pre = vec![0.0; h.pre.outputs() * n];
    let mut outs: Vec<&mut [f64]> = pre.chunks_mut(n).collect();
    h.pre
        .eval_with(0.0, x, Fields::empty(), &[], Fields::empty(), &mut outs, false);
    pre
}

#[test]
fn folded_blocks_equal_the_plain_evaluation_bitwise() {
    // With folding, each block's input ranges go through the program first and what is
    // constant over the block or not needed is not computed. The results must be the
    // plain evaluation's bits (NaN for NaN), for plain and hoisted programs.
    let defs = definitions();
    let pts = foldable_points(23);
    let (n, t, xs, rho, grads) = columns(&pts);
    let x = Fields::new(&xs, n, 0, n);
    let g = Fields::new(&grads, n, 0, n);
    let (saved, total) = (std::cell::Cell::new(0u64), std::cell::Cell::new(0u64));
    let (folded_trees, hoisted_trees) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
    // Trees long enough to be folded at all (very short programs are evaluated plainly).
    let eligible = std::cell::Cell::new(0);
    let same = |a: &[f64], b: &[f64], what: &str, e: &Expr| -> Result<(), TestCaseError> {
        for (i, (u, v)) in a.iter().zip(b).enumerate() {
            prop_assert!(
                u.to_bits() == v.to_bits() || (u.is_nan() && v.is_nan()),
                "{e}\n{what} at point {i} {:?}: folded {u}, plain {v}",
                pts[i]
            );
        }
        Ok(())
    };
    runner(3000)
        .run(&any_expr(), |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            let mut prog = Program::compile(std::slice::from_ref(&lowered), 2).unwrap();
            // The interpreter's folding (native code is compared with it in the test below).
            prog.set_native(false);
            let mut plain = vec![0.0; n];
            let mut folded = vec![0.0; n];
            prog.eval_with(t, x, Fields::empty(), &rho, g, &mut [&mut plain], false);
            prog.eval_with(t, x, Fields::empty(), &rho, g, &mut [&mut folded], true);
            same(&folded, &plain, "plain program", &lowered)?;
            let (ex, all) = prog.fold_counts();
            if all > 0 {
                eligible.set(eligible.get() + 1);
            }
            saved.set(saved.get() + (all - ex));
            total.set(total.get() + all);
            if ex < all {
                folded_trees.set(folded_trees.get() + 1);
            }
            if let Some(mut h) = Program::compile_hoisted(std::slice::from_ref(&lowered), 2).unwrap() {
                h.main.set_native(false);
                hoisted_trees.set(hoisted_trees.get() + 1);
                let pre = hoisted_fields(&h, x, n);
                let pre = Fields::new(&pre, n, 0, n);
                let mut a = vec![0.0; n];
                let mut b = vec![0.0; n];
                h.main.eval_with(t, x, pre, &rho, g, &mut [&mut a], false);
                h.main.eval_with(t, x, pre, &rho, g, &mut [&mut b], true);
                same(&b, &a, "hoisted program", &lowered)?;
                same(&a, &plain, "hoisted against plain", &lowered)?;
            }
            Ok(())
        })
        .unwrap();
    // Not vacuous: folding must skip work on many trees, and a good share of the
    // instructions over these blocks.
    let (f, h, el) = (folded_trees.get(), hoisted_trees.get(), eligible.get());
    let frac = saved.get() as f64 / total.get() as f64;
    println!(
        "{el} of 3000 trees long enough to fold, {f} folded something; {h} hoisted; {:.1} % of their instructions skipped",
        100.0 * frac
    );
    assert!(el > 400, "only {el} of 3000 trees were long enough to fold");
    assert!(f * 2 > el, "only {f} of {el} trees had anything folded");
    assert!(h > 300, "only {h} of 3000 trees had something to hoist");
    assert!(
        frac > 0.2,
        "only {:.1} % of the instructions were skipped",
        100.0 * frac
    );
}

/// Points for comparing builds of the block loops: the folding test's blocks, then
/// special values in every input (NaN, ±∞, ±0, ±1, the extremes of the doubles; these
/// exercise `min`, `max`, `sign`, comparisons and `if` on the edge cases), and an odd
/// number of points in the last block (the native code's one-point remainder loop).
fn edge_points() -> Vec<[f64; 6]> {
    let mut pts = foldable_points(41);
    let special = [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        0.0,
        -0.0,
        1.0,
        -1.0,
        1e308,
        5e-324,
        -2.5,
    ];
    let mut s = 0x2545f4914f6cdd1du64;
    let t = pts[0][0];
    for _ in 0..256 + 77 {
        let mut p = [t; 6];
        for v in p.iter_mut().skip(1) {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            *v = special[(s % special.len() as u64) as usize];
        }
        pts.push(p);
    }
    pts
}

#[test]
fn native_code_and_wide_loops_equal_the_baseline_interpreter_bitwise() {
    // The five ways a program's blocks run — native code from Cranelift, native AVX-512
    // or AVX2 code (for programs without library calls, on a CPU that has it), the
    // interpreter compiled for AVX-512, the interpreter of the baseline build — must give
    // the same bits (NaN for NaN), with folding off and on, for plain and hoisted programs.
    use kpde::expr::{Backend, Simd};
    let defs = definitions();
    let pts = edge_points();
    let (n, t, xs, rho, grads) = columns(&pts);
    let x = Fields::new(&xs, n, 0, n);
    let g = Fields::new(&grads, n, 0, n);
    let native_count = std::cell::Cell::new(0);
    let avx512_count = std::cell::Cell::new(0);
    let avx2_count = std::cell::Cell::new(0);
    let avx2 = cfg!(target_arch = "x86_64") && std::arch::is_x86_feature_detected!("avx2");
    let avx512 = cfg!(target_arch = "x86_64")
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512dq")
        && std::arch::is_x86_feature_detected!("bmi2");
    let (avx512, avx2) = (common::isa_runs("avx512", avx512), common::isa_runs("avx2", avx2));
    let run = |p: &Program, native: Option<Backend>, simd: Simd, fold: bool, pre: Fields<'_>| -> Option<Vec<f64>> {
        let mut p = p.clone();
        if let Some(b) = native {
            if !p.set_backend(b) {
                return None;
            }
        }
        p.set_native(native.is_some());
        p.set_simd(simd);
        let mut out = vec![0.0; n];
        p.eval_with(t, x, pre, &rho, g, &mut [&mut out], fold);
        Some(out)
    };
    let check = |p: &Program, pre: Fields<'_>, e: &Expr| -> Result<(), TestCaseError> {
        let want = run(p, None, Simd::Baseline, false, pre).unwrap();
        let (cl, zmm, ymm) = (Some(Backend::Cranelift), Some(Backend::Avx512), Some(Backend::Avx2));
        for (native, simd, fold) in [
            (cl, Simd::Baseline, false),
            (cl, Simd::Baseline, true),
            (None, Simd::Avx512, false),
            (None, Simd::Avx512, true),
            (cl, Simd::Avx512, true),
            (zmm, Simd::Avx512, false),
            (zmm, Simd::Avx512, true),
            (ymm, Simd::Baseline, false),
            (ymm, Simd::Baseline, true),
        ] {
            let Some(got) = run(p, native, simd, fold, pre) else {
                // Where the AVX-512 back end covers a program, a CPU with AVX-512 must get
                // its code (an instruction it fails to assemble would otherwise fall back
                // to Cranelift unnoticed).
                prop_assert!(
                    !(native == zmm && avx512 && p.avx512_covers()),
                    "{e}\nno AVX-512 code for a program it covers"
                );
                prop_assert!(
                    !(native == ymm && avx2 && p.avx2_covers()),
                    "{e}\nno AVX2 code for a program it covers"
                );
                continue; // this back end does not cover the program here
            };
            if native == zmm && !fold {
                avx512_count.set(avx512_count.get() + 1);
            }
            if native == ymm && !fold {
                avx2_count.set(avx2_count.get() + 1);
            }
            for (i, (u, v)) in got.iter().zip(&want).enumerate() {
                prop_assert!(
                    u.to_bits() == v.to_bits() || (u.is_nan() && v.is_nan()),
                    "{e}\nnative {native:?}, {simd:?}, fold {fold}: at point {i} {:?}: {u}, baseline interpreter {v}",
                    pts[i]
                );
            }
        }
        Ok(())
    };
    runner(1500)
        .run(&any_expr(), |e| {
            let lowered = defs.lower(&e, Allowed::FLUX).unwrap();
            let prog = Program::compile(std::slice::from_ref(&lowered), 2).unwrap();
            if prog.native() {
                native_count.set(native_count.get() + 1);
            }
            check(&prog, Fields::empty(), &lowered)?;
            if let Some(h) = Program::compile_hoisted(std::slice::from_ref(&lowered), 2).unwrap() {
                let pre = hoisted_fields(&h, x, n);
                check(&h.main, Fields::new(&pre, n, 0, n), &lowered)?;
            }
            Ok(())
        })
        .unwrap();
    // Not vacuous: on x86-64 and aarch64 every program is compiled to native code, and
    // on a CPU with AVX-512 many (those without library calls) to AVX-512 code.
    if cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) {
        assert_eq!(native_count.get(), 1500, "programs without native code");
    }
    if avx512 {
        println!("{} programs checked as AVX-512 code", avx512_count.get());
        assert!(
            avx512_count.get() > 300,
            "only {} programs as AVX-512 code",
            avx512_count.get()
        );
    }
    if avx2 {
        println!("{} programs checked as AVX2 code", avx2_count.get());
        assert!(
            avx2_count.get() > 300,
            "only {} programs as AVX2 code",
            avx2_count.get()
        );
    }
}

#[test]
fn programs_with_more_values_than_avx2_registers_keep_their_bits() {
    // The AVX2 back end keeps ten values in registers and the rest in stack slots. The random
    // programs above are small enough never to spill, so here sums of many distinct terms,
    // all alive until a second sum reads them again, force values onto the stack, through
    // every kind of operation. Each must give the baseline interpreter's bits (NaN for NaN)
    // on the edge points (NaN, ±∞, ±0, huge and tiny values), including the last group of one
    // to three points.
    let avx2 = cfg!(target_arch = "x86_64") && std::arch::is_x86_feature_detected!("avx2");
    if !common::isa_runs("avx2", avx2) {
        return;
    }
    use kpde::expr::{Backend, Simd};
    let terms = [
        "(x + K)*(rho - K/3)",
        "min(y*K, rho_x - K)",
        "max(rho*rho_y, x/K)",
        "if(x > K/10, rho, -y)",
        "abs(rho_x - K)*sign(y - K/7)",
        "sqrt(abs(x*K + rho))",
        "(rho + K)^3/(1 + y^2)",
        "if(rho <= rho_y && x != K, (y - K)^2, (x + K)^-1)",
        "(rho_x*K - y)^5 - (x - K)^-2",
    ];
    let defs = definitions();
    let pts = edge_points();
    let defs = &defs;
    let mut spilled = 0;
    for n_terms in [11, 14, 20, 29] {
        for shift in 0..terms.len() {
            let a: Vec<String> = (0..n_terms)
                .map(|k| terms[(k + shift) % terms.len()].replace('K', &format!("{}", k as f64 * 0.37 + 1.0)))
                .collect();
            let sum = a.iter().map(|t| format!("({t})")).collect::<Vec<_>>().join(" + ");
            let cross = (0..n_terms)
                .map(|k| format!("({})*({})", a[k], a[n_terms - 1 - k]))
                .collect::<Vec<_>>()
                .join(" - ");
            let text = format!("({sum})*({cross})/(1 + ({})^2)", a[0]);
            let e = defs.lower(&parse(&text).unwrap(), Allowed::FLUX).unwrap();
            for len in [pts.len(), pts.len() - 1, pts.len() - 2, pts.len() - 3, 3, 1] {
                let pts = &pts[..len];
                let (n, t, xs, rho, grads) = columns(pts);
                let (x, g) = (Fields::new(&xs, n, 0, n), Fields::new(&grads, n, 0, n));
                let mut p = Program::compile(std::slice::from_ref(&e), 2).unwrap();
                assert!(p.avx2_covers(), "{text}");
                let mut want = vec![0.0; n];
                p.set_native(false);
                p.set_simd(Simd::Baseline);
                p.eval_with(t, x, Fields::empty(), &rho, g, &mut [&mut want], false);
                assert!(p.set_backend(Backend::Avx2), "no AVX2 code for {text}");
                assert!(p.set_native(true));
                let mut got = vec![0.0; n];
                p.eval_with(t, x, Fields::empty(), &rho, g, &mut [&mut got], false);
                for (i, (u, v)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        u.to_bits() == v.to_bits() || (u.is_nan() && v.is_nan()),
                        "{text}\n{n} points, at point {i} {:?}: AVX2 {u}, interpreter {v}",
                        pts[i]
                    );
                }
                if p.registers() + p.inputs().len() > 10 {
                    spilled += 1;
                }
            }
        }
    }
    // Not vacuous: nearly all of them have more values than registers.
    assert!(spilled > 150, "only {spilled} programs spill");
}

#[test]
fn long_spans_of_an_exact_solution_outside_its_support_are_filled_with_the_same_bits() {
    // Series A's exact solution ψ(x + t) vanishes on about half the box. Evaluated with
    // folding over spans as long as the solver's error tracking uses, the spans proven
    // constant are filled instead of evaluated (Program::constant_span): the values must be
    // the plain evaluation's bits, and the fold counts must show the skipped work.
    let file = kpde::problem::load::load_file(
        "problems/burgers.kpde".as_ref(),
        &kpde::problem::load::Overrides::default(),
    )
    .unwrap();
    let exact = file.problem.exact.clone().unwrap();
    let grid = file.problem.grid(2f64.powi(-14)).unwrap();
    let n = grid.len();
    let xs: Vec<f64> = (0..n).map(|i| grid.coord(0, i)).collect();
    for t in [0.0, 0.123, 0.5] {
        let (mut plain, mut folded) = (vec![0.0; n], vec![f64::NAN; n]);
        exact.eval_block_with(t, Fields::new(&xs, n, 0, n), &mut plain, false);
        for p in (0..n).step_by(2048) {
            let len = 2048.min(n - p);
            exact.eval_block_with(t, Fields::new(&xs, n, p, len), &mut folded[p..p + len], true);
        }
        let same = plain.iter().zip(&folded).all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same, "t = {t}: filled spans differ from the evaluation");
        // The same with each span's coordinate ranges given (as the solver keeps them).
        let mut within = vec![f64::NAN; n];
        for p in (0..n).step_by(2048) {
            let len = 2048.min(n - p);
            let x = Fields::new(&xs, n, p, len);
            let bounds = kpde::expr::SpanBounds::of(x, Fields::empty());
            exact.eval_block_within(t, x, &bounds, &mut within[p..p + len], true);
        }
        let same = plain.iter().zip(&within).all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(
            same,
            "t = {t}: spans filled from kept ranges differ from the evaluation"
        );
        assert!(plain.iter().filter(|&&v| v == 0.0).count() > n / 3);
    }
    let (executed, full) = exact.fold_counts().unwrap();
    let skipped = 1.0 - executed as f64 / full as f64;
    assert!(
        skipped > 0.3,
        "only {:.0} % of the instructions skipped",
        100.0 * skipped
    );
}
