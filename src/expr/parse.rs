//! evalexpr's operator tree → [`Expr`].

use super::{Cmp, Expr, Sub};
use evalexpr::{build_operator_tree, DefaultNumericTypes, Node, Operator, Value};

/// A parse failure: the text and what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot read expression '{text}': {message}")]
pub struct ParseError {
    /// The expression as written.
    pub text: String,
    /// What is wrong.
    pub message: String,
}

type N = Node<DefaultNumericTypes>;

/// What is wrong with the operator tree evalexpr built (the `message` of a [`ParseError`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
enum Syntax {
    #[error("operator {operator} needs {needs}")]
    Operands { operator: String, needs: &'static str },
    #[error("empty parentheses")]
    EmptyParentheses,
    #[error("unexpected juxtaposition; an operator is missing")]
    Juxtaposition,
    #[error("{0} is not a number")]
    NotANumber(String),
    #[error("malformed arguments of {0}")]
    MalformedArguments(String),
    #[error(
        "'{0}' is followed by an operand without an operator; write a function call as {0}(...) and a product with *"
    )]
    MissingOperator(String),
    #[error("malformed call of {0}")]
    MalformedCall(String),
    #[error("a comma-separated list is only allowed as the arguments of a function")]
    Tuple,
    #[error("the remainder operator % is not supported")]
    Remainder,
    #[error("';' is not allowed: an expression is a single formula")]
    Chain,
    #[error("assignment is not allowed in an expression (use [params] or [functions])")]
    Assignment,
}

/// Longest expression text accepted (characters).
pub const MAX_TEXT: usize = 100_000;
/// Deepest nesting accepted, of parentheses in the text and of operations in the tree.
pub const MAX_DEPTH: usize = 400;

/// Depth of an expression, without recursion (so that a pathological one cannot overflow
/// the stack), each shared node once at the greatest depth it is reached at first.
pub fn depth(e: &Expr) -> usize {
    // Post-order with the depth below each distinct node memoised.
    let mut below: std::collections::HashMap<*const Expr, usize> = std::collections::HashMap::new();
    let mut stack = vec![(e, false)];
    while let Some((x, done)) = stack.pop() {
        let key = x as *const Expr;
        if below.contains_key(&key) {
            continue;
        }
        let kids = x.children();
        if done {
            let d = 1 + kids.iter().map(|c| below[&(*c as *const Expr)]).max().unwrap_or(0);
            below.insert(key, d);
        } else {
            stack.push((x, true));
            stack.extend(kids.into_iter().map(|c| (c, false)));
        }
    }
    below[&(e as *const Expr)]
}

/// Parse an expression string.
pub fn parse(text: &str) -> Result<Expr, ParseError> {
    let err = |message: String| ParseError {
        text: if text.len() > 200 {
            format!("{}…", text.chars().take(200).collect::<String>())
        } else {
            text.to_string()
        },
        message,
    };
    if text.trim().is_empty() {
        return Err(err("the expression is empty".into()));
    }
    // Resource guards before the (recursive) parser runs.
    if text.len() > MAX_TEXT {
        return Err(err(format!(
            "the expression has {} characters, more than the limit of {MAX_TEXT}; use [functions] helpers",
            text.len()
        )));
    }
    let (mut level, mut deepest) = (0usize, 0usize);
    let mut unary_run = 0usize;
    let mut longest_unary = 0usize;
    for c in text.chars() {
        match c {
            '(' => {
                level += 1;
                deepest = deepest.max(level);
            }
            ')' => level = level.saturating_sub(1),
            _ => {}
        }
        if c == '-' || c == '!' {
            unary_run += 1;
            longest_unary = longest_unary.max(unary_run);
        } else if !c.is_whitespace() {
            unary_run = 0;
        }
    }
    if deepest > MAX_DEPTH || longest_unary > MAX_DEPTH {
        return Err(err(format!(
            "the expression nests {} levels deep, more than the limit of {MAX_DEPTH}",
            deepest.max(longest_unary)
        )));
    }
    let tree = build_operator_tree::<DefaultNumericTypes>(text).map_err(|e| err(e.to_string()))?;
    let e = convert(&tree).map_err(|s| err(s.to_string()))?;
    let d = depth(&e);
    if d > MAX_DEPTH {
        return Err(err(format!(
            "the expression's tree is {d} operations deep (a long chain such as a + a + … nests too), \
             more than the limit of {MAX_DEPTH}; split it into [functions] helpers"
        )));
    }
    Ok(e)
}

fn b(e: Expr) -> Sub {
    Sub::new(e)
}

fn two(node: &N) -> Result<(Expr, Expr), Syntax> {
    match node.children() {
        [l, r] => Ok((convert(l)?, convert(r)?)),
        _ => Err(Syntax::Operands {
            operator: node.operator().to_string(),
            needs: "two operands",
        }),
    }
}

fn one(node: &N) -> Result<Expr, Syntax> {
    match node.children() {
        [a] => convert(a),
        _ => Err(Syntax::Operands {
            operator: node.operator().to_string(),
            needs: "one operand",
        }),
    }
}

fn convert(node: &N) -> Result<Expr, Syntax> {
    use Operator as O;
    Ok(match node.operator() {
        O::RootNode => match node.children() {
            [child] => convert(child)?,
            [] => return Err(Syntax::EmptyParentheses),
            _ => return Err(Syntax::Juxtaposition),
        },
        O::Add => {
            let (l, r) = two(node)?;
            Expr::Add(b(l), b(r))
        }
        O::Sub => {
            let (l, r) = two(node)?;
            Expr::Sub(b(l), b(r))
        }
        O::Mul => {
            let (l, r) = two(node)?;
            Expr::Mul(b(l), b(r))
        }
        O::Div => {
            let (l, r) = two(node)?;
            Expr::Div(b(l), b(r))
        }
        O::Neg => Expr::Neg(b(one(node)?)),
        O::Not => Expr::Not(b(one(node)?)),
        O::Exp => power_chain(node)?,
        O::Eq | O::Neq | O::Gt | O::Lt | O::Geq | O::Leq => {
            let (l, r) = two(node)?;
            let op = match node.operator() {
                O::Eq => Cmp::Eq,
                O::Neq => Cmp::Ne,
                O::Gt => Cmp::Gt,
                O::Lt => Cmp::Lt,
                O::Geq => Cmp::Ge,
                _ => Cmp::Le,
            };
            Expr::Cmp(op, b(l), b(r))
        }
        O::And => {
            let (l, r) = two(node)?;
            Expr::And(b(l), b(r))
        }
        O::Or => {
            let (l, r) = two(node)?;
            Expr::Or(b(l), b(r))
        }
        O::Const { value } => match value {
            Value::Int(i) => Expr::Num(*i as f64),
            Value::Float(f) => Expr::Num(*f),
            Value::Boolean(t) => Expr::Num(if *t { 1.0 } else { 0.0 }),
            other => return Err(Syntax::NotANumber(other.to_string())),
        },
        O::VariableIdentifierRead { identifier } => Expr::Var(identifier.clone()),
        O::FunctionIdentifier { identifier } => {
            let args = match node.children() {
                [arg] => match arg.operator() {
                    O::RootNode => match arg.children() {
                        [] => vec![],
                        [inner] if matches!(inner.operator(), O::Tuple) => inner
                            .children()
                            .iter()
                            .map(|c| convert(c).map(b))
                            .collect::<Result<_, _>>()?,
                        [inner] => vec![b(convert(inner)?)],
                        _ => return Err(Syntax::MalformedArguments(identifier.clone())),
                    },
                    _ => return Err(Syntax::MissingOperator(identifier.clone())),
                },
                _ => return Err(Syntax::MalformedCall(identifier.clone())),
            };
            Expr::Call(identifier.clone(), args)
        }
        O::Tuple => return Err(Syntax::Tuple),
        O::Mod => return Err(Syntax::Remainder),
        O::Chain => return Err(Syntax::Chain),
        O::Assign
        | O::AddAssign
        | O::SubAssign
        | O::MulAssign
        | O::DivAssign
        | O::ModAssign
        | O::ExpAssign
        | O::AndAssign
        | O::OrAssign
        | O::VariableIdentifierWrite { .. } => return Err(Syntax::Assignment),
    })
}

/// evalexpr nests `^` to the left and binds unary minus tighter than `^`; a parenthesised
/// group is its own root node. Collect an unparenthesised chain a ^ e1 ^ … ^ ek and fold it
/// from the right, so that `a^b^c = a^(b^c)` and an exponent written `-e^rest` means
/// `-(e^rest)` (so `2^-x^2 = 2^(-(x^2))`), as in mathematics.
fn power_chain(node: &N) -> Result<Expr, Syntax> {
    // Elements right to left: e_k, …, e_1, then the base a.
    let mut rev = Vec::new();
    let mut cur = node;
    while matches!(cur.operator(), Operator::Exp) {
        match cur.children() {
            [l, r] => {
                rev.push(r);
                cur = l;
            }
            _ => {
                return Err(Syntax::Operands {
                    operator: "^".into(),
                    needs: "two operands",
                })
            }
        }
    }
    let base = convert(cur)?;
    let mut acc: Option<Expr> = None;
    for &e in rev.iter() {
        acc = Some(match acc {
            None => convert(e)?,
            Some(rest) => match (e.operator(), e.children()) {
                (Operator::Neg, [inner]) => Expr::Neg(b(Expr::Pow(b(convert(inner)?), b(rest)))),
                _ => Expr::Pow(b(convert(e)?), b(rest)),
            },
        });
    }
    Ok(Expr::Pow(b(base), b(acc.expect("a power chain has an exponent"))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn structure_of_power_chains() {
        let p = |s: &str| parse(s).unwrap();
        let n = |v: f64| b(Expr::Num(v));
        let x = || b(Expr::Var("x".into()));
        assert_eq!(p("2^3^2"), Expr::Pow(n(2.0), b(Expr::Pow(n(3.0), n(2.0)))));
        assert_eq!(p("(2^3)^2"), Expr::Pow(b(Expr::Pow(n(2.0), n(3.0))), n(2.0)));
        assert_eq!(p("-x^2"), Expr::Neg(b(Expr::Pow(x(), n(2.0)))));
        assert_eq!(p("2^-x^2"), Expr::Pow(n(2.0), b(Expr::Neg(b(Expr::Pow(x(), n(2.0)))))));
        assert_eq!(
            p("2^(-x)^2"),
            Expr::Pow(n(2.0), b(Expr::Pow(b(Expr::Neg(x())), n(2.0))))
        );
    }

    #[test]
    fn calls_and_errors() {
        assert_eq!(parse("f()").unwrap(), Expr::Call("f".into(), vec![]));
        match parse("max(0, 1 - r)").unwrap() {
            Expr::Call(name, args) => {
                assert_eq!(name, "max");
                assert_eq!(args.len(), 2);
            }
            other => panic!("{other:?}"),
        }
        for bad in [
            "", "  ", "x y", "a = 1", "a; b", "(a, b)", "5 % 2", "\"s\"", "1 +", "sin(x",
        ] {
            let e = parse(bad).unwrap_err();
            assert_eq!(e.text, bad);
            assert!(!e.message.is_empty());
        }
    }
}
