//! evalexpr's operator tree → [`Expr`].

use super::{Cmp, Expr};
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

/// Longest expression text accepted (characters).
pub const MAX_TEXT: usize = 100_000;
/// Deepest nesting accepted, of parentheses in the text and of operations in the tree.
pub const MAX_DEPTH: usize = 400;

/// Depth of a tree, without recursion (so that a pathological tree cannot overflow the stack).
pub fn depth(e: &Expr) -> usize {
    let mut stack = vec![(e, 1usize)];
    let mut max = 0;
    while let Some((x, d)) = stack.pop() {
        max = max.max(d);
        stack.extend(x.children().into_iter().map(|c| (c, d + 1)));
    }
    max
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
    let e = convert(&tree).map_err(err)?;
    let d = depth(&e);
    if d > MAX_DEPTH {
        return Err(err(format!(
            "the expression's tree is {d} operations deep (a long chain such as a + a + … nests too), \
             more than the limit of {MAX_DEPTH}; split it into [functions] helpers"
        )));
    }
    Ok(e)
}

fn b(e: Expr) -> Box<Expr> {
    Box::new(e)
}

fn two(node: &N) -> Result<(Expr, Expr), String> {
    match node.children() {
        [l, r] => Ok((convert(l)?, convert(r)?)),
        _ => Err(format!("operator {} needs two operands", node.operator())),
    }
}

fn one(node: &N) -> Result<Expr, String> {
    match node.children() {
        [a] => convert(a),
        _ => Err(format!("operator {} needs one operand", node.operator())),
    }
}

fn convert(node: &N) -> Result<Expr, String> {
    use Operator as O;
    Ok(match node.operator() {
        O::RootNode => match node.children() {
            [child] => convert(child)?,
            [] => return Err("empty parentheses".into()),
            _ => return Err("unexpected juxtaposition; an operator is missing".into()),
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
            other => return Err(format!("{other} is not a number")),
        },
        O::VariableIdentifierRead { identifier } => Expr::Var(identifier.clone()),
        O::FunctionIdentifier { identifier } => {
            let args = match node.children() {
                [arg] => match arg.operator() {
                    O::RootNode => match arg.children() {
                        [] => vec![],
                        [inner] if matches!(inner.operator(), O::Tuple) => {
                            inner.children().iter().map(convert).collect::<Result<_, _>>()?
                        }
                        [inner] => vec![convert(inner)?],
                        _ => return Err(format!("malformed arguments of {identifier}")),
                    },
                    _ => {
                        return Err(format!(
                            "'{identifier}' is followed by an operand without an operator; \
                             write a function call as {identifier}(...) and a product with *"
                        ))
                    }
                },
                _ => return Err(format!("malformed call of {identifier}")),
            };
            Expr::Call(identifier.clone(), args)
        }
        O::Tuple => return Err("a comma-separated list is only allowed as the arguments of a function".into()),
        O::Mod => return Err("the remainder operator % is not supported".into()),
        O::Chain => return Err("';' is not allowed: an expression is a single formula".into()),
        O::Assign
        | O::AddAssign
        | O::SubAssign
        | O::MulAssign
        | O::DivAssign
        | O::ModAssign
        | O::ExpAssign
        | O::AndAssign
        | O::OrAssign
        | O::VariableIdentifierWrite { .. } => {
            return Err("assignment is not allowed in an expression (use [params] or [functions])".into())
        }
    })
}

/// evalexpr nests `^` to the left and binds unary minus tighter than `^`; a parenthesised
/// group is its own root node. Collect an unparenthesised chain a ^ e1 ^ … ^ ek and fold it
/// from the right, so that `a^b^c = a^(b^c)` and an exponent written `-e^rest` means
/// `-(e^rest)` (so `2^-x^2 = 2^(-(x^2))`), as in mathematics.
fn power_chain(node: &N) -> Result<Expr, String> {
    // Elements right to left: e_k, …, e_1, then the base a.
    let mut rev = Vec::new();
    let mut cur = node;
    while matches!(cur.operator(), Operator::Exp) {
        match cur.children() {
            [l, r] => {
                rev.push(r);
                cur = l;
            }
            _ => return Err("operator ^ needs two operands".into()),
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
