//! A problem ∂t ρ + f(t, x, ρ, ∇ρ) = 0 on a box, with initial data and (optionally) the
//! exact solution. At this layer f, ρ₀ and the exact solution are Rust values; the problem
//! file loader builds the same struct from expressions.

pub mod benchmarks;
pub mod spec;

use crate::rhs::Flux;
use std::fmt;
use std::sync::Arc;

/// Initial data ρ₀(x).
pub type InitialFn = Arc<dyn Fn(&[f64]) -> f64 + Send + Sync>;
/// Exact solution ρ(t, x).
pub type ExactFn = Arc<dyn Fn(f64, &[f64]) -> f64 + Send + Sync>;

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
    /// ρ₀.
    pub initial: InitialFn,
    /// ρ(t, x) if known: enables error reports.
    pub exact: Option<ExactFn>,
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
