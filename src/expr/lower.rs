//! From parsed text to a closed expression: params become numbers, helpers are inlined,
//! `diff` is expanded, names are checked against what each key may use, and the result is
//! simplified.
//!
//! Helpers are lowered once each, in terms of their own arguments, and substituted at every
//! call; this is what lets `"dpsi(s)" = "diff(psi(s), s)"` differentiate with respect to the
//! helper's argument before `s` is replaced by `x + t`. A helper body may use its arguments,
//! params, `pi`, `e`, built-ins and other helpers, but not the problem's variables (pass
//! them as arguments); a helper that reaches itself through any chain of calls is an error
//! naming the cycle.

use super::diff::diff;
use super::eval::{Arity, BUILTINS};
use super::names::{is_variable_in_some_dimension, names, slot_name, slot_of, Slot};
use super::simplify::simplify;
use super::{parse, Expr, Sub};
use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};
use std::fmt;

/// Largest expression (in tree nodes) that helper inlining and differentiation may produce.
pub const MAX_NODES: usize = 500_000;

/// Which problem variables an expression may use, and what to call the place in messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Allowed {
    /// `t`.
    pub t: bool,
    /// The coordinates.
    pub x: bool,
    /// `rho` and its gradient components.
    pub rho: bool,
    /// What the expression is, for messages ("the flux f", "the initial data", …).
    pub what: &'static str,
}

impl Allowed {
    /// The flux f: everything.
    pub const FLUX: Allowed = Allowed {
        t: true,
        x: true,
        rho: true,
        what: "the flux f",
    };
    /// Initial data: coordinates only.
    pub const INITIAL: Allowed = Allowed {
        t: false,
        x: true,
        rho: false,
        what: "the initial data",
    };
    /// The exact solution: t and coordinates.
    pub const EXACT: Allowed = Allowed {
        t: true,
        x: true,
        rho: false,
        what: "the exact solution",
    };
    /// A constant (params, h, ε, …): no variables.
    pub const CONSTANT: Allowed = Allowed {
        t: false,
        x: false,
        rho: false,
        what: "a constant",
    };

    fn permits(&self, slot: Slot) -> bool {
        match slot {
            Slot::T => self.t,
            Slot::X(_) => self.x,
            Slot::Rho | Slot::Grad(_) => self.rho,
        }
    }
}

/// What is wrong with an expression or a definition.
#[derive(Clone, Debug, PartialEq)]
pub enum ErrorKind {
    /// The text is not an expression.
    Parse(String),
    /// A name that is defined nowhere.
    UnknownName {
        /// The name.
        name: String,
        /// Names that would be accepted here.
        allowed: Vec<String>,
    },
    /// A problem variable where it may not be used (`rho` in the initial data, …).
    NotAllowed {
        /// The name.
        name: String,
        /// Where ("the initial data").
        what: &'static str,
        /// Names that would be accepted here.
        allowed: Vec<String>,
    },
    /// A coordinate or gradient component beyond the problem's dimension.
    BeyondDimension {
        /// The name.
        name: String,
        /// The problem's dimension.
        dim: usize,
        /// Names that would be accepted here.
        allowed: Vec<String>,
    },
    /// A function that is neither built in nor a helper.
    UnknownFunction {
        /// The name.
        name: String,
        /// Built-ins and helpers.
        known: Vec<String>,
    },
    /// Wrong number of arguments.
    Arity {
        /// The function.
        name: String,
        /// What it takes.
        expected: String,
        /// What it got.
        got: usize,
    },
    /// Helpers calling each other in a circle.
    Recursion {
        /// The helpers on the cycle, first repeated at the end.
        cycle: Vec<String>,
    },
    /// `diff`'s second argument is not a variable.
    DiffVariable {
        /// What was written.
        got: String,
        /// Why it is not acceptable.
        why: String,
    },
    /// A helper body mentions a name that is not one of its arguments.
    OuterName {
        /// The helper.
        helper: String,
        /// The name.
        name: String,
        /// The helper's arguments.
        formals: Vec<String>,
    },
    /// A malformed helper signature, param name or value.
    Definition(String),
    /// A constant that evaluates to NaN or ±∞.
    NotFinite {
        /// The value.
        value: f64,
    },
    /// Inlining or differentiation nested the expression beyond a depth limit.
    TooDeep {
        /// The depth reached.
        depth: usize,
        /// The limit.
        limit: usize,
    },
    /// Inlining or differentiation produced an expression beyond [`MAX_NODES`].
    TooLarge {
        /// The size reached.
        nodes: usize,
        /// The limit.
        limit: usize,
    },
}

fn list(v: &[String]) -> String {
    if v.is_empty() {
        "(none)".into()
    } else {
        v.join(", ")
    }
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ErrorKind::Parse(m) => write!(f, "{m}"),
            ErrorKind::UnknownName { name, allowed } => {
                write!(
                    f,
                    "unknown name '{name}'; the names allowed here are: {}",
                    list(allowed)
                )
            }
            ErrorKind::NotAllowed { name, what, allowed } => write!(
                f,
                "'{name}' cannot be used in {what}; the names allowed there are: {}",
                list(allowed)
            ),
            ErrorKind::BeyondDimension { name, dim, allowed } => write!(
                f,
                "'{name}' does not exist in a problem with dim = {dim}; the names allowed here are: {}",
                list(allowed)
            ),
            ErrorKind::UnknownFunction { name, known } => {
                write!(f, "unknown function '{name}'; known functions: {}", list(known))
            }
            ErrorKind::Arity { name, expected, got } => {
                write!(f, "'{name}' takes {expected} argument(s) but is given {got}")
            }
            ErrorKind::Recursion { cycle } => write!(
                f,
                "helpers may not call themselves, directly or indirectly: {}",
                cycle.join(" → ")
            ),
            ErrorKind::DiffVariable { got, why } => write!(
                f,
                "the second argument of diff must be a variable to differentiate by; got '{got}' ({why})"
            ),
            ErrorKind::OuterName { helper, name, formals } => write!(
                f,
                "helper '{helper}' uses '{name}', which is not one of its arguments ({}), a param or a \
                 constant; pass it as an argument",
                list(formals)
            ),
            ErrorKind::Definition(m) => write!(f, "{m}"),
            ErrorKind::NotFinite { value } => write!(f, "the value is {value}, not a finite number"),
            ErrorKind::TooDeep { depth, limit } => write!(
                f,
                "after inlining helpers and expanding diff the expression nests {depth} operations deep, more \
                 than the limit of {limit}"
            ),
            ErrorKind::TooLarge { nodes, limit } => write!(
                f,
                "after inlining helpers and expanding diff the expression has {nodes} nodes, more than \
                 the limit of {limit}"
            ),
        }
    }
}

/// An error with the problem-file key and text it belongs to (when known).
#[derive(Clone, Debug, PartialEq)]
pub struct LangError {
    /// The key, e.g. `pde.f` or `functions."psi(s)"`.
    pub key: Option<String>,
    /// The expression text.
    pub text: Option<String>,
    /// What is wrong.
    pub kind: ErrorKind,
}

impl LangError {
    fn bare(kind: ErrorKind) -> Self {
        LangError {
            key: None,
            text: None,
            kind,
        }
    }
    fn at(mut self, key: &str, text: &str) -> Self {
        if self.key.is_none() {
            self.key = Some(key.to_string());
            self.text = Some(text.to_string());
        }
        self
    }
}

impl fmt::Display for LangError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.key, &self.text) {
            (Some(k), Some(t)) => write!(f, "in {k} = \"{t}\": {}", self.kind),
            (Some(k), None) => write!(f, "in {k}: {}", self.kind),
            _ => write!(f, "{}", self.kind),
        }
    }
}

impl std::error::Error for LangError {}

/// A helper function from `[functions]`.
#[derive(Clone, Debug)]
pub struct Helper {
    /// Its name.
    pub name: String,
    /// Its arguments.
    pub formals: Vec<String>,
    /// The key as written, e.g. `psi(s)`.
    pub signature: String,
    /// The body as written.
    pub text: String,
    body: Expr,
}

/// Params and helpers of one problem, for a given dimension.
#[derive(Debug)]
pub struct Definitions {
    dim: usize,
    params: Vec<(String, f64)>,
    helpers: Vec<Helper>,
    index: HashMap<String, usize>,
    lowered: RefCell<Vec<Option<Expr>>>,
    stack: RefCell<Vec<usize>>,
}

fn is_identifier(s: &str) -> bool {
    let mut c = s.chars();
    matches!(c.next(), Some(ch) if ch.is_ascii_alphabetic() || ch == '_')
        && c.all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
}

fn builtin(name: &str) -> Option<Arity> {
    BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, a)| *a)
}

fn arity_text(a: Arity) -> String {
    match a {
        Arity::Exactly(k) => format!("{k}"),
        Arity::AtLeast(k) => format!("at least {k}"),
    }
}

enum Scope<'a> {
    Key(Allowed),
    Helper(&'a Helper),
}

impl Definitions {
    /// No params, no helpers.
    pub fn new(dim: usize) -> Self {
        Definitions {
            dim,
            params: Vec::new(),
            helpers: Vec::new(),
            index: HashMap::new(),
            lowered: RefCell::new(Vec::new()),
            stack: RefCell::new(Vec::new()),
        }
    }

    /// The space dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The params defined so far, in order.
    pub fn params(&self) -> &[(String, f64)] {
        &self.params
    }

    /// The helpers, in order.
    pub fn helpers(&self) -> &[Helper] {
        &self.helpers
    }

    fn reserved(&self, name: &str) -> Option<String> {
        if slot_of(name, self.dim).is_some() || is_variable_in_some_dimension(name) {
            Some(format!("'{name}' is the name of a problem variable"))
        } else if name == "pi" || name == "e" {
            Some(format!("'{name}' is a built-in constant"))
        } else if builtin(name).is_some() || name == "diff" {
            Some(format!("'{name}' is a built-in function"))
        } else if self.params.iter().any(|(p, _)| p == name) {
            Some(format!("'{name}' is already a param"))
        } else if self.index.contains_key(name) {
            Some(format!("'{name}' is already a helper function"))
        } else {
            None
        }
    }

    /// Define a param from a constant expression (which may use earlier params).
    pub fn add_param_expr(&mut self, name: &str, text: &str) -> Result<f64, LangError> {
        let key = format!("params.{name}");
        let value = self.constant(text).map_err(|e| e.at(&key, text))?;
        self.add_param(name, value).map_err(|e| e.at(&key, text))?;
        Ok(value)
    }

    /// Define a param with a value.
    pub fn add_param(&mut self, name: &str, value: f64) -> Result<(), LangError> {
        let key = format!("params.{name}");
        if !is_identifier(name) {
            return Err(LangError::bare(ErrorKind::Definition(format!(
                "'{name}' is not a valid name (letters, digits and _, starting with a letter)"
            )))
            .at(&key, &value.to_string()));
        }
        if let Some(why) = self.reserved(name) {
            return Err(LangError::bare(ErrorKind::Definition(format!(
                "cannot define a param here: {why}"
            ))));
        }
        if !value.is_finite() {
            return Err(LangError::bare(ErrorKind::NotFinite { value }));
        }
        self.params.push((name.to_string(), value));
        Ok(())
    }

    /// Define a helper from its signature `name(a, b, …)` and body. Bodies are checked by
    /// [`check_helpers`](Self::check_helpers) once all are defined (they may call helpers
    /// defined later).
    pub fn add_helper(&mut self, signature: &str, text: &str) -> Result<(), LangError> {
        let key = format!("functions.\"{signature}\"");
        let bad = |m: String| LangError::bare(ErrorKind::Definition(m)).at(&key, text);
        let sig = signature.trim();
        let (name, rest) = sig.split_once('(').ok_or_else(|| {
            bad(format!(
                "a helper's key must look like name(arg1, arg2, …), e.g. \"psi(s)\"; got \"{signature}\""
            ))
        })?;
        let name = name.trim();
        let inner = rest.strip_suffix(')').ok_or_else(|| {
            bad(format!(
                "the key \"{signature}\" must end with ')' after the argument list"
            ))
        })?;
        if !is_identifier(name) {
            return Err(bad(format!("'{name}' is not a valid function name")));
        }
        if let Some(why) = self.reserved(name) {
            return Err(bad(format!("cannot define a helper here: {why}")));
        }
        let formals: Vec<String> = if inner.trim().is_empty() {
            vec![]
        } else {
            inner.split(',').map(|s| s.trim().to_string()).collect()
        };
        for (i, f) in formals.iter().enumerate() {
            if !is_identifier(f) {
                return Err(bad(format!("'{f}' is not a valid argument name in \"{signature}\"")));
            }
            if formals[..i].contains(f) {
                return Err(bad(format!("argument '{f}' appears twice in \"{signature}\"")));
            }
        }
        let body = parse(text).map_err(|e| LangError::bare(ErrorKind::Parse(e.message)).at(&key, text))?;
        self.index.insert(name.to_string(), self.helpers.len());
        self.helpers.push(Helper {
            name: name.to_string(),
            formals,
            signature: sig.to_string(),
            text: text.to_string(),
            body,
        });
        self.lowered.borrow_mut().push(None);
        Ok(())
    }

    /// Lower every helper body (reporting unknown names, wrong arities and recursion at the
    /// helper's own key).
    pub fn check_helpers(&self) -> Result<(), LangError> {
        for i in 0..self.helpers.len() {
            self.helper_body(i)?;
        }
        Ok(())
    }

    /// The lowered body of helper `name` in terms of its arguments.
    pub fn helper_expr(&self, name: &str) -> Option<Result<Expr, LangError>> {
        self.index.get(name).map(|&i| self.helper_body(i))
    }

    fn helper_body(&self, i: usize) -> Result<Expr, LangError> {
        if let Some(e) = &self.lowered.borrow()[i] {
            return Ok(e.clone());
        }
        let h = &self.helpers[i];
        if let Some(pos) = self.stack.borrow().iter().position(|&j| j == i) {
            let mut cycle: Vec<String> = self.stack.borrow()[pos..]
                .iter()
                .map(|&j| self.helpers[j].name.clone())
                .collect();
            cycle.push(h.name.clone());
            return Err(LangError::bare(ErrorKind::Recursion { cycle }));
        }
        self.stack.borrow_mut().push(i);
        let key = format!("functions.\"{}\"", h.signature);
        let result = self
            .lower_in(&h.body, &Scope::Helper(h))
            .map(|e| simplify(&e))
            .map_err(|e| e.at(&key, &h.text));
        self.stack.borrow_mut().pop();
        let e = result?;
        self.lowered.borrow_mut()[i] = Some(e.clone());
        Ok(e)
    }

    /// Parse, lower and simplify the expression of a problem-file key.
    pub fn lower_text(&self, key: &str, text: &str, allowed: Allowed) -> Result<Expr, LangError> {
        let parsed = parse(text).map_err(|e| LangError::bare(ErrorKind::Parse(e.message)).at(key, text))?;
        self.lower(&parsed, allowed).map_err(|e| e.at(key, text))
    }

    /// Lower and simplify a parsed expression.
    pub fn lower(&self, e: &Expr, allowed: Allowed) -> Result<Expr, LangError> {
        let out = simplify(&self.lower_in(e, &Scope::Key(allowed))?);
        check_size(&out)?;
        Ok(out)
    }

    /// Evaluate a constant expression (params, `pi`, `e`, built-ins, helpers).
    pub fn constant(&self, text: &str) -> Result<f64, LangError> {
        let e = self.lower_text("", text, Allowed::CONSTANT).map_err(|mut e| {
            e.key = None;
            e.text = None;
            e
        })?;
        match e {
            Expr::Num(v) => Ok(v),
            other => {
                // Folding leaves non-finite results in place; evaluate to report them.
                let v = super::eval(&other, &|_| None, &|_, _| None).unwrap_or(f64::NAN);
                Err(LangError::bare(ErrorKind::NotFinite { value: v }))
            }
        }
    }

    fn allowed_names(&self, scope: &Scope) -> Vec<String> {
        let mut v = match scope {
            Scope::Key(a) => names(self.dim, a.t, a.x, a.rho),
            Scope::Helper(h) => h.formals.clone(),
        };
        v.extend(self.params.iter().map(|(p, _)| p.clone()));
        v.push("pi".into());
        v.push("e".into());
        v
    }

    fn known_functions(&self) -> Vec<String> {
        let mut v: Vec<String> = BUILTINS.iter().map(|(n, _)| n.to_string()).collect();
        v.push("diff".into());
        v.extend(self.helpers.iter().map(|h| h.name.clone()));
        v
    }

    fn lower_var(&self, name: &str, scope: &Scope) -> Result<Expr, LangError> {
        if let Scope::Helper(h) = scope {
            if h.formals.iter().any(|f| f == name) {
                return Ok(Expr::Var(name.to_string()));
            }
        }
        if let Some((_, v)) = self.params.iter().find(|(p, _)| p == name) {
            return Ok(Expr::Num(*v));
        }
        match name {
            "pi" => return Ok(Expr::Num(std::f64::consts::PI)),
            "e" => return Ok(Expr::Num(std::f64::consts::E)),
            _ => {}
        }
        let allowed = self.allowed_names(scope);
        match (scope, slot_of(name, self.dim)) {
            (Scope::Key(a), Some(slot)) if a.permits(slot) => Ok(Expr::Var(slot_name(slot, self.dim))),
            (Scope::Key(a), Some(_)) => Err(LangError::bare(ErrorKind::NotAllowed {
                name: name.to_string(),
                what: a.what,
                allowed,
            })),
            (Scope::Helper(h), Some(_)) => Err(LangError::bare(ErrorKind::OuterName {
                helper: h.signature.clone(),
                name: name.to_string(),
                formals: h.formals.clone(),
            })),
            (_, None) if is_variable_in_some_dimension(name) => Err(LangError::bare(ErrorKind::BeyondDimension {
                name: name.to_string(),
                dim: self.dim,
                allowed,
            })),
            (_, None) => Err(LangError::bare(ErrorKind::UnknownName {
                name: name.to_string(),
                allowed,
            })),
        }
    }

    fn lower_in(&self, e: &Expr, scope: &Scope) -> Result<Expr, LangError> {
        let r = |x: &Expr| self.lower_in(x, scope).map(Sub::new);
        Ok(match e {
            Expr::Num(v) => Expr::Num(*v),
            Expr::Var(name) => self.lower_var(name, scope)?,
            Expr::Neg(a) => Expr::Neg(r(a)?),
            Expr::Not(a) => Expr::Not(r(a)?),
            Expr::Add(x, y) => Expr::Add(r(x)?, r(y)?),
            Expr::Sub(x, y) => Expr::Sub(r(x)?, r(y)?),
            Expr::Mul(x, y) => Expr::Mul(r(x)?, r(y)?),
            Expr::Div(x, y) => Expr::Div(r(x)?, r(y)?),
            Expr::Pow(x, y) => Expr::Pow(r(x)?, r(y)?),
            Expr::Cmp(op, x, y) => Expr::Cmp(*op, r(x)?, r(y)?),
            Expr::And(x, y) => Expr::And(r(x)?, r(y)?),
            Expr::Or(x, y) => Expr::Or(r(x)?, r(y)?),
            Expr::Call(name, args) => self.lower_call(name, args, scope)?,
        })
    }

    fn lower_call(&self, name: &str, args: &[Sub], scope: &Scope) -> Result<Expr, LangError> {
        let arity_error = |expected: String| {
            Err(LangError::bare(ErrorKind::Arity {
                name: name.to_string(),
                expected,
                got: args.len(),
            }))
        };
        if name == "diff" {
            if args.len() != 2 {
                return arity_error("2".into());
            }
            let inner = simplify(&self.lower_in(&args[0], scope)?);
            let var = match &*args[1] {
                Expr::Var(v) => match self.lower_var(v, scope)? {
                    Expr::Var(canonical) => canonical,
                    _ => {
                        return Err(LangError::bare(ErrorKind::DiffVariable {
                            got: v.clone(),
                            why: "it is a constant".into(),
                        }))
                    }
                },
                other => {
                    return Err(LangError::bare(ErrorKind::DiffVariable {
                        got: other.to_string(),
                        why: "an expression, not a name".into(),
                    }))
                }
            };
            let out = diff(&inner, &var);
            check_size(&out)?;
            return Ok(out);
        }
        if let Some(arity) = builtin(name) {
            if !arity.accepts(args.len()) {
                return arity_error(arity_text(arity));
            }
            let lowered = args
                .iter()
                .map(|a| self.lower_in(a, scope).map(Sub::new))
                .collect::<Result<_, _>>()?;
            return Ok(Expr::Call(name.to_string(), lowered));
        }
        if let Some(&i) = self.index.get(name) {
            let h = &self.helpers[i];
            if h.formals.len() != args.len() {
                return arity_error(format!("{} (it is defined as {})", h.formals.len(), h.signature));
            }
            // Each argument is lowered once and shared by every use of its formal in the body.
            let lowered: Vec<Sub> = args
                .iter()
                .map(|a| self.lower_in(a, scope).map(Sub::new))
                .collect::<Result<_, _>>()?;
            let body = self.helper_body(i)?;
            let map: HashMap<&str, Sub> = h.formals.iter().map(|f| f.as_str()).zip(lowered).collect();
            let out = substitute(&body, &map);
            check_size(&out)?;
            return Ok(out);
        }
        Err(LangError::bare(ErrorKind::UnknownFunction {
            name: name.to_string(),
            known: self.known_functions(),
        }))
    }
}

fn check_size(e: &Expr) -> Result<(), LangError> {
    // Depth first (size() recurses): helpers nested in helpers can deepen the tree.
    let depth = super::parse::depth(e);
    if depth > 4 * super::parse::MAX_DEPTH {
        return Err(LangError::bare(ErrorKind::TooDeep {
            depth,
            limit: 4 * super::parse::MAX_DEPTH,
        }));
    }
    let nodes = e.size();
    if nodes > MAX_NODES {
        return Err(LangError::bare(ErrorKind::TooLarge {
            nodes,
            limit: MAX_NODES,
        }));
    }
    Ok(())
}

/// Replace variables by expressions (simultaneously). The replacements are shared, not
/// copied, and a shared node of `e` is rewritten once.
pub fn substitute(e: &Expr, map: &HashMap<&str, Sub>) -> Expr {
    let mut memo = HashMap::new();
    Sub::unwrap_or_clone(substitute_shared(&Sub::new(e.clone()), map, &mut memo))
}

fn substitute_shared(e: &Sub, map: &HashMap<&str, Sub>, memo: &mut HashMap<*const Expr, (Sub, Sub)>) -> Sub {
    if let Some((_, done)) = memo.get(&Sub::as_ptr(e)) {
        return done.clone();
    }
    let mut s = |x: &Sub| substitute_shared(x, map, memo);
    let out = match &**e {
        Expr::Num(_) => return e.clone(),
        Expr::Var(v) => return map.get(v.as_str()).cloned().unwrap_or_else(|| e.clone()),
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
    let out = Sub::new(out);
    memo.insert(Sub::as_ptr(e), (e.clone(), out.clone()));
    out
}

/// The problem variables a lowered expression uses.
pub fn slots_used(e: &Expr, dim: usize) -> BTreeSet<Slot> {
    e.variables().iter().filter_map(|v| slot_of(v, dim)).collect()
}

#[cfg(test)]
mod tests {
    use super::super::eval;
    use super::*;

    fn burgers_defs() -> Definitions {
        let mut d = Definitions::new(1);
        d.add_param("delta", 0.5).unwrap();
        d.add_helper("phi(r)", "9/16 * max(0, 1 - r)^6 * (35*r^2 + 18*r + 3)")
            .unwrap();
        d.add_helper("eta(r)", "-16/9*phi(r) + 125/36*phi(5*r/4)").unwrap();
        d.add_helper("psi(s)", "eta(abs(s)/delta)/delta").unwrap();
        d.add_helper("dpsi(s)", "diff(psi(s), s)").unwrap();
        d.check_helpers().unwrap();
        d
    }

    fn at(e: &Expr, vars: &[(&str, f64)]) -> f64 {
        eval(e, &|n| vars.iter().find(|(v, _)| *v == n).map(|p| p.1), &|_, _| None).unwrap()
    }

    #[test]
    fn helpers_and_symbolic_derivative_of_a_helper() {
        let d = burgers_defs();
        let psi = d.lower_text("pde.exact", "psi(x + t)", Allowed::EXACT).unwrap();
        let dpsi = d.lower_text("pde.f", "dpsi(x + t)", Allowed::FLUX).unwrap();
        for (x, t) in [(0.1, 0.0), (-0.3, 0.2), (0.45, 0.05), (-0.2, 0.1)] {
            let hstep = 1e-6;
            let fd =
                (at(&psi, &[("x", x + hstep), ("t", t)]) - at(&psi, &[("x", x - hstep), ("t", t)])) / (2.0 * hstep);
            let sym = at(&dpsi, &[("x", x), ("t", t)]);
            assert!((fd - sym).abs() < 1e-6 * sym.abs().max(1.0), "{x}: {fd} vs {sym}");
        }
        assert!(d.lower_text("pde.f", "psi(x)", Allowed::FLUX).unwrap().variables() == ["x"]);
    }

    #[test]
    fn errors_name_the_key_and_the_allowed_names() {
        let d = burgers_defs();
        let e = d
            .lower_text("pde.initial", "psi(x) + rho", Allowed::INITIAL)
            .unwrap_err();
        assert_eq!(e.key.as_deref(), Some("pde.initial"));
        assert!(matches!(e.kind, ErrorKind::NotAllowed { ref name, .. } if name == "rho"));
        assert!(e.to_string().contains("x, delta, pi, e"), "{e}");
        let e = d.lower_text("pde.f", "rho_y", Allowed::FLUX).unwrap_err();
        assert!(matches!(e.kind, ErrorKind::BeyondDimension { dim: 1, .. }), "{e}");
        let e = d.lower_text("pde.f", "psi(x, t)", Allowed::FLUX).unwrap_err();
        assert!(matches!(e.kind, ErrorKind::Arity { got: 2, .. }), "{e}");
        let e = d.lower_text("pde.f", "foo(x)", Allowed::FLUX).unwrap_err();
        assert!(e.to_string().contains("psi"), "{e}");
        let e = d.lower_text("pde.f", "diff(x^2, delta)", Allowed::FLUX).unwrap_err();
        assert!(matches!(e.kind, ErrorKind::DiffVariable { .. }), "{e}");
        let e = d.lower_text("pde.exact", "t + q", Allowed::EXACT).unwrap_err();
        assert!(matches!(e.kind, ErrorKind::UnknownName { ref name, .. } if name == "q"));
    }

    #[test]
    fn recursion_is_reported_with_the_cycle() {
        let mut d = Definitions::new(1);
        d.add_helper("a(s)", "b(s) + 1").unwrap();
        d.add_helper("b(s)", "c(2*s)").unwrap();
        d.add_helper("c(s)", "a(s)").unwrap();
        let e = d.check_helpers().unwrap_err();
        match &e.kind {
            ErrorKind::Recursion { cycle } => assert_eq!(cycle, &["a", "b", "c", "a"]),
            other => panic!("{other:?}"),
        }
        assert!(e.key.as_deref().unwrap().contains("c(s)"), "{e}");
        let mut d = Definitions::new(1);
        d.add_helper("f(s)", "f(s)").unwrap();
        assert!(matches!(
            d.check_helpers().unwrap_err().kind,
            ErrorKind::Recursion { .. }
        ));
    }

    #[test]
    fn helpers_cannot_see_problem_variables_and_names_cannot_clash() {
        let mut d = Definitions::new(2);
        d.add_helper("g(s)", "s + y").unwrap();
        let e = d.check_helpers().unwrap_err();
        assert!(matches!(e.kind, ErrorKind::OuterName { .. }), "{e}");
        let mut d = Definitions::new(1);
        assert!(d.add_param("x", 1.0).is_err());
        assert!(d.add_param("sin", 1.0).is_err());
        assert!(d.add_helper("rho(s)", "s").is_err());
        assert!(d.add_helper("psi", "1").is_err());
        assert!(d.add_helper("p(a, a)", "a").is_err());
        assert_eq!(d.add_param_expr("c", "2^-3").unwrap(), 0.125);
        assert_eq!(d.add_param_expr("c2", "c*4").unwrap(), 0.5);
        assert!(d.add_param_expr("bad", "1/0").is_err());
        assert!(d.add_param_expr("later", "c3 + 1").is_err());
    }

    #[test]
    fn gradient_aliases_are_canonical() {
        let d = Definitions::new(2);
        let e = d.lower_text("pde.f", "rho_x1 + rho_y + x2", Allowed::FLUX).unwrap();
        assert_eq!(e.variables(), ["rho_x", "rho_y", "y"]);
        let s = slots_used(&e, 2);
        assert_eq!(
            s.into_iter().collect::<Vec<_>>(),
            [Slot::X(1), Slot::Grad(0), Slot::Grad(1)]
        );
    }
}
