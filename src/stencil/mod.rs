//! Discrete convolution weights and the engines that apply them.
//!
//! For a kernel ζ, a scale ε and a grid of spacing h the reconstruction (2.6) and its
//! gradient (2.7) at a grid point x_i are finite sums over offsets k = i − j:
//!
//! ```text
//! [ρ]_i   = Σ_k w_k ρ_{i−k},   w_k = hⁿ ζ_ε(k h)
//! ∇[ρ]_i  = Σ_k g_k ρ_{i−k},   g_k = hⁿ ∇ζ_ε(k h)
//! ```
//!
//! w is even in k and g is odd, so every engine works on pairs (k, −k):
//! w_k (ρ_{i−k} + ρ_{i+k}) and g_k (ρ_{i−k} − ρ_{i+k}). Beyond a zero axis's ends the values
//! are zero (the solution is assumed to vanish near the edge of the box, the paper's Ω₁);
//! beyond a periodic axis's ends they are the points at its other end (indices mod N).
//!
//! The stencil knows nothing of the flux f: it is told which outputs ([`Needs`]) to compute.

pub mod cost;
mod direct;
mod fft;
pub mod report;
pub mod reproduce;

pub use direct::{fma_available, DirectEngine, DirectIsa};
pub use fft::{fast_size, piece_length, FftEngine};
pub use reproduce::{Correction, ReproduceError};

use crate::grid::{Grid, GridBox, MAX_DIM};
use crate::kernel::Kernel;

/// Which convolutions a right-hand side needs: the values \[ρ\] and which gradient components.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Needs {
    /// Compute \[ρ\]_i.
    pub values: bool,
    /// Compute ∂_d\[ρ\]_i for each axis d where true.
    pub grad: Vec<bool>,
}

impl Needs {
    /// Everything: values and every gradient component.
    pub fn all(dim: usize) -> Self {
        Needs {
            values: true,
            grad: vec![true; dim],
        }
    }
    /// Nothing.
    pub fn none(dim: usize) -> Self {
        Needs {
            values: false,
            grad: vec![false; dim],
        }
    }
    /// Number of convolutions requested.
    pub fn count(&self) -> usize {
        self.values as usize + self.grad.iter().filter(|&&g| g).count()
    }
    /// Union of two requests.
    pub fn union(&self, other: &Needs) -> Needs {
        Needs {
            values: self.values || other.values,
            grad: self.grad.iter().zip(&other.grad).map(|(a, b)| *a || *b).collect(),
        }
    }
}

/// Convolution weights on the offsets inside the kernel's support.
#[derive(Clone, Debug)]
pub struct Stencil {
    dim: usize,
    h: f64,
    eps: f64,
    half_width: usize,
    center: f64,
    /// Offsets k of the positive half (first non-zero component > 0), `dim` entries each.
    offsets: Vec<i64>,
    /// w_k for each half-offset.
    values: Vec<f64>,
    /// g_k for each half-offset, `dim` entries each.
    grads: Vec<f64>,
    /// The moment correction applied to the sampled weights ([`reproduce`]), if any.
    correction: Option<Correction>,
}

impl Stencil {
    /// Sample `kernel` scaled by `eps` on the lattice h·Zⁿ: every offset with |k| h strictly
    /// inside the support radius (on the boundary the kernel vanishes).
    pub fn new(kernel: &Kernel, h: f64, eps: f64) -> Self {
        let dim = kernel.dim();
        assert!(dim <= MAX_DIM);
        let radius = kernel.support() * eps;
        let m = Self::half_width_for(radius, h);
        let hn = h.powi(dim as i32);
        let center = hn * kernel.zeta_eps(&vec![0.0; dim], eps);
        let mut offsets = Vec::new();
        let mut values = Vec::new();
        let mut grads = Vec::new();
        let side = 2 * m + 1;
        let total = side.pow(dim as u32);
        let mut k = [0i64; MAX_DIM];
        let mut x = [0.0; MAX_DIM];
        let mut g = [0.0; MAX_DIM];
        for flat in 0..total {
            let mut rem = flat;
            for d in (0..dim).rev() {
                k[d] = (rem % side) as i64 - m as i64;
                rem /= side;
            }
            // Positive half: first non-zero component positive.
            match k[..dim].iter().find(|&&c| c != 0) {
                Some(&c) if c > 0 => {}
                _ => continue,
            }
            for d in 0..dim {
                x[d] = k[d] as f64 * h;
            }
            let r = crate::kernel::norm(&x[..dim]);
            if r >= radius {
                continue;
            }
            kernel.grad_zeta_eps(&x[..dim], eps, &mut g[..dim]);
            offsets.extend_from_slice(&k[..dim]);
            values.push(hn * kernel.zeta_eps(&x[..dim], eps));
            grads.extend(g[..dim].iter().map(|v| v * hn));
        }
        Stencil {
            dim,
            h,
            eps,
            half_width: m,
            center,
            offsets,
            values,
            grads,
            correction: None,
        }
    }

    /// The stencil of `kernel` at (h, ε) with its weights corrected so that they reproduce
    /// every monomial of total degree < `reproduce` ([`reproduce`]); `reproduce = 0` is the
    /// plain sampled stencil of [`new`](Self::new).
    pub fn build(kernel: &Kernel, h: f64, eps: f64, reproduce: usize) -> Result<Self, ReproduceError> {
        let mut st = Self::new(kernel, h, eps);
        if reproduce == 0 {
            return Ok(st);
        }
        let half = reproduce::Half {
            dim: st.dim,
            h,
            eps,
            half_width: st.half_width,
            offsets: &st.offsets,
        };
        let (mut center, mut values, mut grads) = (st.center, st.values.clone(), st.grads.clone());
        match reproduce::correct(&half, reproduce, &mut center, &mut values, &mut grads) {
            Ok(c) => {
                (st.center, st.values, st.grads) = (center, values, grads);
                st.correction = Some(c);
                Ok(st)
            }
            Err(e) => {
                // Say which P would work on these taps (each try is a few small SVDs).
                let works = (1..reproduce).rev().find(|&p| {
                    let (mut c, mut v, mut g) = (st.center, st.values.clone(), st.grads.clone());
                    reproduce::correct(&half, p, &mut c, &mut v, &mut g).is_ok()
                });
                Err(e.with_largest(works.unwrap_or(0)))
            }
        }
    }

    /// P of a reproducing stencil (0 for the plain one).
    pub fn reproduce(&self) -> usize {
        self.correction.as_ref().map_or(0, |c| c.degree)
    }
    /// What the moment correction did, for a reproducing stencil.
    pub fn correction(&self) -> Option<&Correction> {
        self.correction.as_ref()
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Grid spacing h.
    pub fn h(&self) -> f64 {
        self.h
    }
    /// Kernel scale ε.
    pub fn eps(&self) -> f64 {
        self.eps
    }
    /// The half-width m a stencil of support radius `radius` has on spacing `h`: the
    /// largest m with m·h < radius (without building the stencil).
    pub fn half_width_for(radius: f64, h: f64) -> usize {
        let mut m = (radius / h).floor() as usize;
        if m as f64 * h >= radius && m > 0 {
            m -= 1;
        }
        m
    }

    /// Half-width m: offsets run over −m … m on every axis.
    pub fn half_width(&self) -> usize {
        self.half_width
    }
    /// w_0.
    pub fn center(&self) -> f64 {
        self.center
    }
    /// Number of (k, −k) pairs.
    pub fn pairs(&self) -> usize {
        self.values.len()
    }
    /// Total number of taps (offsets with a non-zero weight support), 2·pairs + 1.
    pub fn taps(&self) -> usize {
        2 * self.pairs() + 1
    }
    /// Offset of pair `p`.
    pub fn offset(&self, p: usize) -> &[i64] {
        &self.offsets[p * self.dim..(p + 1) * self.dim]
    }
    /// w_k of pair `p`.
    pub fn value_weight(&self, p: usize) -> f64 {
        self.values[p]
    }
    /// g_k of pair `p`.
    pub fn grad_weight(&self, p: usize) -> &[f64] {
        &self.grads[p * self.dim..(p + 1) * self.dim]
    }
}

/// A way of computing the convolutions of a state with a stencil.
///
/// `values` has the grid's length and `grad` is axis-major (`grad[d·N + i]`); only the
/// outputs requested in `needs` are written, the others are left untouched.
pub trait ConvolutionEngine: Send {
    /// Compute the requested convolutions of `rho`.
    fn apply(&mut self, rho: &[f64], needs: &Needs, values: &mut [f64], grad: &mut [f64]);
    /// A short name for reports.
    fn name(&self) -> &'static str;
    /// Skip work on inputs that are zero where the engine can (default: nothing to skip).
    fn set_skip_empty(&mut self, _on: bool) {}
    /// The size the skip's "zero" is relative to (inputs below a tiny fraction of it count
    /// as zero): `None` (default) means max|ρ_i| of the input. A process of a distributed
    /// run sets the global maximum here, so that it skips exactly what one process would.
    fn set_skip_scale(&mut self, _scale: Option<f64>) {}
    /// Offer sets of boxes of outputs (grid multi-indices), of which
    /// [`select_output_set`](Self::select_output_set) picks the one to compute. Returns
    /// false if the engine cannot restrict its outputs (the default; it then computes
    /// them all and `done` covers the whole grid).
    fn set_output_sets(&mut self, _sets: Vec<Vec<GridBox>>) -> bool {
        false
    }
    /// Compute only the outputs of set `k` (given by
    /// [`set_output_sets`](Self::set_output_sets)) from now on; `None`: all. Outputs outside
    /// the set are left as they are, and `done` is called on the set's pieces only.
    fn select_output_set(&mut self, _set: Option<usize>) {}
    /// The caller's promise that every later call passes the same output buffers and that
    /// nothing else writes them between calls. An engine may then leave outputs it knows
    /// to be zero already, and zero again, unwritten (the direct engine does for its skipped
    /// windows); the outputs are the same either way.
    fn keep_outputs(&mut self) {}
    /// For the calls of [`apply_then`](Self::apply_then) from now on: `true` says the caller
    /// reads their outputs in `done` only, so an engine may compute them into scratch of
    /// its own and leave the output buffers, and what they hold, untouched (the direct
    /// engine's 2-D row loop does). `false` (the default) asks for the outputs in the
    /// buffers as well. The values handed to `done` are the same either way.
    fn hand_on_only(&mut self, _on: bool) {}

    /// [`apply`](Self::apply), then `done(start, values, grad)` for consecutive pieces of
    /// the outputs covering the whole grid: `values` is \[ρ\] at the points
    /// `start .. start + values.len()` and `grad[d]` is ∂_d\[ρ\] there. `values` must have
    /// the grid's length and `grad` dim times that, whatever `needs` says; outputs not
    /// needed are passed as they are in the buffers.
    ///
    /// Pieces are handed out in parallel. An engine that computes its outputs piece by piece
    /// calls `done` on a piece as soon as it is finished, on the same thread, while the
    /// outputs are still in cache and without a second parallel phase (the direct engine
    /// does); the default computes everything first.
    fn apply_then(&mut self, rho: &[f64], needs: &Needs, values: &mut [f64], grad: &mut [f64], done: &Done<'_>) {
        self.apply(rho, needs, values, grad);
        pieces_then(needs.grad.len(), values, grad, done);
    }

    /// Whether [`apply_source_then`](Self::apply_source_then) reads its source straight
    /// into the engine's own buffers (default: no, it only gathers the source into a new
    /// vector first, which saves nothing).
    fn reads_sources(&self) -> bool {
        false
    }

    /// [`apply_then`](Self::apply_then) of the input `src` produces piece by piece: for an
    /// engine that copies its input anyway ([`reads_sources`](Self::reads_sources)), the
    /// input need never be stored as a vector of its own. The default gathers it into one.
    fn apply_source_then(
        &mut self,
        src: &dyn Source,
        needs: &Needs,
        values: &mut [f64],
        grad: &mut [f64],
        done: &Done<'_>,
    ) {
        let mut rho = vec![0.0; src.len()];
        src.write_into(0, &mut rho);
        self.apply_then(&rho, needs, values, grad, done);
    }
}

/// An input of the convolutions given point by point: the values at grid points (flat
/// index) `at .. at + out.len()` on request, on any thread, for pieces in any order. The
/// same point must get the same value whatever piece it is asked in.
pub trait Source: Sync {
    /// Number of points.
    fn len(&self) -> usize;
    /// True without points.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The values at `at .. at + out.len()` into `out`.
    fn write_into(&self, at: usize, out: &mut [f64]);
    /// True if [`write_into`](Self::write_into) would write +0 at every point of `at .. at
    /// + len` (known without computing them); false when that is not known (the default).
    fn known_zero(&self, _at: usize, _len: usize) -> bool {
        false
    }
}

/// A state already in memory as a [`Source`].
pub struct Stored<'a>(pub &'a [f64]);

impl Source for Stored<'_> {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn write_into(&self, at: usize, out: &mut [f64]) {
        out.copy_from_slice(&self.0[at..at + out.len()]);
    }
}

/// A buffer written by parallel work items at disjoint indices (each user says why its
/// items are disjoint where it writes through it).
#[derive(Clone, Copy)]
pub(crate) struct OutPtr(pub(crate) *mut f64);
// SAFETY: only used for writes to disjoint index ranges, see each use.
unsafe impl Send for OutPtr {}
unsafe impl Sync for OutPtr {}
impl OutPtr {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    pub(crate) fn get(self) -> *mut f64 {
        self.0
    }
}

/// The callback of [`ConvolutionEngine::apply_then`]: first output index, \[ρ\] and one
/// slice per gradient component over the piece, and the offsets into the piece outside of
/// which every needed output is exactly zero (the engine skipped their empty windows; the
/// whole piece where it knows nothing of the kind).
pub type Done<'a> = dyn Fn(usize, &[f64], &[&[f64]], std::ops::Range<usize>) + Sync + 'a;

/// Points per piece handed to [`Done`] by engines without their own decomposition.
const PIECE: usize = 4096;

/// Call `done` on pieces of already computed outputs, in parallel.
pub(crate) fn pieces_then(dim: usize, values: &[f64], grad: &[f64], done: &Done<'_>) {
    use rayon::prelude::*;
    let n = values.len();
    assert_eq!(grad.len(), dim * n);
    (0..n.div_ceil(PIECE)).into_par_iter().for_each(|c| {
        let start = c * PIECE;
        let len = PIECE.min(n - start);
        let mut gs: [&[f64]; MAX_DIM] = [&[]; MAX_DIM];
        for (d, g) in gs.iter_mut().enumerate().take(dim) {
            *g = &grad[d * n + start..][..len];
        }
        done(start, &values[start..start + len], &gs[..dim], 0..len);
    });
}

/// The slow, obviously-correct oracle: for every grid point, sum over every other grid
/// point in the kernel's support, evaluating h^n ζ_ε(x_i − x_j) and h^n ∇ζ_ε(x_i − x_j)
/// directly from the kernel (no precomputed weights). O(N · window); tests only.
pub fn naive_convolution(grid: &Grid, kernel: &Kernel, eps: f64, rho: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n = grid.len();
    let dim = grid.dim();
    let h = grid.h();
    let hn = h.powi(dim as i32);
    let radius = kernel.support() * eps;
    let reach = (radius / h).ceil() as i64 + 1;
    let mut values = vec![0.0; n];
    let mut grad = vec![0.0; dim * n];
    let mut ii = [0usize; MAX_DIM];
    let mut xi = [0.0; MAX_DIM];
    let mut diff = [0.0; MAX_DIM];
    let mut g = [0.0; MAX_DIM];
    for i in 0..n {
        grid.unflatten(i, &mut ii);
        grid.point(i, &mut xi);
        // Scan the window of multi-indices within `reach` of ii: clipped to the grid on a
        // zero axis, unclipped (and read mod N) on a periodic one.
        let lo: Vec<i64> = (0..dim)
            .map(|d| {
                let l = ii[d] as i64 - reach;
                if grid.periodic(d) {
                    l
                } else {
                    l.max(0)
                }
            })
            .collect();
        let hi: Vec<i64> = (0..dim)
            .map(|d| {
                let u = ii[d] as i64 + reach;
                if grid.periodic(d) {
                    u
                } else {
                    u.min(grid.shape()[d] as i64 - 1)
                }
            })
            .collect();
        let mut jj: Vec<i64> = lo.clone();
        'scan: loop {
            let mut flat = 0usize;
            for d in 0..dim {
                let j = jj[d].rem_euclid(grid.shape()[d] as i64) as usize;
                flat += j * grid.strides()[d];
                diff[d] = (ii[d] as i64 - jj[d]) as f64 * h;
            }
            let v = kernel.zeta_eps(&diff[..dim], eps) * hn;
            kernel.grad_zeta_eps(&diff[..dim], eps, &mut g[..dim]);
            values[i] += v * rho[flat];
            for d in 0..dim {
                grad[d * n + i] += g[d] * hn * rho[flat];
            }
            // Next multi-index in the window.
            let mut d = dim;
            loop {
                if d == 0 {
                    break 'scan;
                }
                d -= 1;
                if jj[d] < hi[d] {
                    jj[d] += 1;
                    jj[d + 1..dim].copy_from_slice(&lo[d + 1..dim]);
                    break;
                }
            }
        }
    }
    (values, grad)
}
