//! A problem ∂t ρ + f(t, x, ρ, ∇ρ) = 0 on a box, with initial data and (optionally) the
//! exact solution. At this layer f, ρ₀ and the exact solution are Rust values; the problem
//! file loader builds the same struct from expressions.

pub mod benchmarks;
pub mod load;
pub mod spec;

use crate::grid::MAX_DIM;
use crate::rhs::{Fields, Flux};
use std::fmt;
use std::sync::Arc;

/// A function of (t, x) evaluated over blocks of points: initial data (t = 0) and exact
/// solutions. Compiled expressions implement it, and so does [`PointField`] for closures.
pub trait Field: Send + Sync {
    /// `out[p] = g(t, x_p)` for every point p of the block.
    fn eval_block(&self, t: f64, x: Fields<'_>, out: &mut [f64]);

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
    /// Final time T.
    pub t_end: f64,
    /// The function f.
    pub flux: Arc<dyn Flux>,
    /// ρ₀ (evaluated with t = 0).
    pub initial: Arc<dyn Field>,
    /// ρ(t, x) if known: enables error reports.
    pub exact: Option<Arc<dyn Field>>,
    /// ∂f/∂ρ, ∂f/∂(∂_1ρ), …, ∂f/∂(∂_nρ) as one program with n + 1 outputs, if known: enables
    /// the stable-step estimate.
    pub derivatives: Option<Arc<crate::expr::Program>>,
}

impl fmt::Debug for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Problem")
            .field("title", &self.title)
            .field("dim", &self.dim)
            .field("lower", &self.lower)
            .field("upper", &self.upper)
            .field("t_end", &self.t_end)
            .field("exact", &self.exact.is_some())
            .finish()
    }
}
