//! Symbolic differentiation.
//!
//! Rules for every built-in: the chain rule for smooth functions; `abs(u)' = sign(u)·u'`;
//! `sign`, `floor`, `ceil` and comparisons have derivative 0 (almost everywhere);
//! `min`, `max` and `if` are differentiated branch by branch (at a tie, `min`/`max` take the
//! first argument's derivative, the branch they return); powers distinguish a constant
//! exponent (`c·u^(c−1)·u'`), a constant base (`a^v·ln a·v'`) and the general case
//! `u^v·(v'·ln u + v·u'/u)`. The result is simplified.

use super::simplify::simplify;
use super::{Cmp, Expr};

fn b(e: Expr) -> Box<Expr> {
    Box::new(e)
}
fn n(v: f64) -> Expr {
    Expr::Num(v)
}
fn call(f: &str, args: Vec<Expr>) -> Expr {
    Expr::Call(f.to_string(), args)
}
fn mul(x: Expr, y: Expr) -> Expr {
    Expr::Mul(b(x), b(y))
}
fn div(x: Expr, y: Expr) -> Expr {
    Expr::Div(b(x), b(y))
}
fn add(x: Expr, y: Expr) -> Expr {
    Expr::Add(b(x), b(y))
}
fn sub(x: Expr, y: Expr) -> Expr {
    Expr::Sub(b(x), b(y))
}
fn pow(x: Expr, y: Expr) -> Expr {
    Expr::Pow(b(x), b(y))
}
fn sq(x: Expr) -> Expr {
    pow(x, n(2.0))
}

/// True if `e` mentions the variable `v`.
pub fn depends_on(e: &Expr, v: &str) -> bool {
    let mut found = false;
    e.visit(&mut |x| {
        if let Expr::Var(name) = x {
            found |= name == v;
        }
    });
    found
}

/// ∂e/∂v, simplified. `e` must be fully lowered: only variables, numbers and built-ins
/// (helpers inlined, `diff` expanded).
pub fn diff(e: &Expr, v: &str) -> Expr {
    simplify(&d(e, v))
}

fn d(e: &Expr, v: &str) -> Expr {
    if !depends_on(e, v) {
        return n(0.0);
    }
    match e {
        Expr::Num(_) => n(0.0),
        Expr::Var(w) => n(if w == v { 1.0 } else { 0.0 }),
        Expr::Neg(a) => Expr::Neg(b(d(a, v))),
        Expr::Add(x, y) => add(d(x, v), d(y, v)),
        Expr::Sub(x, y) => sub(d(x, v), d(y, v)),
        Expr::Mul(x, y) => add(mul(d(x, v), (**y).clone()), mul((**x).clone(), d(y, v))),
        Expr::Div(x, y) => {
            if !depends_on(y, v) {
                div(d(x, v), (**y).clone())
            } else {
                div(
                    sub(mul(d(x, v), (**y).clone()), mul((**x).clone(), d(y, v))),
                    sq((**y).clone()),
                )
            }
        }
        Expr::Pow(x, y) => {
            let (u, w) = ((**x).clone(), (**y).clone());
            if !depends_on(y, v) {
                // c·u^(c−1)·u'
                let exponent = match &w {
                    Expr::Num(c) => n(c - 1.0),
                    _ => sub(w.clone(), n(1.0)),
                };
                mul(mul(w, pow(u, exponent)), d(x, v))
            } else if !depends_on(x, v) {
                mul(mul(e.clone(), call("ln", vec![u])), d(y, v))
            } else {
                let inner = add(mul(d(y, v), call("ln", vec![u.clone()])), div(mul(w, d(x, v)), u));
                mul(e.clone(), inner)
            }
        }
        Expr::Cmp(..) | Expr::And(..) | Expr::Or(..) | Expr::Not(..) => n(0.0),
        Expr::Call(f, args) => d_call(f, args, v),
    }
}

fn d_call(f: &str, a: &[Expr], v: &str) -> Expr {
    let u = || a[0].clone();
    let du = || d(&a[0], v);
    let chain = |outer: Expr| mul(outer, du());
    match f {
        "sin" => chain(call("cos", vec![u()])),
        "cos" => chain(Expr::Neg(b(call("sin", vec![u()])))),
        "tan" => chain(add(n(1.0), sq(call("tan", vec![u()])))),
        "asin" => chain(div(n(1.0), call("sqrt", vec![sub(n(1.0), sq(u()))]))),
        "acos" => chain(Expr::Neg(b(div(n(1.0), call("sqrt", vec![sub(n(1.0), sq(u()))]))))),
        "atan" => chain(div(n(1.0), add(n(1.0), sq(u())))),
        "atan2" => {
            // atan2(p, q) = angle of (q, p): d = (q·p' − p·q') / (p² + q²)
            let (p, q) = (a[0].clone(), a[1].clone());
            div(
                sub(mul(q.clone(), d(&p, v)), mul(p.clone(), d(&q, v))),
                add(sq(p), sq(q)),
            )
        }
        "sinh" => chain(call("cosh", vec![u()])),
        "cosh" => chain(call("sinh", vec![u()])),
        "tanh" => chain(sub(n(1.0), sq(call("tanh", vec![u()])))),
        "exp" => chain(call("exp", vec![u()])),
        "ln" => div(du(), u()),
        "log10" => div(du(), mul(u(), n(std::f64::consts::LN_10))),
        "sqrt" => div(du(), mul(n(2.0), call("sqrt", vec![u()]))),
        "cbrt" => div(du(), mul(n(3.0), sq(call("cbrt", vec![u()])))),
        "abs" => chain(call("sign", vec![u()])),
        "sign" | "floor" | "ceil" => n(0.0),
        "min" | "max" => {
            // min(a, rest) = if(a <= min(rest), a, min(rest)), branch-wise.
            let rest = if a.len() == 2 {
                a[1].clone()
            } else {
                call(f, a[1..].to_vec())
            };
            let op = if f == "min" { Cmp::Le } else { Cmp::Ge };
            let cond = Expr::Cmp(op, b(a[0].clone()), b(rest.clone()));
            call("if", vec![cond, d(&a[0], v), d(&rest, v)])
        }
        "norm" => {
            let mut num = mul(a[0].clone(), d(&a[0], v));
            for x in &a[1..] {
                num = add(num, mul(x.clone(), d(x, v)));
            }
            div(num, call("norm", a.to_vec()))
        }
        "if" => call("if", vec![a[0].clone(), d(&a[1], v), d(&a[2], v)]),
        other => panic!("diff: '{other}' is not a built-in; helpers must be inlined first"),
    }
}

#[cfg(test)]
mod tests {
    use super::super::{eval, parse};
    use super::*;

    fn at(e: &Expr, x: f64) -> f64 {
        eval(e, &|n| (n == "x").then_some(x), &|_, _| None).unwrap()
    }

    #[test]
    fn textbook_derivatives() {
        let cases: &[(&str, &str)] = &[
            ("x^3", "3*x^2"),
            ("sin(x)*x", "cos(x)*x + sin(x)"),
            ("exp(2*x)", "2*exp(2*x)"),
            ("ln(x)", "1/x"),
            ("x^x", "x^x*(ln(x) + 1)"),
            ("2^x", "2^x*ln(2)"),
            ("abs(x - 1)", "sign(x - 1)"),
            ("max(0, 1 - x)^2", "-2*max(0, 1 - x)*if(x < 1, 1, 0)"),
            ("norm(x, 2*x)", "5*x/norm(x, 2*x)"),
            ("atan2(x, 1)", "1/(x^2 + 1)"),
            ("if(x > 1, x^2, 3*x)", "if(x > 1, 2*x, 3)"),
            ("sqrt(x)", "1/(2*sqrt(x))"),
            ("cbrt(x)", "1/(3*cbrt(x)^2)"),
            ("log10(x)", "1/(x*ln(10))"),
            ("min(x, 2, x^2)", "if(x <= min(2, x^2), 1, if(2 <= x^2, 0, 2*x))"),
        ];
        for &(f, df) in cases {
            let got = diff(&parse(f).unwrap(), "x");
            let want = parse(df).unwrap();
            for x in [0.3, 0.7, 1.6, 2.5] {
                let (g, w) = (at(&got, x), at(&want, x));
                assert!((g - w).abs() <= 1e-12 * w.abs().max(1.0), "d/dx {f} at {x}: {g} vs {w}");
            }
        }
    }

    #[test]
    fn constants_and_other_variables_give_zero() {
        assert_eq!(diff(&parse("y^2 + 3").unwrap(), "x"), Expr::Num(0.0));
        assert_eq!(diff(&parse("floor(x) + sign(x)").unwrap(), "x"), Expr::Num(0.0));
    }
}
