//! Symbolic differentiation.
//!
//! Rules for every built-in: the chain rule for smooth functions; `abs(u)' = sign(u)·u'`;
//! `sign`, `floor`, `ceil` and comparisons have derivative 0 (almost everywhere);
//! `min`, `max` and `if` are differentiated branch by branch (at a tie, `min`/`max` take the
//! first argument's derivative, the branch they return); powers distinguish a constant
//! exponent (`c·u^(c−1)·u'`), a constant base (`a^v·ln a·v'`) and the general case
//! `u^v·(v'·ln u + v·u'/u)`. The result is simplified.

use super::simplify::simplify_shared;
use super::{Cmp, Expr, Sub};
use std::collections::HashMap;

fn b(e: Expr) -> Sub {
    Sub::new(e)
}
fn n(v: f64) -> Sub {
    b(Expr::Num(v))
}
fn call(f: &str, args: Vec<Sub>) -> Sub {
    b(Expr::Call(f.to_string(), args))
}
fn mul(x: Sub, y: Sub) -> Sub {
    b(Expr::Mul(x, y))
}
fn div(x: Sub, y: Sub) -> Sub {
    b(Expr::Div(x, y))
}
fn add(x: Sub, y: Sub) -> Sub {
    b(Expr::Add(x, y))
}
fn sub(x: Sub, y: Sub) -> Sub {
    b(Expr::Sub(x, y))
}
fn pow(x: Sub, y: Sub) -> Sub {
    b(Expr::Pow(x, y))
}
fn neg(x: Sub) -> Sub {
    b(Expr::Neg(x))
}
fn sq(x: Sub) -> Sub {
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
/// (helpers inlined, `diff` expanded). A shared sub-expression is differentiated once and
/// its derivative shared; the parts of `e` the rules copy (u and v of (u·v)′ = u′v + uv′)
/// are shared with `e`, not copied.
pub fn diff(e: &Expr, v: &str) -> Expr {
    let mut memo = Memo {
        v,
        depends: HashMap::new(),
        derivative: HashMap::new(),
    };
    let de = memo.d(&b(e.clone()));
    Sub::unwrap_or_clone(simplify_shared(&de, &mut HashMap::new()))
}

/// What is known so far: which nodes mention the variable, and their derivatives (keyed by
/// node, with the node kept so that no address is reused while the maps live).
struct Memo<'v> {
    v: &'v str,
    depends: HashMap<*const Expr, (Sub, bool)>,
    derivative: HashMap<*const Expr, (Sub, Sub)>,
}

impl Memo<'_> {
    fn depends(&mut self, e: &Sub) -> bool {
        if let Some((_, known)) = self.depends.get(&Sub::as_ptr(e)) {
            return *known;
        }
        let out = match &**e {
            Expr::Num(_) => false,
            Expr::Var(w) => w == self.v,
            Expr::Neg(a) | Expr::Not(a) => self.depends(a),
            Expr::Add(x, y)
            | Expr::Sub(x, y)
            | Expr::Mul(x, y)
            | Expr::Div(x, y)
            | Expr::Pow(x, y)
            | Expr::Cmp(_, x, y)
            | Expr::And(x, y)
            | Expr::Or(x, y) => {
                let dx = self.depends(x);
                self.depends(y) || dx
            }
            Expr::Call(_, args) => args.iter().any(|a| self.depends(a)),
        };
        self.depends.insert(Sub::as_ptr(e), (e.clone(), out));
        out
    }

    fn d(&mut self, e: &Sub) -> Sub {
        if let Some((_, done)) = self.derivative.get(&Sub::as_ptr(e)) {
            return done.clone();
        }
        let out = self.rule(e);
        self.derivative.insert(Sub::as_ptr(e), (e.clone(), out.clone()));
        out
    }

    fn rule(&mut self, e: &Sub) -> Sub {
        if !self.depends(e) {
            return n(0.0);
        }
        match &**e {
            Expr::Num(_) => n(0.0),
            Expr::Var(w) => n(if w == self.v { 1.0 } else { 0.0 }),
            Expr::Neg(a) => neg(self.d(a)),
            Expr::Add(x, y) => add(self.d(x), self.d(y)),
            Expr::Sub(x, y) => sub(self.d(x), self.d(y)),
            Expr::Mul(x, y) => {
                let (dx, dy) = (self.d(x), self.d(y));
                add(mul(dx, y.clone()), mul(x.clone(), dy))
            }
            Expr::Div(x, y) => {
                if !self.depends(y) {
                    div(self.d(x), y.clone())
                } else {
                    let (dx, dy) = (self.d(x), self.d(y));
                    div(sub(mul(dx, y.clone()), mul(x.clone(), dy)), sq(y.clone()))
                }
            }
            Expr::Pow(x, y) => {
                if !self.depends(y) {
                    // c·u^(c−1)·u'
                    let exponent = match &**y {
                        Expr::Num(c) => n(c - 1.0),
                        _ => sub(y.clone(), n(1.0)),
                    };
                    mul(mul(y.clone(), pow(x.clone(), exponent)), self.d(x))
                } else if !self.depends(x) {
                    mul(mul(e.clone(), call("ln", vec![x.clone()])), self.d(y))
                } else {
                    let (dx, dy) = (self.d(x), self.d(y));
                    let inner = add(mul(dy, call("ln", vec![x.clone()])), div(mul(y.clone(), dx), x.clone()));
                    mul(e.clone(), inner)
                }
            }
            Expr::Cmp(..) | Expr::And(..) | Expr::Or(..) | Expr::Not(..) => n(0.0),
            Expr::Call(f, args) => self.call_rule(f, args),
        }
    }

    fn call_rule(&mut self, f: &str, a: &[Sub]) -> Sub {
        let u = || a[0].clone();
        let du = self.d(&a[0]);
        let chain = |outer: Sub| mul(outer, du.clone());
        match f {
            "sin" => chain(call("cos", vec![u()])),
            "cos" => chain(neg(call("sin", vec![u()]))),
            "tan" => chain(add(n(1.0), sq(call("tan", vec![u()])))),
            "asin" => chain(div(n(1.0), call("sqrt", vec![sub(n(1.0), sq(u()))]))),
            "acos" => chain(neg(div(n(1.0), call("sqrt", vec![sub(n(1.0), sq(u()))])))),
            "atan" => chain(div(n(1.0), add(n(1.0), sq(u())))),
            "atan2" => {
                // atan2(p, q) = angle of (q, p): d = (q·p' − p·q') / (p² + q²)
                let (p, q) = (a[0].clone(), a[1].clone());
                let (dp, dq) = (du.clone(), self.d(&q));
                div(sub(mul(q.clone(), dp), mul(p.clone(), dq)), add(sq(p), sq(q)))
            }
            "sinh" => chain(call("cosh", vec![u()])),
            "cosh" => chain(call("sinh", vec![u()])),
            "tanh" => chain(sub(n(1.0), sq(call("tanh", vec![u()])))),
            "exp" => chain(call("exp", vec![u()])),
            "ln" => div(du, u()),
            "log10" => div(du, mul(u(), n(std::f64::consts::LN_10))),
            "sqrt" => div(du, mul(n(2.0), call("sqrt", vec![u()]))),
            "cbrt" => div(du, mul(n(3.0), sq(call("cbrt", vec![u()])))),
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
                let cond = b(Expr::Cmp(op, a[0].clone(), rest.clone()));
                let drest = self.d(&rest);
                call("if", vec![cond, du, drest])
            }
            "norm" => {
                let mut num = mul(a[0].clone(), du);
                for x in &a[1..] {
                    let dx = self.d(x);
                    num = add(num, mul(x.clone(), dx));
                }
                div(num, call("norm", a.to_vec()))
            }
            "if" => {
                let (d1, d2) = (self.d(&a[1]), self.d(&a[2]));
                call("if", vec![a[0].clone(), d1, d2])
            }
            other => panic!("diff: '{other}' is not a built-in; helpers must be inlined first"),
        }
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
