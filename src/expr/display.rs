//! Printing expressions in the problem-file syntax, with as few parentheses as the
//! precedence rules allow (`-x^2` means `-(x^2)`, `a^b^c` means `a^(b^c)`).

use super::{Cmp, Expr};
use std::collections::HashMap;
use std::fmt;

/// Names of shared sub-expressions while printing let-style ([`Expr::shared_display`]).
type Names = HashMap<*const Expr, String>;

/// Expressions up to this many nodes (expanded) print on one line.
const INLINE_NODES: usize = 200;

fn number(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v:?}")
    }
}

// Binding strength: larger binds tighter.
const OR: u8 = 1;
const AND: u8 = 2;
const CMP: u8 = 3;
const SUM: u8 = 4;
const PRODUCT: u8 = 5;
const NEG: u8 = 6;
const POW: u8 = 7;
const ATOM: u8 = 8;

fn strength(e: &Expr) -> u8 {
    match e {
        Expr::Num(v) if *v < 0.0 || (*v == 0.0 && v.is_sign_negative()) => NEG,
        Expr::Num(_) | Expr::Var(_) | Expr::Call(..) => ATOM,
        Expr::Or(..) => OR,
        Expr::And(..) => AND,
        Expr::Cmp(..) => CMP,
        Expr::Add(..) | Expr::Sub(..) => SUM,
        Expr::Mul(..) | Expr::Div(..) => PRODUCT,
        Expr::Neg(..) | Expr::Not(..) => NEG,
        Expr::Pow(..) => POW,
    }
}

fn named<'n>(x: &Expr, names: Option<&'n Names>) -> Option<&'n String> {
    names.and_then(|n| n.get(&(x as *const Expr)))
}

fn write(e: &Expr, f: &mut fmt::Formatter<'_>, names: Option<&Names>) -> fmt::Result {
    // A named child is printed as its name (an atom).
    let sub = |f: &mut fmt::Formatter<'_>, x: &Expr| -> fmt::Result {
        match named(x, names) {
            Some(n) => write!(f, "{n}"),
            None => write(x, f, names),
        }
    };
    let wrap = |f: &mut fmt::Formatter<'_>, x: &Expr, min: u8| -> fmt::Result {
        if named(x, names).is_none() && strength(x) < min {
            write!(f, "(")?;
            sub(f, x)?;
            write!(f, ")")
        } else {
            sub(f, x)
        }
    };
    match e {
        Expr::Num(v) => write!(f, "{}", number(*v)),
        Expr::Var(v) => write!(f, "{v}"),
        Expr::Neg(a) => {
            write!(f, "-")?;
            // -x^2 is -(x^2): a power needs no parentheses after a minus sign.
            wrap(f, a, NEG + 1)
        }
        Expr::Not(a) => {
            write!(f, "!")?;
            wrap(f, a, ATOM)
        }
        Expr::Add(x, y) | Expr::Sub(x, y) => {
            wrap(f, x, SUM)?;
            write!(f, "{}", if matches!(e, Expr::Add(..)) { " + " } else { " - " })?;
            wrap(f, y, SUM + 1)
        }
        Expr::Mul(x, y) | Expr::Div(x, y) => {
            wrap(f, x, PRODUCT)?;
            write!(f, "{}", if matches!(e, Expr::Mul(..)) { "*" } else { "/" })?;
            wrap(f, y, PRODUCT + 1)
        }
        Expr::Pow(x, y) => {
            wrap(f, x, ATOM)?;
            write!(f, "^")?;
            wrap(f, y, POW)
        }
        Expr::Cmp(op, x, y) => {
            let s = match op {
                Cmp::Lt => " < ",
                Cmp::Le => " <= ",
                Cmp::Gt => " > ",
                Cmp::Ge => " >= ",
                Cmp::Eq => " == ",
                Cmp::Ne => " != ",
            };
            wrap(f, x, CMP + 1)?;
            write!(f, "{s}")?;
            wrap(f, y, CMP + 1)
        }
        Expr::And(x, y) => {
            wrap(f, x, AND)?;
            write!(f, " && ")?;
            wrap(f, y, AND + 1)
        }
        Expr::Or(x, y) => {
            wrap(f, x, OR)?;
            write!(f, " || ")?;
            wrap(f, y, OR + 1)
        }
        Expr::Call(name, args) => {
            write!(f, "{name}(")?;
            for (i, a) in args.iter().enumerate() {
                if i > 0 {
                    write!(f, ", ")?;
                }
                sub(f, a)?;
            }
            write!(f, ")")
        }
    }
}

impl fmt::Display for Expr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write(self, f, None)
    }
}

/// One node printed with its named children as names.
struct WithNames<'a>(&'a Expr, &'a Names);

impl fmt::Display for WithNames<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write(self.0, f, Some(self.1))
    }
}

impl Expr {
    /// The expression as text that stays short when parts of it are shared: up to
    /// 200 nodes (expanded) on one line, as [`Display`](fmt::Display) prints it;
    /// beyond that let-style, every sub-expression used more than once named `_1`, `_2`, … on
    /// a line of its own (`let _1 = …`, in the order they are needed) and the whole last
    /// (`in …`). Lines after the first start with `indent`.
    pub fn shared_display(&self, indent: &str) -> String {
        if self.tree_size() <= INLINE_NODES {
            return self.to_string();
        }
        let mut uses: HashMap<*const Expr, usize> = HashMap::new();
        self.visit(&mut |e| {
            for c in e.children() {
                *uses.entry(c as *const Expr).or_default() += 1;
            }
        });
        // Post-order: a part is named after the parts it uses.
        let mut order: Vec<&Expr> = Vec::new();
        let mut done: std::collections::HashSet<*const Expr> = Default::default();
        let mut stack = vec![(self, false)];
        while let Some((e, expanded)) = stack.pop() {
            let key = e as *const Expr;
            if expanded {
                if done.insert(key) {
                    order.push(e);
                }
                continue;
            }
            if done.contains(&key) {
                continue;
            }
            stack.push((e, true));
            stack.extend(e.children().into_iter().rev().map(|c| (c, false)));
        }
        let mut names = Names::new();
        let mut lines = Vec::new();
        for e in order {
            let shared = uses.get(&(e as *const Expr)).is_some_and(|&u| u > 1);
            if shared && !matches!(e, Expr::Num(_) | Expr::Var(_)) {
                let name = format!("_{}", names.len() + 1);
                lines.push(format!("let {name} = {}", WithNames(e, &names)));
                names.insert(e as *const Expr, name);
            }
        }
        lines.push(format!("in {}", WithNames(self, &names)));
        lines.join(&format!("\n{indent}"))
    }
}

#[cfg(test)]
mod tests {
    use super::super::parse;

    #[test]
    fn printing_round_trips() {
        for s in [
            "-x^2",
            "(-x)^2",
            "2^3^2",
            "(2^3)^2",
            "a - (b - c)",
            "a/(b*c)",
            "-(a + b)*c",
            "if(x < 1 && y >= 2 || !(z == 0), sin(x), max(0, 1 - r)^6)",
            "x^(-2)",
            "2*x + 0.5625",
        ] {
            let e = parse(s).unwrap();
            let printed = e.to_string();
            assert_eq!(parse(&printed).unwrap(), e, "{s} printed as {printed}");
        }
        assert_eq!(parse("-x^2").unwrap().to_string(), "-x^2");
        assert_eq!(parse("a - (b - c)").unwrap().to_string(), "a - (b - c)");
    }
}
