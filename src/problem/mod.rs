//! A problem ∂t ρ + f(t, x, ρ, ∇ρ) = 0 on a box, with initial data and (optionally) the
//! exact solution. At this layer f, ρ₀ and the exact solution are Rust values; the problem
//! file loader builds the same struct from expressions.

pub mod benchmarks;
pub mod load;
pub mod spec;

pub use crate::grid::Boundary;
use crate::grid::{Grid, GridError, MAX_DIM};
use crate::rhs::{Fields, Flux, FluxDerivatives};
use std::fmt;
use std::sync::Arc;

/// A function of (t, x) evaluated over blocks of points: initial data (t = 0) and exact
/// solutions. Compiled expressions implement it, and so does [`PointField`] for closures.
pub trait Field: Send + Sync {
    /// `out[p] = g(t, x_p)` for every point p of the block.
    fn eval_block(&self, t: f64, x: Fields<'_>, out: &mut [f64]);

    /// [`eval_block`](Self::eval_block), saying whether a compiled expression may fold the
    /// block (skip what is constant over it; the values are the same).
    fn eval_block_with(&self, t: f64, x: Fields<'_>, out: &mut [f64], fold: bool) {
        let _ = fold;
        self.eval_block(t, x, out);
    }

    /// [`eval_block_with`](Self::eval_block_with) given the ranges of the coordinates
    /// ([`SpanBounds::of`](crate::expr::SpanBounds::of) `x`), which a caller evaluating the
    /// same points at many t keeps; the values are the same.
    fn eval_block_within(&self, t: f64, x: Fields<'_>, bounds: &crate::expr::SpanBounds, out: &mut [f64], fold: bool) {
        let _ = bounds;
        self.eval_block_with(t, x, out, fold);
    }

    /// For a compiled expression: (instructions executed, instructions of a plain
    /// evaluation) summed over the blocks evaluated so far with folding on.
    fn fold_counts(&self) -> Option<(u64, u64)> {
        None
    }

    /// The value at a single point (convenience; slow for compiled expressions).
    fn at(&self, t: f64, x: &[f64]) -> f64 {
        let mut out = [0.0];
        self.eval_block(t, Fields::new(x, 1, 0, 1), &mut out);
        out[0]
    }
}

/// A [`Field`] given point by point as a Rust closure `g(t, x)`.
pub struct PointField<F>(pub F);

impl<F> Field for PointField<F>
where
    F: Fn(f64, &[f64]) -> f64 + Send + Sync,
{
    fn eval_block(&self, t: f64, x: Fields<'_>, out: &mut [f64]) {
        let dim = x.dim();
        let mut p = [0.0; MAX_DIM];
        for (i, o) in out.iter_mut().enumerate() {
            for (d, pd) in p.iter_mut().enumerate().take(dim) {
                *pd = x.axis(d)[i];
            }
            *o = (self.0)(t, &p[..dim]);
        }
    }
}

/// A shared [`Field`] from a closure of (t, x).
pub fn field(f: impl Fn(f64, &[f64]) -> f64 + Send + Sync + 'static) -> Arc<dyn Field> {
    Arc::new(PointField(f))
}

/// Everything that defines the continuous problem (not how it is discretised).
#[derive(Clone)]
pub struct Problem {
    /// A title for reports.
    pub title: String,
    /// Space dimension n.
    pub dim: usize,
    /// Lower corner of the box of grid points (the paper's Ω₁).
    pub lower: Vec<f64>,
    /// Upper corner.
    pub upper: Vec<f64>,
    /// What lies beyond each axis's ends: zeros (the default) or the axis again (periodic).
    pub boundary: Vec<Boundary>,
    /// Final time T.
    pub t_end: f64,
    /// The function f.
    pub flux: Arc<dyn Flux>,
    /// ρ₀ (evaluated with t = 0).
    pub initial: Arc<dyn Field>,
    /// ρ(t, x) if known: enables error reports.
    pub exact: Option<Arc<dyn Field>>,
    /// ∂f/∂ρ, ∂f/∂(∂_1ρ), …, ∂f/∂(∂_nρ), if known (the file's symbolic derivatives, or a
    /// closure's [`crate::rhs::PointDerivatives`]): enables the stable-step estimate and `cfl`.
    pub derivatives: Option<Arc<dyn FluxDerivatives>>,
}

impl fmt::Debug for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Problem")
            .field("title", &self.title)
            .field("dim", &self.dim)
            .field("lower", &self.lower)
            .field("upper", &self.upper)
            .field("boundary", &self.boundary)
            .field("t_end", &self.t_end)
            .field("exact", &self.exact.is_some())
            .finish()
    }
}

impl Problem {
    /// The grid of spacing `h` on the problem's box, with its boundaries.
    pub fn grid(&self, h: f64) -> Result<Grid, GridError> {
        Grid::with_boundary(&self.lower, &self.upper, h, &self.boundary)
    }
}

/// Why `kpde new` wrote no file.
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    /// The template exists for 1, 2 and 3 dimensions.
    #[error("kpde new --dim {0}: the template is for 1, 2 or 3 dimensions")]
    Dimension(usize),
    /// The file exists and `force` was not given.
    #[error("{0} exists; use --force to overwrite it")]
    Exists(std::path::PathBuf),
    /// Writing failed.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Write the template of [`template`] for problem `name` (the file is `NAME.kpde` unless
/// `name` ends in `.kpde`), atomically; an existing file only with `force`.
pub fn write_template(name: &str, dim: usize, force: bool) -> Result<std::path::PathBuf, TemplateError> {
    if !(1..=3).contains(&dim) {
        return Err(TemplateError::Dimension(dim));
    }
    let path = std::path::PathBuf::from(if name.ends_with(".kpde") {
        name.to_string()
    } else {
        format!("{name}.kpde")
    });
    if path.exists() && !force {
        return Err(TemplateError::Exists(path));
    }
    crate::files::write_atomic(&path, template(dim, name).as_bytes()).map_err(|source| TemplateError::Write {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// A commented problem file for `kpde new`: linear transport of a smooth bump in `dim`
/// dimensions, with its exact solution, small enough to run in a second.
pub fn template(dim: usize, name: &str) -> String {
    let coords = ["x", "y", "z"];
    let speeds = [0.5, -0.3, 0.2];
    let c: Vec<&str> = coords[..dim].to_vec();
    let f: Vec<String> = (0..dim).map(|d| format!("{}*rho_{}", speeds[d], c[d])).collect();
    let r2: Vec<String> = c.iter().map(|v| format!("{v}^2")).collect();
    let shifted: Vec<String> = (0..dim).map(|d| format!("({} - {}*t)^2", c[d], speeds[d])).collect();
    let lower = vec!["-1.5"; dim].join(", ");
    let upper = vec!["1.5"; dim].join(", ");
    // A reproducing stencil at its smallest good eps/h (README, "Reproducing kernels"):
    // measured on this template against the plain kernel at eps/h = 16 (2026-12-24), it
    // reaches a smaller error in less time in every dimension: 1-D 4.8e-6 against 3.6e-5,
    // 2-D 8.2e-4 against 4.0e-3, 3-D 4.4e-2 in 0.07 s against 6.4e-2 in 0.94 s.
    let (h, eps, p, ratio) = match dim {
        1 => ("2^-7", "4*2^-7", 6, "4"),
        2 => ("2^-5", "3.2*2^-5", 6, "3.2"),
        _ => ("2^-4", "3*2^-4", 4, "3"),
    };
    format!(
        r#"# {name}: a kpde problem file (TOML). Edit f, initial and exact, then
#   kpde check {name}.kpde     (what the solver will do)
#   kpde run {name}.kpde       (solve; --json for a machine-readable summary)
#
# The equation is ∂t ρ + f(t, x, ρ, ∇ρ) = 0. This template is linear transport with
# constant velocity: f = a·∇ρ, whose exact solution is the initial bump moved by a·t.
title = "{name}"
dim = {dim}

[pde]
# Variables: t, {vars}, rho, {grads}; constants pi, e and [params];
# functions sin cos … min max norm if(c, a, b), helpers from [functions], diff(expr, var).
f       = "{f}"
initial = "bump({r2})"
exact   = "bump({shifted})"          # optional: enables error reports

[params]
radius = 0.5

[functions]
"bump(r2)" = "max(0, 1 - r2/radius^2)^5"    # a C⁴ bump of the given radius

[domain]
lower = [{lower}]
upper = [{upper}]
t_end = 1.0

[kernel]                  # Wendland φ_{{n,k}}; order 4 uses the scales 1 and 4/5
k     = 2
order = 4
reproduce = {p}             # grid weights with exact discrete moments of degree < {p}; 0 is the
                          # paper's plain kernel, which wants eps/h ≥ 8

[discretisation]
h   = "{h}"               # grid spacing
eps = "{eps}"         # kernel radius: eps/h = {ratio} (reproduce = {p} needs at least that)

[time]
scheme = "rk4"            # or ssprk3, bs32 (adaptive), euler
cfl    = 0.8              # fraction of the computed stable step

[output]
dir = "out/{name}"        # summary.json and snapshots
"#,
        vars = c.join(", "),
        grads = c.iter().map(|v| format!("rho_{v}")).collect::<Vec<_>>().join(", "),
        f = f.join(" + ").replace("+ -", "- "),
        r2 = r2.join(" + "),
        shifted = shifted.join(" + ").replace("- -", "+ "),
    )
}

/// A problem file's derivatives with what their symbolic form says.
pub struct FileDerivatives {
    /// ∂f/∂ρ, ∂f/∂(∂_1ρ), …, compiled.
    pub program: crate::expr::Program,
    /// No ∂f/∂(∂_dρ) mentions a gradient component ([`FluxDerivatives::affine_in_gradient`]).
    pub affine_in_gradient: bool,
}

impl FluxDerivatives for FileDerivatives {
    fn dim(&self) -> usize {
        self.program.outputs() - 1
    }
    fn eval_block(&self, t: f64, x: Fields<'_>, rho: &[f64], grad: Fields<'_>, outs: &mut [&mut [f64]]) {
        self.program.eval(t, x, rho, grad, outs);
    }
    fn reads_only_x(&self) -> bool {
        FluxDerivatives::reads_only_x(&self.program)
    }
    fn affine_in_gradient(&self) -> bool {
        self.affine_in_gradient
    }
}

/// The problem file's derivatives: one compiled program with n + 1 outputs.
impl FluxDerivatives for crate::expr::Program {
    fn dim(&self) -> usize {
        self.outputs() - 1
    }
    fn eval_block(&self, t: f64, x: Fields<'_>, rho: &[f64], grad: Fields<'_>, outs: &mut [&mut [f64]]) {
        self.eval(t, x, rho, grad, outs);
    }
    fn reads_only_x(&self) -> bool {
        !self.uses_t() && self.inputs().iter().all(|s| matches!(s, crate::expr::Slot::X(_)))
    }
}
