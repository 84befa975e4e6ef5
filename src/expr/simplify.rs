//! Algebraic simplification and constant folding.
//!
//! The rules are the ones that keep values unchanged wherever the original expression is
//! finite (`a + 0 → a`, `a·1 → a`, `a^1 → a`, `−(−a) → a`, `if` with a constant condition, …)
//! plus `0·a → 0` and `a^0 → 1`, which symbolic derivatives produce in bulk. Constant
//! sub-expressions are folded with the same arithmetic as the evaluator, and only when the
//! result is finite, so `1/0` stays visible instead of becoming a silent infinity.

use super::eval::{eval, BUILTINS};
use super::{Expr, Sub};
use std::collections::HashMap;

fn num(e: &Expr) -> Option<f64> {
    match e {
        Expr::Num(v) => Some(*v),
        _ => None,
    }
}

fn b(e: Expr) -> Sub {
    Sub::new(e)
}

/// The expression a shared node stands for, taken out of its `Arc` (a shallow copy when it
/// is shared: its children stay shared).
fn take(e: Sub) -> Expr {
    Sub::unwrap_or_clone(e)
}

/// Simplify an expression bottom-up. A shared sub-expression is simplified once and its
/// result shared in turn.
pub fn simplify(e: &Expr) -> Expr {
    let mut memo = HashMap::new();
    take(simplify_shared(&b(e.clone()), &mut memo))
}

/// [`simplify`] of a shared node, with the results so far (keyed by node; the key's `Arc` is
/// kept with the result so that no address is reused while the map lives).
pub(crate) fn simplify_shared(e: &Sub, memo: &mut HashMap<*const Expr, (Sub, Sub)>) -> Sub {
    if let Some((_, done)) = memo.get(&Sub::as_ptr(e)) {
        return done.clone();
    }
    let mut s = |x: &Sub| simplify_shared(x, memo);
    let node = match &**e {
        Expr::Num(_) | Expr::Var(_) => return e.clone(),
        Expr::Neg(a) => Expr::Neg(s(a)),
        Expr::Not(a) => Expr::Not(s(a)),
        Expr::Add(x, y) => Expr::Add(s(x), s(y)),
        Expr::Sub(x, y) => Expr::Sub(s(x), s(y)),
        Expr::Mul(x, y) => Expr::Mul(s(x), s(y)),
        Expr::Div(x, y) => Expr::Div(s(x), s(y)),
        Expr::Pow(x, y) => Expr::Pow(s(x), s(y)),
        Expr::Cmp(op, x, y) => Expr::Cmp(*op, s(x), s(y)),
        Expr::And(x, y) => Expr::And(s(x), s(y)),
        Expr::Or(x, y) => Expr::Or(s(x), s(y)),
        Expr::Call(f, args) => Expr::Call(f.clone(), args.iter().map(&mut s).collect()),
    };
    let out = b(rewrite(node));
    memo.insert(Sub::as_ptr(e), (e.clone(), out.clone()));
    out
}

/// The value of `e` if all its operands are numbers and the result is finite (constant
/// folding of the simplifier; "fold" elsewhere in kpde names the block-wise interval
/// skipping of compiled programs, `--no-fold`).
fn constant_value(e: &Expr) -> Option<f64> {
    let all_num = match e {
        Expr::Num(_) => return num(e),
        Expr::Var(_) => false,
        // A call of a helper (not yet inlined) is not folded; the evaluator would not know it.
        Expr::Call(f, args)
            if !BUILTINS
                .iter()
                .any(|(name, arity)| name == f && arity.accepts(args.len())) =>
        {
            false
        }
        _ => e.children().iter().all(|c| num(c).is_some()),
    };
    if !all_num {
        return None;
    }
    let v = eval(e, &|_| None, &|_, _| None).ok()?;
    v.is_finite().then_some(v)
}

/// 1/c if c is a power of two (so that x/c == x·(1/c) exactly for every x), else None.
fn exact_reciprocal(c: f64) -> Option<f64> {
    if c == 0.0 || !c.is_finite() {
        return None;
    }
    let r = 1.0 / c;
    // c = ±2^k with both c and 1/c normal: the mantissa bits are zero.
    let mantissa = |v: f64| v.to_bits() & ((1u64 << 52) - 1);
    (mantissa(c) == 0 && mantissa(r) == 0 && c.is_normal() && r.is_normal()).then_some(r)
}

fn is(e: &Expr, v: f64) -> bool {
    num(e) == Some(v)
}

/// One rewrite at the root, children already simplified.
fn rewrite(e: Expr) -> Expr {
    if let Some(v) = constant_value(&e) {
        return Expr::Num(v);
    }
    match e {
        Expr::Neg(a) => match take(a) {
            Expr::Neg(inner) => take(inner),
            Expr::Sub(x, y) => Expr::Sub(y, x),
            other => Expr::Neg(b(other)),
        },
        Expr::Add(x, y) => {
            if is(&x, 0.0) {
                take(y)
            } else if is(&y, 0.0) {
                take(x)
            } else if let Expr::Neg(ny) = &*y {
                rewrite(Expr::Sub(x, ny.clone()))
            } else if let Expr::Neg(nx) = &*x {
                rewrite(Expr::Sub(y, nx.clone()))
            } else {
                Expr::Add(x, y)
            }
        }
        Expr::Sub(x, y) => {
            if is(&y, 0.0) {
                take(x)
            } else if is(&x, 0.0) {
                rewrite(Expr::Neg(y))
            } else if let Expr::Neg(ny) = &*y {
                rewrite(Expr::Add(x, ny.clone()))
            } else {
                Expr::Sub(x, y)
            }
        }
        Expr::Mul(x, y) => {
            if is(&x, 0.0) || is(&y, 0.0) {
                Expr::Num(0.0)
            } else if is(&x, 1.0) {
                take(y)
            } else if is(&y, 1.0) {
                take(x)
            } else if is(&x, -1.0) {
                rewrite(Expr::Neg(y))
            } else if is(&y, -1.0) {
                rewrite(Expr::Neg(x))
            } else {
                match (&*x, &*y) {
                    // Numbers to the left, negations outward.
                    // (Two numbers reach here only when their product is not finite: leave them.)
                    (xx, Expr::Num(_)) if num(xx).is_none() => rewrite(Expr::Mul(y, x)),
                    (Expr::Neg(xx), _) => rewrite(Expr::Neg(b(rewrite(Expr::Mul(xx.clone(), y))))),
                    (_, Expr::Neg(yy)) => rewrite(Expr::Neg(b(rewrite(Expr::Mul(x, yy.clone()))))),
                    (Expr::Num(c1), Expr::Mul(p, q)) if num(p).is_some() => {
                        let c = c1 * num(p).unwrap();
                        rewrite(Expr::Mul(b(Expr::Num(c)), q.clone()))
                    }
                    _ => Expr::Mul(x, y),
                }
            }
        }
        Expr::Div(x, y) => {
            if is(&y, 1.0) {
                take(x)
            } else if is(&x, 0.0) && num(&y).is_some_and(|v| v != 0.0 && v.is_finite()) {
                Expr::Num(0.0)
            } else if let Some(r) = num(&y).and_then(exact_reciprocal) {
                // Dividing by a power of two is multiplying by its exact reciprocal.
                rewrite(Expr::Mul(b(Expr::Num(r)), x))
            } else {
                match &*x {
                    Expr::Neg(xx) => rewrite(Expr::Neg(b(rewrite(Expr::Div(xx.clone(), y))))),
                    _ => Expr::Div(x, y),
                }
            }
        }
        Expr::Pow(x, y) => {
            if is(&y, 1.0) {
                take(x)
            } else if is(&y, 0.0) {
                Expr::Num(1.0)
            } else {
                Expr::Pow(x, y)
            }
        }
        Expr::Call(f, args) if f == "if" => {
            if let Some(c) = num(&args[0]) {
                let truth = c != 0.0 && !c.is_nan();
                let mut args = args;
                return take(if truth {
                    args.swap_remove(1)
                } else {
                    args.swap_remove(2)
                });
            }
            // The same node, or the same expression (compared as trees, which the bound on
            // the expanded size keeps linear in what is compared).
            if Sub::ptr_eq(&args[1], &args[2]) || (args[1].tree_size() <= 100_000 && args[1] == args[2]) {
                let mut args = args;
                return take(args.swap_remove(1));
            }
            Expr::Call(f, args)
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::super::parse;
    use super::*;

    fn simp(s: &str) -> Expr {
        simplify(&parse(s).unwrap())
    }

    #[test]
    fn folding_and_identities() {
        assert_eq!(simp("9/16"), Expr::Num(0.5625));
        assert_eq!(simp("x*1 + 0"), parse("x").unwrap());
        assert_eq!(simp("0*sin(x) + x^1"), parse("x").unwrap());
        assert_eq!(simp("-(-x)"), parse("x").unwrap());
        assert_eq!(simp("x^0"), Expr::Num(1.0));
        assert_eq!(simp("if(1 < 2, x, y)"), parse("x").unwrap());
        assert_eq!(simp("if(x < 2, y, y)"), parse("y").unwrap());
        assert_eq!(simp("x*2*3"), simp("6*x"));
        assert_eq!(simp("max(0, 1 - 2)"), Expr::Num(0.0));
        assert_eq!(simp("2*pi"), simp("2*pi")); // pi is not a literal: left alone
                                                // Non-finite constants are not folded.
        assert_eq!(simp("1/0"), parse("1/0").unwrap());
        assert_eq!(simp("x - -y"), parse("x + y").unwrap());
        assert_eq!(simp("x/0.5"), simp("2*x"));
        assert_eq!(simp("x/4"), simp("0.25*x"));
        assert_eq!(simp("x/3"), parse("x/3").unwrap());
        // Found by fuzzing: a non-finite product of two numbers used to swap them forever.
        let e = simp("(91e308/16) * 3");
        assert!(matches!(e, Expr::Mul(..)), "{e:?}");
    }
}
