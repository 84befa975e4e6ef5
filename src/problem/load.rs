//! Loading a `.kpde` file: TOML → checked settings → a [`Problem`] with compiled
//! expressions, plus the discretisation and time-stepping settings.
//!
//! Every failure is a [`LoadError`] naming the file, the key (or command-line option), the
//! offending text and what was expected.

use super::spec::{self, BoundarySpec, NumberOrExpr, Spec};
use super::{Boundary, Field, Problem};
use crate::expr::{
    self, names, slots_used, Allowed, Backend, CompileError, Definitions, Expr, Hoisted, LangError, Program, Slot,
    Timed,
};
use crate::files::VtkEncoding;
use crate::grid::MAX_DIM;
use crate::guards::{GuardAction, Guards};
use crate::integrate::{Tableau, TimeStep};
use crate::kernel::Kernel;
use crate::rhs::{Fields, Flux, FluxBlock};
use crate::stencil::Needs;
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A problem file or option that cannot be used, with where and why.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadError {
    /// The file (as given).
    pub file: String,
    /// The key (`discretisation.h`), option (`--h`) or line, if known.
    pub key: Option<String>,
    /// What is wrong and what was expected.
    pub message: String,
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.key {
            Some(k) => write!(f, "{}: {}: {}", self.file, k, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

impl std::error::Error for LoadError {}

/// Values given on the command line; each replaces the file's. A checkpoint records them
/// (all but `out`, which a resumed run takes from its directory).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct Overrides {
    /// `--h`.
    pub h: Option<String>,
    /// `--eps`.
    pub eps: Option<String>,
    /// `--t-end`.
    pub t_end: Option<String>,
    /// `--dt`.
    pub dt: Option<String>,
    /// `--cfl`.
    pub cfl: Option<String>,
    /// `--scheme`.
    pub scheme: Option<String>,
    /// `--tol`.
    #[serde(default)]
    pub tol: Option<String>,
    /// `--out`.
    #[serde(skip)]
    pub out: Option<PathBuf>,
    /// `--set KEY=VALUE`: any key of the file (dotted path, e.g. `kernel.order=6`,
    /// `params.delta=0.25`, `functions."psi(s)"="…"`), applied in order after the file.
    #[serde(default)]
    pub set: Vec<String>,
    /// `--strict`: every guard set to stop.
    #[serde(default)]
    pub strict: bool,
}

/// Default tolerances of adaptive stepping.
pub const DEFAULT_RTOL: f64 = 1e-6;
/// Default absolute tolerance.
pub const DEFAULT_ATOL: f64 = 1e-9;

/// The largest `[kernel] reproduce` accepted: degree 16 already needs C(15 + n, n) taps
/// (16 in 1-D, 136 in 2-D) and systems near the conditioning limit.
pub const MAX_REPRODUCE: usize = 16;

/// The default fraction of the stable step when neither `dt` nor `cfl` is given.
pub const DEFAULT_CFL: f64 = 0.8;

/// Kernel settings as resolved (defaults filled in).
#[derive(Clone, Debug, PartialEq)]
pub struct KernelSettings {
    /// Base family.
    pub base: String,
    /// Smoothness parameter k of φ_{n,k}.
    pub k: usize,
    /// Order.
    pub order: usize,
    /// Scales a_j (the defaults when not given).
    pub scales: Vec<f64>,
    /// P of the reproducing correction (0: the plain sampled kernel).
    pub reproduce: usize,
}

/// Output settings.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputSettings {
    /// Directory.
    pub dir: PathBuf,
    /// Snapshot interval.
    pub every: Option<f64>,
    /// How `.vti` snapshots store their arrays.
    pub vtk: VtkEncoding,
}

/// The compiled flux and the symbolic information about it.
pub struct FluxInfo {
    /// f after lowering and simplification.
    pub expr: Expr,
    /// The variables f reads.
    pub slots: Vec<Slot>,
    /// ∂f/∂ρ, simplified.
    pub d_rho: Expr,
    /// ∂f/∂(∂_d ρ) for each axis, simplified.
    pub d_grad: Vec<Expr>,
    /// Vector instructions and registers of the compiled f.
    pub instructions: usize,
    /// Registers (of [`BLOCK`](crate::expr::BLOCK) values) of the compiled f.
    pub registers: usize,
    /// With hoisting: (precomputed fields, vector instructions left per block), if f has
    /// sub-expressions of the coordinates alone worth precomputing.
    pub hoisted: Option<(usize, usize)>,
    /// With hoisting: (timed fields, vector instructions left per block), if the parts of f
    /// that read ρ or ∇ρ use sub-expressions of t and x alone worth caching per distinct t.
    pub timed: Option<(usize, usize)>,
    /// How the programs that evaluate f run (with hoisting: f's part per stage, then the
    /// parts cached per t and per point): the name of each and its native code's back end.
    pub native: Vec<(&'static str, Option<Backend>)>,
}

/// A problem file, loaded and checked.
pub struct Loaded {
    /// The file as given.
    pub path: PathBuf,
    /// The validity guards (`[checks]`, `--strict`).
    pub guards: Guards,
    /// Its text.
    pub text: String,
    /// The continuous problem with compiled expressions.
    pub problem: Problem,
    /// The kernel.
    pub kernel: Kernel,
    /// Kernel settings.
    pub kernel_settings: KernelSettings,
    /// Grid spacing.
    pub h: f64,
    /// Kernel scale.
    pub eps: f64,
    /// The Runge–Kutta method.
    pub tableau: Tableau,
    /// Its name.
    pub scheme_name: String,
    /// Time step choice.
    pub step: TimeStep,
    /// Blow-up threshold factor.
    pub max_growth: f64,
    /// Output, if any.
    pub output: Option<OutputSettings>,
    /// f and its derivatives.
    pub flux: FluxInfo,
    /// The lowered initial data.
    pub initial_expr: Expr,
    /// The lowered exact solution.
    pub exact_expr: Option<Expr>,
    /// Compiled derivatives: outputs ∂f/∂ρ, ∂f/∂ρ_x1, … (for the stable step).
    pub derivatives: Arc<Program>,
    /// The tolerance asked for (`[discretisation] tol`, `--tol`).
    pub tol: Option<f64>,
}

impl Loaded {
    /// The discretisation the file asks for: its kernel, h and ε.
    pub fn discretisation(&self) -> crate::rhs::Discretisation {
        crate::rhs::Discretisation {
            kernel: self.kernel.clone(),
            h: self.h,
            eps: self.eps,
            reproduce: self.kernel_settings.reproduce,
        }
    }
}

impl fmt::Debug for Loaded {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Loaded")
            .field("path", &self.path)
            .field("problem", &self.problem)
            .field("h", &self.h)
            .field("eps", &self.eps)
            .field("step", &self.step)
            .finish()
    }
}

/// f compiled to a block program.
pub struct CompiledFlux {
    dim: usize,
    needs: Needs,
    program: Program,
    /// The same with the sub-expressions of x alone split off, if there are any.
    hoisted: Option<Hoisted>,
    /// f(t, x, 0, 0) simplifies to 0.
    vanishes_at_zero: bool,
}

impl CompiledFlux {
    /// Compile a lowered flux expression.
    pub fn new(expr: &Expr, dim: usize) -> Result<Self, CompileError> {
        let program = Program::compile(std::slice::from_ref(expr), dim)?;
        let hoisted = Program::compile_hoisted(std::slice::from_ref(expr), dim)?;
        // f with [ρ] and ∇[ρ] set to zero, simplified: literally 0 means f vanishes wherever
        // its inputs do (the solver still checks the values on its grid before relying on it).
        let zero = Expr::Num(0.0);
        let names: Vec<String> = std::iter::once(Slot::Rho)
            .chain((0..dim).map(Slot::Grad))
            .map(|s| names::slot_name(s, dim))
            .collect();
        let map: std::collections::HashMap<&str, expr::Sub> = names
            .iter()
            .map(|n| (n.as_str(), expr::Sub::new(zero.clone())))
            .collect();
        let vanishes_at_zero = expr::simplify(&expr::substitute(expr, &map)) == zero;
        let mut needs = Needs::none(dim);
        for s in slots_used(expr, dim) {
            match s {
                Slot::Rho => needs.values = true,
                Slot::Grad(d) => needs.grad[d] = true,
                _ => {}
            }
        }
        Ok(CompiledFlux {
            dim,
            needs,
            program,
            hoisted,
            vanishes_at_zero,
        })
    }
}

impl CompiledFlux {
    /// The compiled program (for diagnostics).
    pub fn program(&self) -> &Program {
        &self.program
    }

    /// The program split for hoisting, if f has sub-expressions of x alone worth it.
    pub fn hoisted(&self) -> Option<&Hoisted> {
        self.hoisted.as_ref()
    }

    /// Its sub-expressions of t and x, if any are cached per distinct t.
    fn timed(&self) -> Option<&Timed> {
        self.hoisted.as_ref().and_then(|h| h.timed.as_ref())
    }
}

impl Flux for CompiledFlux {
    fn dim(&self) -> usize {
        self.dim
    }
    fn needs(&self) -> Needs {
        self.needs.clone()
    }
    fn eval_block(&self, b: &FluxBlock<'_>, out: &mut [f64]) {
        // The fields passed say which program: the precomputed ones and the timed ones
        // after them (at least one more), or the precomputed ones, or none.
        if let Some(tm) = self.timed().filter(|tm| b.pre.dim() == tm.main.precomputed()) {
            return tm.main.eval_with(b.t, b.x, b.pre, b.rho, b.grad, &mut [out], b.fold);
        }
        match &self.hoisted {
            Some(h) if b.pre.dim() == h.main.precomputed() => {
                h.main.eval_with(b.t, b.x, b.pre, b.rho, b.grad, &mut [out], b.fold)
            }
            _ => self
                .program
                .eval_with(b.t, b.x, Fields::empty(), b.rho, b.grad, &mut [out], b.fold),
        }
    }
    fn precomputed_fields(&self) -> usize {
        self.hoisted.as_ref().map_or(0, |h| h.pre.outputs())
    }
    fn vanishes_at_zero(&self) -> bool {
        self.vanishes_at_zero
    }
    fn timed_fields(&self) -> usize {
        self.timed().map_or(0, |tm| tm.fields.outputs())
    }
    fn eval_timed(&self, t: f64, x: Fields<'_>, pre: Fields<'_>, outs: &mut [&mut [f64]], fold: bool) {
        if let Some(tm) = self.timed() {
            tm.fields.eval_with(t, x, pre, &[], Fields::empty(), outs, fold);
        }
    }
    fn timed_constant(&self, t: f64, x: Fields<'_>, pre: Fields<'_>, out: &mut [f64]) -> bool {
        self.timed()
            .is_some_and(|tm| tm.fields.constant_outputs(t, x, pre, out))
    }
    fn timed_constant_within(&self, t: f64, bounds: &crate::expr::SpanBounds, out: &mut [f64]) -> Option<bool> {
        Some(
            self.timed()
                .is_some_and(|tm| tm.fields.constant_outputs_within(t, bounds, out)),
        )
    }
    fn fold_counts(&self) -> Option<(u64, u64)> {
        let (mut ex, mut all) = self.program.fold_counts();
        if let Some(h) = &self.hoisted {
            let mut add = |p: &Program| {
                let (e, a) = p.fold_counts();
                (ex, all) = (ex + e, all + a);
            };
            add(&h.main);
            if let Some(tm) = &h.timed {
                add(&tm.main);
                add(&tm.fields);
            }
        }
        Some((ex, all))
    }
    fn precompute(&self, x: Fields<'_>, out: &mut [f64]) {
        let Some(h) = &self.hoisted else { return };
        let n = x.len();
        let mut outs: Vec<&mut [f64]> = out.chunks_mut(n.max(1)).take(h.pre.outputs()).collect();
        h.pre.eval(0.0, x, &[], Fields::empty(), &mut outs);
    }
}

/// A function of (t, x) compiled to a block program.
pub struct CompiledField {
    program: Program,
}

impl CompiledField {
    /// Compile a lowered expression of t and the coordinates.
    pub fn new(expr: &Expr, dim: usize) -> Result<Self, CompileError> {
        Ok(CompiledField {
            program: Program::compile(std::slice::from_ref(expr), dim)?,
        })
    }
}

impl Field for CompiledField {
    fn eval_block(&self, t: f64, x: Fields<'_>, out: &mut [f64]) {
        self.program.eval(t, x, &[], Fields::empty(), &mut [out]);
    }
    fn eval_block_with(&self, t: f64, x: Fields<'_>, out: &mut [f64], fold: bool) {
        self.program
            .eval_with(t, x, Fields::empty(), &[], Fields::empty(), &mut [out], fold);
    }
    fn eval_block_within(&self, t: f64, x: Fields<'_>, bounds: &crate::expr::SpanBounds, out: &mut [f64], fold: bool) {
        self.program.eval_with_bounds(
            t,
            x,
            Fields::empty(),
            &[],
            Fields::empty(),
            &mut [out],
            fold,
            Some(bounds),
        );
    }
    fn fold_counts(&self) -> Option<(u64, u64)> {
        Some(self.program.fold_counts())
    }
}

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, key: impl Into<String>, message: impl Into<String>) -> LoadError {
        LoadError {
            file: self.file.to_string(),
            key: Some(key.into()),
            message: message.into(),
        }
    }
    fn lang(&self, e: LangError) -> LoadError {
        LoadError {
            file: self.file.to_string(),
            key: e.key.clone(),
            message: match &e.text {
                Some(t) if t.chars().count() > 200 => {
                    format!("in \"{}…\": {}", t.chars().take(200).collect::<String>(), e.kind)
                }
                Some(t) => format!("in \"{t}\": {}", e.kind),
                None => e.kind.to_string(),
            },
        }
    }
}

/// Read and load a problem file.
pub fn load_file(path: &Path, overrides: &Overrides) -> Result<Loaded, LoadError> {
    let file = path.display().to_string();
    let fail = |m: String| LoadError {
        file: file.clone(),
        key: None,
        message: m,
    };
    if path.is_dir() {
        return Err(fail("this is a directory; expected a .kpde problem file".into()));
    }
    let bytes = std::fs::read(path).map_err(|e| fail(format!("cannot read the file: {e}")))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        fail(format!(
            "the file is not UTF-8 text (invalid byte at offset {}); problem files are TOML",
            e.utf8_error().valid_up_to()
        ))
    })?;
    load_str(&text, &file, overrides).map(|mut l| {
        l.path = path.to_path_buf();
        l
    })
}

/// Describe a TOML error in one paragraph: line, the line's text, toml's message.
fn toml_error(text: &str, file: &str, e: &toml::de::Error) -> LoadError {
    let mut message = e.message().trim().replace('\n', " ");
    if message.is_empty() {
        // Some toml errors carry their text only in Display (found by fuzzing: `eps =`).
        message = e
            .to_string()
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty() && !l.trim_start().starts_with('|') && !l.contains("-->"))
            .unwrap_or("invalid TOML")
            .trim()
            .to_string();
    }
    let key = e.span().map(|span| {
        let start = span.start.min(text.len());
        let line_no = text[..start].matches('\n').count() + 1;
        let line = text.lines().nth(line_no - 1).unwrap_or("").trim();
        format!("line {line_no} (`{line}`)")
    });
    LoadError {
        file: file.to_string(),
        key,
        message,
    }
}

/// Merge `src` into `dst`, replacing leaves.
fn merge(dst: &mut toml::Table, src: toml::Table) {
    for (k, v) in src {
        match (dst.get_mut(&k), v) {
            (Some(toml::Value::Table(d)), toml::Value::Table(s)) => merge(d, s),
            (_, v) => {
                dst.insert(k, v);
            }
        }
    }
}

/// The file's table with every `--set KEY=VALUE` applied, deserialised again.
fn apply_set(text: &str, sets: &[String], cx: &Ctx) -> Result<Spec, LoadError> {
    let mut table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| cx.err("", e.message().to_string()))?;
    for item in sets {
        let key = format!("--set {item}");
        let (path, value) = item
            .split_once('=')
            .ok_or_else(|| cx.err(&key, "expected KEY=VALUE, e.g. --set kernel.order=6"))?;
        let (path, value) = (path.trim(), value.trim());
        // A TOML value as written (6, 0.25, "2^-12", [1.0, 0.8]); anything else is a string.
        let parsed: toml::Table = format!("{path} = {value}")
            .parse()
            .or_else(|_| format!("{path} = {}", toml::Value::String(value.to_string())).parse())
            .map_err(|e: toml::de::Error| {
                cx.err(&key, format!("'{path}' is not a key path ({})", e.message().trim()))
            })?;
        merge(&mut table, parsed);
    }
    Spec::deserialize(toml::Value::Table(table)).map_err(|e| {
        cx.err(
            format!("--set {}", sets.join(" --set ")),
            e.message().trim().replace('\n', " "),
        )
    })
}

/// Load a problem from its text; `file` names it in messages.
pub fn load_str(text: &str, file: &str, ov: &Overrides) -> Result<Loaded, LoadError> {
    let cx = Ctx { file };
    if text.trim().is_empty() {
        return Err(LoadError {
            file: file.into(),
            key: None,
            message: "the file is empty; a problem file needs at least dim, [pde] f and initial, [domain] \
                      lower, upper, t_end and [discretisation] h, eps"
                .into(),
        });
    }
    let mut spec: Spec = spec::from_str(text).map_err(|e| toml_error(text, file, &e))?;
    if !ov.set.is_empty() {
        spec = apply_set(text, &ov.set, &cx)?;
    }
    build(spec, text, &cx, ov)
}

fn build(spec: Spec, text: &str, cx: &Ctx, ov: &Overrides) -> Result<Loaded, LoadError> {
    let dim = spec.dim;
    if !(1..=MAX_DIM).contains(&dim) {
        return Err(cx.err("dim", format!("dim = {dim}; expected an integer from 1 to {MAX_DIM}")));
    }

    // Params in file order, then helpers.
    let mut defs = Definitions::new(dim);
    for (name, value) in &spec.params {
        let key = format!("params.{name}");
        match value {
            toml::Value::Integer(i) => defs
                .add_param(name, *i as f64)
                .map_err(|e| cx.err(&key, e.kind.to_string()))?,
            toml::Value::Float(v) => defs.add_param(name, *v).map_err(|e| cx.err(&key, e.kind.to_string()))?,
            toml::Value::String(s) => {
                defs.add_param_expr(name, s).map_err(|e| cx.lang(e))?;
            }
            other => {
                return Err(cx.err(
                    &key,
                    format!("{name} = {other}; expected a number or a constant expression in quotes (e.g. \"pi/4\")"),
                ))
            }
        }
    }
    for (sig, body) in &spec.functions {
        let key = format!("functions.\"{sig}\"");
        let body = body.as_str().ok_or_else(|| {
            cx.err(
                &key,
                format!("the body is {body}; expected the expression as a string in quotes"),
            )
        })?;
        defs.add_helper(sig, body).map_err(|e| cx.lang(e))?;
    }
    defs.check_helpers().map_err(|e| cx.lang(e))?;

    let constant = |key: &str, v: &NumberOrExpr| -> Result<f64, LoadError> {
        let value = match v {
            NumberOrExpr::Number(x) => *x,
            NumberOrExpr::Expr(s) => defs
                .constant(s)
                .map_err(|e| cx.err(key, format!("\"{s}\": {}", e.kind)))?,
        };
        if !value.is_finite() {
            return Err(cx.err(key, format!("{v} is not a finite number")));
        }
        Ok(value)
    };
    let option = |flag: &str, s: &str| -> Result<f64, LoadError> {
        defs.constant(s).map_err(|e| {
            cx.err(
                flag,
                format!("'{s}': {}; expected a number or constant expression", e.kind),
            )
        })
    };
    let positive = |key: &str, v: f64, text: String| -> Result<f64, LoadError> {
        if v > 0.0 {
            Ok(v)
        } else {
            Err(cx.err(key, format!("{text} = {v}; expected a positive number")))
        }
    };

    // Expressions.
    let f_expr = defs
        .lower_text("pde.f", &spec.pde.f, Allowed::FLUX)
        .map_err(|e| cx.lang(e))?;
    let initial_expr = defs
        .lower_text("pde.initial", &spec.pde.initial, Allowed::INITIAL)
        .map_err(|e| cx.lang(e))?;
    let exact_expr = match &spec.pde.exact {
        Some(s) => Some(
            defs.lower_text("pde.exact", s, Allowed::EXACT)
                .map_err(|e| cx.lang(e))?,
        ),
        None => None,
    };
    let d_rho = expr::diff(&f_expr, "rho");
    let d_grad: Vec<Expr> = (0..dim)
        .map(|d| expr::diff(&f_expr, &names::grad_name(d, dim)))
        .collect();
    // f is affine in ∇ρ when no ∂f/∂(∂_dρ) mentions a gradient component.
    let affine_in_gradient = d_grad
        .iter()
        .all(|e| !slots_used(e, dim).iter().any(|s| matches!(s, Slot::Grad(_))));
    let compile_err = |key: &str, m: CompileError| cx.err(key, format!("cannot compile: {m}"));
    let flux = CompiledFlux::new(&f_expr, dim).map_err(|m| compile_err("pde.f", m))?;
    let (instructions, registers) = (flux.program().instructions(), flux.program().registers());
    let hoisted = flux
        .hoisted()
        .filter(|h| h.pre.outputs() > 0)
        .map(|h| (h.pre.outputs(), h.main.instructions()));
    let timed = flux.timed().map(|t| (t.fields.outputs(), t.main.instructions()));
    let native = match flux.hoisted() {
        None => vec![("f", flux.program().backend())],
        Some(h) => {
            let mut v = match &h.timed {
                Some(t) => vec![("f", t.main.backend()), ("cached per t", t.fields.backend())],
                None => vec![("f", h.main.backend())],
            };
            if h.pre.outputs() > 0 {
                v.push(("hoisted", h.pre.backend()));
            }
            v
        }
    };
    let initial = CompiledField::new(&initial_expr, dim).map_err(|m| compile_err("pde.initial", m))?;
    let exact = match &exact_expr {
        Some(e) => {
            Some(Arc::new(CompiledField::new(e, dim).map_err(|m| compile_err("pde.exact", m))?) as Arc<dyn Field>)
        }
        None => None,
    };
    let mut all_d = vec![d_rho.clone()];
    all_d.extend(d_grad.iter().cloned());
    let derivatives = Program::compile(&all_d, dim).map_err(|m| compile_err("pde.f", m))?;
    let derivatives_for_check = Arc::new(derivatives.clone());

    // Domain.
    let corner = |key: &str, v: &[NumberOrExpr]| -> Result<Vec<f64>, LoadError> {
        if v.len() != dim {
            return Err(cx.err(
                key,
                format!("has {} entries; expected {dim}, one per axis (dim = {dim})", v.len()),
            ));
        }
        v.iter()
            .enumerate()
            .map(|(i, x)| constant(&format!("{key}[{i}]"), x))
            .collect()
    };
    let lower = corner("domain.lower", &spec.domain.lower)?;
    let upper = corner("domain.upper", &spec.domain.upper)?;
    for d in 0..dim {
        if lower[d] >= upper[d] {
            return Err(cx.err(
                "domain",
                format!(
                    "lower[{d}] = {} is not below upper[{d}] = {}; expected lower < upper on every axis",
                    lower[d], upper[d]
                ),
            ));
        }
    }
    let words: Vec<(String, &str)> = match &spec.domain.boundary {
        None => vec![("domain.boundary".to_string(), "zero"); dim],
        Some(BoundarySpec::All(w)) => vec![("domain.boundary".to_string(), w.as_str()); dim],
        Some(BoundarySpec::PerAxis(list)) => {
            if list.len() != dim {
                return Err(cx.err(
                    "domain.boundary",
                    format!(
                        "has {} entries; expected {dim}, one per axis (dim = {dim}), or one word for all axes",
                        list.len()
                    ),
                ));
            }
            list.iter()
                .enumerate()
                .map(|(i, w)| (format!("domain.boundary[{i}]"), w.as_str()))
                .collect()
        }
    };
    let boundary = words
        .iter()
        .map(|(key, w)| {
            Boundary::by_name(w).ok_or_else(|| {
                cx.err(
                    key.as_str(),
                    format!("\"{w}\" is not a boundary; expected \"zero\" or \"periodic\""),
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let t_end = match &ov.t_end {
        Some(s) => positive("--t-end", option("--t-end", s)?, format!("--t-end {s}"))?,
        None => positive(
            "domain.t_end",
            constant("domain.t_end", &spec.domain.t_end)?,
            format!("t_end = {}", spec.domain.t_end),
        )?,
    };

    // Discretisation.
    let h = match &ov.h {
        Some(s) => positive("--h", option("--h", s)?, format!("--h {s}"))?,
        None => positive(
            "discretisation.h",
            constant("discretisation.h", &spec.discretisation.h)?,
            format!("h = {}", spec.discretisation.h),
        )?,
    };
    let eps = match &ov.eps {
        Some(s) => positive("--eps", option("--eps", s)?, format!("--eps {s}"))?,
        None => positive(
            "discretisation.eps",
            constant("discretisation.eps", &spec.discretisation.eps)?,
            format!("eps = {}", spec.discretisation.eps),
        )?,
    };

    let tol = match (&ov.tol, &spec.discretisation.tol) {
        (Some(s), _) => Some(("--tol", option("--tol", s)?, format!("--tol {s}"))),
        (None, Some(t)) => Some((
            "discretisation.tol",
            constant("discretisation.tol", t)?,
            format!("tol = {t}"),
        )),
        (None, None) => None,
    };
    let tol = match tol {
        Some((key, v, text)) if !(v > 0.0 && v.is_finite()) => {
            return Err(cx.err(
                key,
                format!("{text} = {v}; expected a positive finite number (the L∞ error of [ρ] at t_end to reach)"),
            ))
        }
        t => t.map(|t| t.1),
    };

    // Where h and ε came from, for the messages about them.
    let (ek, hk) = (
        if ov.eps.is_some() {
            "--eps"
        } else {
            "discretisation.eps"
        },
        if ov.h.is_some() { "--h" } else { "discretisation.h" },
    );
    if eps <= h {
        return Err(cx.err(
            format!("{ek}/{hk}"),
            format!(
                "eps = {eps} is not above h = {h}: the kernel's support then holds no grid point besides the centre, \
                 so the gradient reconstruction is identically zero; expected eps > h (the paper uses eps/h ≥ 8)"
            ),
        ));
    }

    // Kernel.
    let ks = &spec.kernel;
    let base = ks.base.clone().unwrap_or_else(|| "wendland".into());
    if base != "wendland" {
        return Err(cx.err(
            "kernel.base",
            format!("\"{base}\" is not a known kernel family; expected \"wendland\""),
        ));
    }
    let k = ks.k.unwrap_or(2);
    let order = ks.order.unwrap_or(4);
    if order < 2 || order % 2 == 1 {
        return Err(cx.err(
            "kernel.order",
            format!("order = {order}; expected an even number ≥ 2 (2 is the base function itself)"),
        ));
    }
    if k > 12 {
        return Err(cx.err(
            "kernel.k",
            format!("k = {k}; expected 0 … 12 (φ_{{n,k}} is C^{{2k}}; beyond 12 the polynomials get unwieldy)"),
        ));
    }
    let kernel = match &ks.scales {
        Some(s) => Kernel::wendland_with_scales(dim, k, order, s),
        None => Kernel::wendland(dim, k, order),
    }
    .map_err(|e| {
        let key = if ks.scales.is_some() { "kernel.scales" } else { "kernel" };
        cx.err(key, e.to_string())
    })?;

    // The reproducing correction: the stencil's moment systems must be solvable at (h, ε).
    let reproduce = ks.reproduce.unwrap_or(0);
    if reproduce > MAX_REPRODUCE {
        return Err(cx.err(
            "kernel.reproduce",
            format!(
                "reproduce = {reproduce}; expected 0 (the plain kernel) or a degree P = 1 … {MAX_REPRODUCE} \
                 (monomials of degree < P are reproduced)"
            ),
        ));
    }
    if reproduce > 0 {
        crate::stencil::Stencil::build(&kernel, h, eps, reproduce)
            .map_err(|e| cx.err(format!("kernel.reproduce ({ek}/{hk})"), e.to_string()))?;
    }

    // Periodic axes: a whole number N of cells, and a stencil that does not wrap onto itself.
    let h_key = if ov.h.is_some() { "--h" } else { "discretisation.h" };
    let m = crate::stencil::Stencil::half_width_for(kernel.support() * eps, h);
    for d in (0..dim).filter(|&d| boundary[d] == Boundary::Periodic) {
        let key = if matches!(spec.domain.boundary, Some(BoundarySpec::PerAxis(_))) {
            format!("domain.boundary[{d}]")
        } else {
            "domain.boundary".to_string()
        };
        let n = crate::grid::period_points(lower[d], upper[d], h).map_err(|cells| {
            cx.err(
                key.as_str(),
                format!(
                    "axis {d} is periodic, but its length upper − lower = {} is {cells} cells of h = {h}, not a whole \
                     number of cells; expected a period upper − lower that is N·h for an integer N ({h_key})",
                    upper[d] - lower[d]
                ),
            )
        })?;
        if 2 * m + 1 > n {
            return Err(cx.err(
                key,
                format!(
                    "axis {d} is periodic with N = {n} points, but the stencil spans 2m + 1 = {} points (m = {m} for \
                     eps = {eps}, h = {h}): the kernel would wrap onto itself; expected 2m + 1 ≤ N (a smaller eps or \
                     a longer period)",
                    2 * m + 1
                ),
            ));
        }
    }

    // Time.
    let scheme_name = ov
        .scheme
        .clone()
        .or_else(|| spec.time.scheme.clone())
        .unwrap_or_else(|| "rk4".into());
    let scheme_key = if ov.scheme.is_some() { "--scheme" } else { "time.scheme" };
    let tableau = Tableau::by_name(&scheme_name).ok_or_else(|| {
        cx.err(
            scheme_key,
            format!(
                "\"{scheme_name}\" is not a known scheme; expected one of {}",
                Tableau::NAMES.join(", ")
            ),
        )
    })?;
    if ov.dt.is_some() && ov.cfl.is_some() {
        return Err(cx.err("--dt/--cfl", "give either --dt or --cfl, not both"));
    }
    let step = if let Some(s) = &ov.dt {
        TimeStep::Fixed(positive("--dt", option("--dt", s)?, format!("--dt {s}"))?)
    } else if let Some(s) = &ov.cfl {
        TimeStep::Cfl(positive("--cfl", option("--cfl", s)?, format!("--cfl {s}"))?)
    } else {
        match (&spec.time.dt, spec.time.cfl) {
            (Some(_), Some(_)) => {
                return Err(cx.err(
                    "time",
                    "both dt and cfl are given; give one (a fixed step, or a fraction of the stable step)",
                ))
            }
            (Some(dt), None) => TimeStep::Fixed(positive("time.dt", constant("time.dt", dt)?, format!("dt = {dt}"))?),
            (None, Some(c)) => TimeStep::Cfl(positive("time.cfl", c, format!("cfl = {c}"))?),
            (None, None) => TimeStep::Cfl(DEFAULT_CFL),
        }
    };

    // Adaptive stepping with an embedded pair (unless a fixed dt is given).
    let rtol = positive("time.rtol", spec.time.rtol.unwrap_or(DEFAULT_RTOL), "rtol".into())?;
    let atol = positive("time.atol", spec.time.atol.unwrap_or(DEFAULT_ATOL), "atol".into())?;
    let step = match step {
        TimeStep::Cfl(cfl) if tableau.b_hat.is_some() => TimeStep::Adaptive { cfl, rtol, atol },
        other => {
            if spec.time.rtol.is_some() || spec.time.atol.is_some() {
                return Err(cx.err(
                    "time",
                    format!(
                        "rtol/atol apply to adaptive stepping, which needs an embedded pair (scheme = \"bs32\") \
                         and no fixed dt; the scheme here is {scheme_name}"
                    ),
                ));
            }
            other
        }
    };
    let max_growth = spec.time.max_growth.unwrap_or(crate::integrate::DEFAULT_MAX_GROWTH);
    if max_growth.is_nan() || max_growth <= 1.0 {
        return Err(cx.err(
            "time.max_growth",
            format!("max_growth = {max_growth}; expected a factor above 1"),
        ));
    }

    // Output.
    if let Some(every) = spec.output.every {
        positive("output.every", every, format!("every = {every}"))?;
    }
    let vtk = match &spec.output.vtk {
        None => VtkEncoding::default(),
        Some(w) => VtkEncoding::by_name(w).ok_or_else(|| {
            cx.err(
                "output.vtk",
                format!("\"{w}\" is not a VTK encoding; expected \"binary\" or \"ascii\""),
            )
        })?,
    };
    let output = ov
        .out
        .clone()
        .or_else(|| spec.output.dir.as_ref().map(PathBuf::from))
        .map(|dir| OutputSettings {
            dir,
            every: spec.output.every,
            vtk,
        });

    // Guards.
    let action = |key: &str, v: &Option<String>| -> Result<GuardAction, LoadError> {
        match v {
            None => Ok(GuardAction::Warn),
            Some(w) => GuardAction::by_name(w).ok_or_else(|| {
                cx.err(
                    key,
                    format!("\"{w}\" is not a guard action; expected \"warn\", \"stop\" or \"off\""),
                )
            }),
        }
    };
    let mut guards = Guards {
        edge: action("checks.edge", &spec.checks.edge)?,
        smoothness: action("checks.smoothness", &spec.checks.smoothness)?,
        ..Guards::default()
    };
    if ov.strict {
        guards = guards.strict();
    }

    let slots: Vec<Slot> = slots_used(&f_expr, dim).into_iter().collect();
    let problem = Problem {
        title: spec.title.clone().unwrap_or_else(|| cx.file.to_string()),
        dim,
        lower,
        upper,
        boundary,
        t_end,
        flux: Arc::new(flux),
        initial: Arc::new(initial),
        exact,
        derivatives: Some(Arc::new(super::FileDerivatives {
            program: derivatives,
            affine_in_gradient,
        })),
    };
    Ok(Loaded {
        guards,
        path: PathBuf::from(cx.file),
        text: text.to_string(),
        problem,
        kernel_settings: KernelSettings {
            base,
            k,
            order,
            scales: kernel.scales().to_vec(),
            reproduce,
        },
        kernel,
        h,
        eps,
        tableau,
        scheme_name,
        step,
        max_growth,
        output,
        flux: FluxInfo {
            expr: f_expr,
            slots,
            d_rho,
            d_grad,
            instructions,
            hoisted,
            timed,
            registers,
            native,
        },
        initial_expr,
        exact_expr,
        derivatives: derivatives_for_check,
        tol,
    })
}
