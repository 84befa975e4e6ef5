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
use std::collections::HashSet;
use std::sync::Arc;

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

/// A shared sub-expression: helpers substitute their arguments by reference, and
/// differentiation reuses the parts it copies, so an expression is a DAG whose size is
/// its number of distinct nodes ([`Expr::size`]), not that of the expanded tree.
pub type Sub = Arc<Expr>;

/// An expression with real arithmetic (a DAG of shared [`Sub`]s).
///
/// Every traversal in kpde (lowering, simplification, `diff`, the compilers, the evaluator,
/// printing with [`Expr::shared_display`]) visits a shared node once: eight nested Newton
/// steps, each using its argument four times, stay a few hundred nodes instead of 4⁸ copies.
#[derive(Clone, Debug, PartialEq)]
pub enum Expr {
    /// A number.
    Num(f64),
    /// A named variable, parameter or constant.
    Var(String),
    /// −a
    Neg(Sub),
    /// a + b
    Add(Sub, Sub),
    /// a − b
    Sub(Sub, Sub),
    /// a · b
    Mul(Sub, Sub),
    /// a / b
    Div(Sub, Sub),
    /// a ^ b
    Pow(Sub, Sub),
    /// a ∘ b for a comparison ∘ (1 or 0).
    Cmp(Cmp, Sub, Sub),
    /// Logical and of two conditions (non-zero is true).
    And(Sub, Sub),
    /// Logical or.
    Or(Sub, Sub),
    /// Logical not.
    Not(Sub),
    /// A call of a built-in function, a helper, `if`, `norm` or `diff`.
    Call(String, Vec<Sub>),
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
            Expr::Call(_, args) => args.iter().map(|a| &**a).collect(),
        }
    }

    /// Pre-order traversal, each distinct node once (a node shared by several parents is
    /// visited at its first occurrence only).
    pub fn visit(&self, f: &mut dyn FnMut(&Expr)) {
        let mut seen: HashSet<*const Expr> = HashSet::new();
        let mut stack = vec![self];
        while let Some(e) = stack.pop() {
            if !seen.insert(e as *const Expr) {
                continue;
            }
            f(e);
            // Reversed, so the first child is visited first.
            stack.extend(e.children().into_iter().rev());
        }
    }

    /// Number of distinct nodes (a shared sub-expression counts once).
    pub fn size(&self) -> usize {
        let mut n = 0;
        self.visit(&mut |_| n += 1);
        n
    }

    /// Number of nodes of the expanded tree (a shared sub-expression counts at every use),
    /// saturating at `usize::MAX`: what printing the expression in one line would write.
    pub fn tree_size(&self) -> usize {
        let mut memo: std::collections::HashMap<*const Expr, usize> = std::collections::HashMap::new();
        fn go(e: &Expr, memo: &mut std::collections::HashMap<*const Expr, usize>) -> usize {
            if let Some(&n) = memo.get(&(e as *const Expr)) {
                return n;
            }
            let n = e
                .children()
                .into_iter()
                .fold(1usize, |acc, c| acc.saturating_add(go(c, memo)));
            memo.insert(e as *const Expr, n);
            n
        }
        go(self, &mut memo)
    }
}
