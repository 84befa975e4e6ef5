//! The slow, obviously-correct tree-walking evaluator: the oracle for faster evaluation.

use super::{Cmp, Expr};
use std::collections::HashMap;

/// How many arguments a built-in takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arity {
    /// Exactly this many.
    Exactly(usize),
    /// At least this many.
    AtLeast(usize),
}

impl Arity {
    /// Whether `n` arguments are acceptable.
    pub fn accepts(self, n: usize) -> bool {
        match self {
            Arity::Exactly(k) => n == k,
            Arity::AtLeast(k) => n >= k,
        }
    }
}

/// The built-in functions and their arities.
pub const BUILTINS: &[(&str, Arity)] = &[
    ("sin", Arity::Exactly(1)),
    ("cos", Arity::Exactly(1)),
    ("tan", Arity::Exactly(1)),
    ("asin", Arity::Exactly(1)),
    ("acos", Arity::Exactly(1)),
    ("atan", Arity::Exactly(1)),
    ("atan2", Arity::Exactly(2)),
    ("sinh", Arity::Exactly(1)),
    ("cosh", Arity::Exactly(1)),
    ("tanh", Arity::Exactly(1)),
    ("exp", Arity::Exactly(1)),
    ("ln", Arity::Exactly(1)),
    ("log10", Arity::Exactly(1)),
    ("sqrt", Arity::Exactly(1)),
    ("cbrt", Arity::Exactly(1)),
    ("abs", Arity::Exactly(1)),
    ("sign", Arity::Exactly(1)),
    ("floor", Arity::Exactly(1)),
    ("ceil", Arity::Exactly(1)),
    ("min", Arity::AtLeast(2)),
    ("max", Arity::AtLeast(2)),
    ("norm", Arity::AtLeast(1)),
    ("if", Arity::Exactly(3)),
];

/// Why an expression could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// A variable with no value.
    #[error("unknown name '{0}'")]
    UnknownVariable(String),
    /// A function that is neither built in nor provided.
    #[error("unknown function '{0}'")]
    UnknownFunction(String),
    /// Wrong number of arguments.
    #[error("{name} takes {expected} argument(s), got {got}")]
    Arity {
        /// Function.
        name: String,
        /// What it takes.
        expected: String,
        /// What it got.
        got: usize,
    },
}

/// sign(x): −1, 0 or 1 (and NaN for NaN).
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        x * 0.0
    }
}

fn truth(x: f64) -> bool {
    x != 0.0 && !x.is_nan()
}

/// Apply a built-in to evaluated arguments (arity already checked).
pub fn apply_builtin(name: &str, a: &[f64]) -> Option<f64> {
    Some(match name {
        "sin" => a[0].sin(),
        "cos" => a[0].cos(),
        "tan" => a[0].tan(),
        "asin" => a[0].asin(),
        "acos" => a[0].acos(),
        "atan" => a[0].atan(),
        "atan2" => a[0].atan2(a[1]),
        "sinh" => a[0].sinh(),
        "cosh" => a[0].cosh(),
        "tanh" => a[0].tanh(),
        "exp" => a[0].exp(),
        "ln" => a[0].ln(),
        "log10" => a[0].log10(),
        "sqrt" => a[0].sqrt(),
        "cbrt" => a[0].cbrt(),
        "abs" => a[0].abs(),
        "sign" => sign(a[0]),
        "floor" => a[0].floor(),
        "ceil" => a[0].ceil(),
        // NaN-propagating, unlike f64::min/max which drop a NaN operand.
        "min" => a[1..]
            .iter()
            .fold(a[0], |m, &v| if v < m || v.is_nan() { v } else { m }),
        "max" => a[1..]
            .iter()
            .fold(a[0], |m, &v| if v > m || v.is_nan() { v } else { m }),
        "norm" => a.iter().map(|v| v * v).sum::<f64>().sqrt(),
        _ => return None,
    })
}

/// Evaluate `e`; names are looked up in `vars` first, then `pi` and `e` are known.
/// Functions other than built-ins are looked up in `funcs` (name, arguments).
/// A shared sub-expression is evaluated once (its value is remembered for the call).
pub fn eval(
    e: &Expr,
    vars: &dyn Fn(&str) -> Option<f64>,
    funcs: &dyn Fn(&str, &[f64]) -> Option<f64>,
) -> Result<f64, EvalError> {
    ev(e, vars, funcs, &mut HashMap::new())
}

fn ev(
    e: &Expr,
    vars: &dyn Fn(&str) -> Option<f64>,
    funcs: &dyn Fn(&str, &[f64]) -> Option<f64>,
    memo: &mut HashMap<*const Expr, f64>,
) -> Result<f64, EvalError> {
    // The input is borrowed for the whole call, so no node's address is reused meanwhile.
    if let Some(&v) = memo.get(&(e as *const Expr)) {
        return Ok(v);
    }
    let v = node(e, vars, funcs, memo)?;
    memo.insert(e as *const Expr, v);
    Ok(v)
}

fn node(
    e: &Expr,
    vars: &dyn Fn(&str) -> Option<f64>,
    funcs: &dyn Fn(&str, &[f64]) -> Option<f64>,
    memo: &mut HashMap<*const Expr, f64>,
) -> Result<f64, EvalError> {
    let mut r = |x: &Expr| ev(x, vars, funcs, memo);
    Ok(match e {
        Expr::Num(v) => *v,
        Expr::Var(name) => match vars(name) {
            Some(v) => v,
            None => match name.as_str() {
                "pi" => std::f64::consts::PI,
                "e" => std::f64::consts::E,
                _ => return Err(EvalError::UnknownVariable(name.clone())),
            },
        },
        Expr::Neg(a) => -r(a)?,
        Expr::Add(a, b) => r(a)? + r(b)?,
        Expr::Sub(a, b) => r(a)? - r(b)?,
        Expr::Mul(a, b) => r(a)? * r(b)?,
        Expr::Div(a, b) => r(a)? / r(b)?,
        // A literal integer exponent up to 16 means repeated multiplication (x^3 = x·x·x),
        // as in the compiled code; any other exponent is powf.
        Expr::Pow(a, b) => match **b {
            Expr::Num(k) if k.fract() == 0.0 && k.abs() <= 16.0 => r(a)?.powi(k as i32),
            _ => r(a)?.powf(r(b)?),
        },
        Expr::Cmp(op, a, b) => {
            let (x, y) = (r(a)?, r(b)?);
            let t = match op {
                Cmp::Lt => x < y,
                Cmp::Le => x <= y,
                Cmp::Gt => x > y,
                Cmp::Ge => x >= y,
                Cmp::Eq => x == y,
                Cmp::Ne => x != y,
            };
            if t {
                1.0
            } else {
                0.0
            }
        }
        Expr::And(a, b) => (truth(r(a)?) && truth(r(b)?)) as u8 as f64,
        Expr::Or(a, b) => (truth(r(a)?) || truth(r(b)?)) as u8 as f64,
        Expr::Not(a) => (!truth(r(a)?)) as u8 as f64,
        Expr::Call(name, args) => {
            if let Some((_, arity)) = BUILTINS.iter().find(|(n, _)| n == name) {
                if !arity.accepts(args.len()) {
                    let expected = match arity {
                        Arity::Exactly(k) => format!("{k}"),
                        Arity::AtLeast(k) => format!("at least {k}"),
                    };
                    return Err(EvalError::Arity {
                        name: name.clone(),
                        expected,
                        got: args.len(),
                    });
                }
                if name == "if" {
                    // Only the chosen branch is evaluated.
                    return if truth(r(&args[0])?) { r(&args[1]) } else { r(&args[2]) };
                }
                let vals: Vec<f64> = args.iter().map(|a| r(a)).collect::<Result<_, _>>()?;
                apply_builtin(name, &vals).expect("every listed built-in is implemented")
            } else {
                let vals: Vec<f64> = args.iter().map(|a| r(a)).collect::<Result<_, _>>()?;
                funcs(name, &vals).ok_or_else(|| EvalError::UnknownFunction(name.clone()))?
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::super::parse;
    use super::*;

    fn val(s: &str) -> f64 {
        let x = 0.7;
        eval(
            &parse(s).unwrap(),
            &|n| match n {
                "x" => Some(x),
                _ => None,
            },
            &|_, _| None,
        )
        .unwrap()
    }

    #[test]
    fn arithmetic_is_real_and_powers_are_mathematical() {
        assert_eq!(val("9/16"), 0.5625);
        assert_eq!(val("2^-12"), 0.000244140625);
        assert_eq!(val("2^3^2"), 512.0);
        assert_eq!(val("(2^3)^2"), 64.0);
        assert_eq!(val("-x^2"), -(0.7f64 * 0.7));
        assert_eq!(val("-2^2"), -4.0);
        assert_eq!(val("2^-3^2"), 2f64.powi(-9));
        assert_eq!(val("1/3"), 1.0 / 3.0);
        assert_eq!(val("7/2*2"), 7.0);
        assert_eq!(val("1e-3 + 2.5"), 2.501);
        assert_eq!(val("pi"), std::f64::consts::PI);
        assert_eq!(val("e"), std::f64::consts::E);
    }

    #[test]
    fn functions_comparisons_and_if() {
        // A literal integer exponent is repeated multiplication (powi), not powf.
        assert_eq!(val("max(0, 1 - x)^6"), (1.0f64 - 0.7).powi(std::hint::black_box(6)));
        assert_eq!(val("max(0, 1 - x)^6.5"), (1.0f64 - 0.7).powf(6.5));
        assert_eq!(val("min(3, 1, 2)"), 1.0);
        assert_eq!(val("norm(3, 4)"), 5.0);
        assert_eq!(val("if(x < 0.5, 1, 2)"), 2.0);
        assert_eq!(val("if(x >= 0.5 && x != 1, 10, 20)"), 10.0);
        assert_eq!(val("sign(-3) + sign(0) + sign(2)"), 0.0);
        assert_eq!(val("atan2(1, 1)"), std::f64::consts::FRAC_PI_4);
        // if evaluates only the chosen branch: the other may be invalid there.
        assert_eq!(val("if(x > 0, sqrt(x), sqrt(-1))"), 0.7f64.sqrt());
    }

    #[test]
    fn unknown_names_and_wrong_arity_are_reported() {
        let e = |s: &str| eval(&parse(s).unwrap(), &|_| None, &|_, _| None).unwrap_err();
        assert_eq!(e("y + 1"), EvalError::UnknownVariable("y".into()));
        assert_eq!(e("foo(1)"), EvalError::UnknownFunction("foo".into()));
        assert!(matches!(e("sin(1, 2)"), EvalError::Arity { got: 2, .. }));
        assert!(matches!(e("max(1)"), EvalError::Arity { got: 1, .. }));
    }

    #[test]
    fn min_and_max_propagate_nan() {
        assert!(apply_builtin("max", &[0.0, f64::NAN]).unwrap().is_nan());
        assert!(apply_builtin("min", &[f64::NAN, 0.0]).unwrap().is_nan());
    }
}
