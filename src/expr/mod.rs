//! Expressions of problem files: parsed with evalexpr, translated into kpde's own tree
//! ([`Expr`]) with real (f64) arithmetic and the mathematical meaning of `^`.
//!
//! evalexpr is used only as a parser. Its evaluator does integer arithmetic on integer
//! literals (`9/16` is 0) and nests `^` to the left; kpde's tree fixes both: every literal
//! is an f64, `a^b^c` means `a^(b^c)`, `-x^2` means `-(x^2)` and `2^-x^2` means `2^(-(x^2))`.
//!
//! The layers, in the order a problem file goes through them:
//! - [`parse`]: text → [`Expr`];
//! - [`Definitions`]: params and helpers; lowering checks every name against what the key
//!   may use, inlines helpers, expands `diff` ([`diff()`]) and simplifies ([`simplify()`]);
//! - [`slots_used`]: which of t, x, ρ and ∇ρ an expression really reads;
//! - [`Program`]: compilation to block code; [`eval()`] is the slow tree-walking oracle it
//!   is tested against.

mod compile;
mod diff;
mod display;
mod eval;
mod lower;
pub mod names;
mod parse;
mod simplify;

pub use compile::{Backend, CompileError, Hoisted, Program, Simd, SpanBounds, Timed, BLOCK};
pub use diff::{depends_on, diff};
pub use eval::{apply_builtin, eval, sign, Arity, EvalError, BUILTINS};
pub use lower::{slots_used, substitute, Allowed, Definitions, ErrorKind, Helper, LangError, MAX_NODES};
pub use names::Slot;
pub use parse::{parse, ParseError};
pub use simplify::simplify;

/// Comparison operators; a comparison is 1.0 when true and 0.0 when false.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Cmp {
    /// `<`
    Lt,
    /// `<=`
    Le,
    /// `>`
    Gt,
    /// `>=`
    Ge,
    /// `==`
    Eq,
    /// `!=`
    Ne,
}

/// An expression tree with real arithmetic.
#[derive(Clone, Debug, PartialEq)]
pub enum Expr {
    /// A number.
    Num(f64),
    /// A named variable, parameter or constant.
    Var(String),
    /// −a
    Neg(Box<Expr>),
    /// a + b
    Add(Box<Expr>, Box<Expr>),
    /// a − b
    Sub(Box<Expr>, Box<Expr>),
    /// a · b
    Mul(Box<Expr>, Box<Expr>),
    /// a / b
    Div(Box<Expr>, Box<Expr>),
    /// a ^ b
    Pow(Box<Expr>, Box<Expr>),
    /// a ∘ b for a comparison ∘ (1 or 0).
    Cmp(Cmp, Box<Expr>, Box<Expr>),
    /// Logical and of two conditions (non-zero is true).
    And(Box<Expr>, Box<Expr>),
    /// Logical or.
    Or(Box<Expr>, Box<Expr>),
    /// Logical not.
    Not(Box<Expr>),
    /// A call of a built-in function, a helper, `if`, `norm` or `diff`.
    Call(String, Vec<Expr>),
}

impl Expr {
    /// Every variable name the expression mentions (sorted, without duplicates).
    pub fn variables(&self) -> Vec<String> {
        let mut out = Vec::new();
        self.visit(&mut |e| {
            if let Expr::Var(v) = e {
                out.push(v.clone());
            }
        });
        out.sort();
        out.dedup();
        out
    }

    /// Every function name the expression calls (sorted, without duplicates).
    pub fn functions(&self) -> Vec<String> {
        let mut out = Vec::new();
        self.visit(&mut |e| {
            if let Expr::Call(f, _) = e {
                out.push(f.clone());
            }
        });
        out.sort();
        out.dedup();
        out
    }

    /// The direct sub-expressions, in order.
    pub fn children(&self) -> Vec<&Expr> {
        match self {
            Expr::Num(_) | Expr::Var(_) => vec![],
            Expr::Neg(a) | Expr::Not(a) => vec![a],
            Expr::Add(a, b)
            | Expr::Sub(a, b)
            | Expr::Mul(a, b)
            | Expr::Div(a, b)
            | Expr::Pow(a, b)
            | Expr::Cmp(_, a, b)
            | Expr::And(a, b)
            | Expr::Or(a, b) => vec![a, b],
            Expr::Call(_, args) => args.iter().collect(),
        }
    }

    /// Pre-order traversal.
    pub fn visit(&self, f: &mut dyn FnMut(&Expr)) {
        f(self);
        for c in self.children() {
            c.visit(f);
        }
    }

    /// Number of nodes.
    pub fn size(&self) -> usize {
        let mut n = 0;
        self.visit(&mut |_| n += 1);
        n
    }
}
