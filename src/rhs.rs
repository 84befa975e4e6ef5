//! The semi-discrete system of Theorem 2.2:
//!
//! ```text
//! ρ_i'(t) = −f(t, x_i, [ρ]_i, ∇[ρ]_i),   [ρ]_i = hⁿ Σ_j ρ_j ζ_ε(x_i − x_j)   (2.6)
//!                                         ∇[ρ]_i = hⁿ Σ_j ρ_j ∇ζ_ε(x_i − x_j)  (2.7)
//! ```
//!
//! [`SemiDiscrete`] owns the grid coordinates, the convolution engine and the buffers for
//! \[ρ\] and ∇\[ρ\]; a call to [`SemiDiscrete::rhs_into`] allocates nothing. The flux f is
//! evaluated over blocks of points (structure of arrays), so a compiled expression can walk
//! its code once per block.

use crate::expr::SpanBounds;
use crate::fields::MAX_DIM;
use crate::grid::Grid;
use crate::integrate::{Combination, OdeSystem, ZERO_BLOCK};
use crate::kernel::Kernel;
use crate::scan::all_zero;
use crate::stencil::{cost, ConvolutionEngine, DirectEngine, FftEngine, Needs, OutPtr, Source, Stencil};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

pub use crate::fields::BLOCK;

pub use crate::fields::Fields;

/// The inputs of f on a block of grid points.
#[derive(Clone, Copy, Debug)]
pub struct FluxBlock<'a> {
    /// Time.
    pub t: f64,
    /// Coordinates of the points.
    pub x: Fields<'a>,
    /// \[ρ\] at the points (zeros if the flux does not need it).
    pub rho: &'a [f64],
    /// ∇\[ρ\] at the points (zeros in components the flux does not need).
    pub grad: Fields<'a>,
    /// The flux's precomputed fields at the points ([`Flux::precompute`]), followed by its
    /// timed fields at `t` ([`Flux::eval_timed`]) or not, or none (the flux then computes
    /// everything itself).
    pub pre: Fields<'a>,
    /// A compiled flux may fold the block (skip what is constant over it; same results).
    pub fold: bool,
}

impl FluxBlock<'_> {
    /// Number of points in the block.
    pub fn len(&self) -> usize {
        self.rho.len()
    }
    /// True for an empty block.
    pub fn is_empty(&self) -> bool {
        self.rho.is_empty()
    }
}

/// The function f(t, x, ρ, ∇ρ) of ∂t ρ + f = 0, evaluated on blocks.
pub trait Flux: Send + Sync {
    /// Space dimension.
    fn dim(&self) -> usize;
    /// Which of \[ρ\], ∂_d\[ρ\] f reads (the others are not computed).
    fn needs(&self) -> Needs;
    /// `out[p] = f(t, x_p, ρ_p, ∇ρ_p)` for every point p of the block.
    fn eval_block(&self, block: &FluxBlock<'_>, out: &mut [f64]);
    /// Number of per-point fields the flux can use precomputed (parts of f that depend on
    /// the coordinates alone, evaluated once per grid point instead of once per stage).
    fn precomputed_fields(&self) -> usize {
        0
    }
    /// Fill those fields for the points `x`, axis-major: field k of point p at
    /// `out[k·N + p]`, N = number of points.
    fn precompute(&self, _x: Fields<'_>, _out: &mut [f64]) {}
    /// Number of per-point fields of t and x alone (no \[ρ\], no ∇\[ρ\]) that the flux can
    /// use computed by [`eval_timed`](Self::eval_timed): the solver computes them once per
    /// distinct t and passes them, after the precomputed fields, in [`FluxBlock::pre`].
    fn timed_fields(&self) -> usize {
        0
    }
    /// Those fields at time `t` for the points `x` (whose precomputed fields are `pre`):
    /// field k into `outs[k]`. Folding as in [`FluxBlock::fold`].
    fn eval_timed(&self, _t: f64, _x: Fields<'_>, _pre: Fields<'_>, _outs: &mut [&mut [f64]], _fold: bool) {}
    /// If every timed field is one constant over all the points `x` (with precomputed
    /// fields `pre`) at time `t`, provably and bitwise as [`eval_timed`](Self::eval_timed)
    /// would compute it, write the constants to `out` (one per field) and return true; false
    /// (the default) says nothing. Lets the solver fill long stretches where a compactly
    /// supported source vanishes without evaluating them.
    fn timed_constant(&self, _t: f64, _x: Fields<'_>, _pre: Fields<'_>, _out: &mut [f64]) -> bool {
        false
    }
    /// [`timed_constant`](Self::timed_constant) for points whose coordinate and
    /// precomputed-field ranges are `bounds` ([`SpanBounds::of`] those points), without
    /// reading them: `Some` of the same answer, or `None` (the default) if the flux cannot
    /// answer from the ranges (the caller then asks `timed_constant`).
    fn timed_constant_within(&self, _t: f64, _bounds: &SpanBounds, _out: &mut [f64]) -> Option<bool> {
        None
    }
    /// True if f(t, x, 0, 0) = 0 for every t and x (symbolically): blocks whose \[ρ\] and
    /// ∇\[ρ\] are all zero then need no evaluation. False (the default) if unknown.
    fn vanishes_at_zero(&self) -> bool {
        false
    }

    /// For a compiled flux: (instructions executed, instructions of a plain evaluation)
    /// summed over the blocks evaluated so far with folding on.
    fn fold_counts(&self) -> Option<(u64, u64)> {
        None
    }
}

/// ∂f/∂ρ and ∂f/∂(∂_dρ), d = 1 … n, over a block of points: what the stable-step estimate
/// ([`crate::stability`]) needs of f. The problem file's symbolic derivatives (a compiled
/// program) implement it, and so does [`PointDerivatives`] for closures.
pub trait FluxDerivatives: Send + Sync {
    /// Space dimension n.
    fn dim(&self) -> usize;
    /// `outs[0][p]` = ∂f/∂ρ and `outs[1 + d][p]` = ∂f/∂(∂_dρ) at point p of the block, for
    /// the inputs \[ρ\] = `rho`, ∇\[ρ\] = `grad`. A non-finite value (f not differentiable
    /// there) is replaced by difference quotients of f by the estimate.
    fn eval_block(&self, t: f64, x: Fields<'_>, rho: &[f64], grad: Fields<'_>, outs: &mut [&mut [f64]]);
    /// Whether the derivatives read only the coordinates (not t, \[ρ\] or ∇\[ρ\]): f is then
    /// affine in ρ and ∇ρ with coefficients fixed in time, and the stable step is the same at
    /// every time. The default, false, claims nothing.
    fn reads_only_x(&self) -> bool {
        false
    }
    /// Whether ∂f/∂(∇ρ) provably does not read ∇ρ: f is affine in ∇ρ for fixed t, x and ρ
    /// (transport, Burgers written as ρ ρ_x). Such an f has no Riccati term, so a kink of ρ is
    /// not created through the gradient (a shock of ρ itself is the smoothness guard's),
    /// and the kink indicator stays off ([`crate::guards`]; it is also off for a problem
    /// without derivatives). The default, false, claims nothing: a closure's derivatives
    /// ([`PointDerivatives`]) leave the indicator on.
    fn affine_in_gradient(&self) -> bool {
        false
    }
}

/// The derivatives of a flux given point by point as a Rust closure
/// `d(t, x, rho, grad, out)` that writes ∂f/∂ρ into `out[0]` and ∂f/∂(∂_dρ) into `out[1 + d]`.
pub struct PointDerivatives<F> {
    dim: usize,
    d: F,
}

impl<F> PointDerivatives<F>
where
    F: Fn(f64, &[f64], f64, &[f64], &mut [f64]) + Send + Sync,
{
    /// Derivatives of a flux on `dim` axes.
    pub fn new(dim: usize, d: F) -> Self {
        assert!((1..=MAX_DIM).contains(&dim));
        PointDerivatives { dim, d }
    }
}

impl<F> FluxDerivatives for PointDerivatives<F>
where
    F: Fn(f64, &[f64], f64, &[f64], &mut [f64]) + Send + Sync,
{
    fn dim(&self) -> usize {
        self.dim
    }
    fn eval_block(&self, t: f64, x: Fields<'_>, rho: &[f64], grad: Fields<'_>, outs: &mut [&mut [f64]]) {
        let dim = self.dim;
        let (mut xp, mut gp, mut out) = ([0.0; MAX_DIM], [0.0; MAX_DIM], [0.0; MAX_DIM + 1]);
        for p in 0..rho.len() {
            for d in 0..dim {
                xp[d] = x.axis(d)[p];
                gp[d] = if grad.dim() == dim { grad.axis(d)[p] } else { 0.0 };
            }
            (self.d)(t, &xp[..dim], rho[p], &gp[..dim], &mut out[..dim + 1]);
            for (o, v) in outs.iter_mut().zip(&out[..dim + 1]) {
                o[p] = *v;
            }
        }
    }
}

/// A flux given point by point as a Rust closure `f(t, x, rho, grad)`.
pub struct PointFlux<F> {
    dim: usize,
    needs: Needs,
    f: F,
}

impl<F> PointFlux<F>
where
    F: Fn(f64, &[f64], f64, &[f64]) -> f64 + Send + Sync,
{
    /// A closure flux that reads \[ρ\] and every gradient component.
    pub fn new(dim: usize, f: F) -> Self {
        assert!((1..=MAX_DIM).contains(&dim));
        PointFlux {
            dim,
            needs: Needs::all(dim),
            f,
        }
    }
    /// A closure flux that declares what it reads (the rest is passed as zeros).
    pub fn with_needs(dim: usize, needs: Needs, f: F) -> Self {
        assert!((1..=MAX_DIM).contains(&dim));
        assert_eq!(needs.grad.len(), dim);
        PointFlux { dim, needs, f }
    }
}

impl<F> Flux for PointFlux<F>
where
    F: Fn(f64, &[f64], f64, &[f64]) -> f64 + Send + Sync,
{
    fn dim(&self) -> usize {
        self.dim
    }
    fn needs(&self) -> Needs {
        self.needs.clone()
    }
    fn eval_block(&self, b: &FluxBlock<'_>, out: &mut [f64]) {
        let dim = self.dim;
        let mut x = [0.0; MAX_DIM];
        let mut g = [0.0; MAX_DIM];
        for (p, o) in out.iter_mut().enumerate() {
            for d in 0..dim {
                x[d] = b.x.axis(d)[p];
                g[d] = b.grad.axis(d)[p];
            }
            *o = (self.f)(b.t, &x[..dim], b.rho[p], &g[..dim]);
        }
    }
}

/// Which convolution engine computes \[ρ\] and ∇\[ρ\].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Engine {
    /// The direct sum over the stencil ([`DirectEngine`]).
    Direct,
    /// Zero-padded FFT ([`FftEngine`]).
    Fft,
    /// Whichever the cost model expects to be faster.
    #[default]
    Auto,
}

impl Engine {
    /// Parse `direct`, `fft` or `auto`.
    pub fn by_name(s: &str) -> Option<Engine> {
        match s {
            "direct" => Some(Engine::Direct),
            "fft" => Some(Engine::Fft),
            "auto" => Some(Engine::Auto),
            _ => None,
        }
    }

    /// Direct or FFT for this grid and stencil, by the cost model of [`crate::stencil::cost`]:
    /// `direct_over_fft` is the cost of a direct multiply-add relative to an FFT operation
    /// ([`cost::BUILT_IN`] unless the front end hands in this machine's calibration).
    pub fn resolve(self, grid: &Grid, stencil: &Stencil, needs: &Needs, direct_over_fft: f64) -> Engine {
        match self {
            Engine::Auto => {
                let direct = cost::direct_units(grid.len(), stencil.pairs(), grid.dim()) * direct_over_fft;
                let fft = cost::fft_grid_units(grid.shape(), |d| grid.periodic(d), stencil.half_width(), needs.count());
                if fft < direct {
                    Engine::Fft
                } else {
                    Engine::Direct
                }
            }
            e => e,
        }
    }
}

/// The spatial discretisation: the kernel, the grid spacing h and the kernel scale ε.
#[derive(Clone, Debug)]
pub struct Discretisation {
    /// The kernel ζ (unscaled).
    pub kernel: Kernel,
    /// Grid spacing h.
    pub h: f64,
    /// Kernel scale ε.
    pub eps: f64,
    /// P of the reproducing correction of the stencil (0: the plain sampled kernel;
    /// [`crate::stencil::reproduce`]).
    pub reproduce: usize,
}

impl Discretisation {
    /// The stencil of this discretisation ([`Stencil::build`]).
    pub fn stencil(&self) -> Result<Stencil, crate::stencil::ReproduceError> {
        Stencil::build(&self.kernel, self.h, self.eps, self.reproduce)
    }
}

/// The semi-discrete right-hand side on a grid.
pub struct SemiDiscrete {
    grid: Grid,
    stencil: Stencil,
    engine: Box<dyn ConvolutionEngine>,
    flux: Arc<dyn Flux>,
    /// What an observed evaluation computes: f's needs, and \[ρ\] when
    /// [`require_values`](Self::require_values) asked for it.
    needs: Needs,
    /// What an evaluation nobody observes computes: f's needs only.
    inner_needs: Needs,
    /// Whether the next evaluations are observed ([`OdeSystem::observe`]).
    observed: bool,
    coords: Vec<f64>,
    values: Vec<f64>,
    grad: Vec<f64>,
    evaluations: u64,
    /// Per block of [`ZERO_BLOCK`] points of a marked evaluation's output: whether some
    /// value in it is not zero.
    nonzero: Vec<AtomicBool>,
    /// An output set is selected (evaluations then write part of the output only).
    output_set: bool,
    /// The flux's precomputed fields on the grid (axis-major), empty when not used.
    pre: Vec<f64>,
    /// f(t, x, 0, 0) = 0 (the flux says so and it holds at t = 0 on this grid).
    vanishes: bool,
    /// Skip work on zero inputs: the engine's empty windows, and f on blocks whose inputs
    /// are all zero when `vanishes`.
    skip_empty: bool,
    /// Let a compiled f fold blocks ([`FluxBlock::fold`]).
    fold: bool,
    /// The flux's timed fields at the latest distinct times (none when the flux has none
    /// or hoisting is off).
    timed: Option<TimedCache>,
}

/// The flux's timed fields ([`Flux::timed_fields`]) at the two most recent distinct times
/// t: RK4 evaluates f at t, twice at t + dt/2 and at t + dt, which is the next step's t, so
/// two slots make two new times per step out of four evaluations. A slot is filled block by
/// block as f needs it (blocks f skips are not computed), and a block's values are reused
/// only for the same points (the engines hand out the same pieces at every evaluation;
/// another decomposition, e.g. an output set, computes its blocks anew).
struct TimedCache {
    /// Fields per point.
    k: usize,
    slots: [TimedSlot; 2],
    /// Epochs handed out so far: a stamp is valid only for its slot's current epoch.
    epoch: u64,
    /// Evaluations so far (the slots' last use).
    clock: u64,
    /// Points at which the fields were computed, summed over fields' evaluations.
    computed: std::sync::atomic::AtomicU64,
    /// Points filled by [`TimedCache::prefill`] (constant stretches, not evaluated).
    prefilled: u64,
    /// Distinct times to skip prefilling after a prefill that found nothing constant.
    prefill_pause: u32,
    /// The ranges of each stretch's coordinates and precomputed fields, computed at the
    /// first prefill (they do not change).
    bounds: Vec<SpanBounds>,
}

struct TimedSlot {
    /// The bits of t the slot holds, if any.
    key: Option<u64>,
    epoch: u64,
    last_used: u64,
    /// Field f of point p at `data[f·N + p]`.
    data: Vec<f64>,
    /// At the first point p of each block computed: `epoch << 16 | block length`.
    stamp: Vec<u64>,
    /// Per stretch of [`TimedCache::STRETCH`] points: the epoch in which the prefill filled
    /// it (0: not filled).
    stretch: Vec<u64>,
}

/// What a slot newly given to a time prefills from: the flux, the coordinates
/// (axis-major), the precomputed fields and their number.
type Prefill<'a> = (&'a dyn Flux, &'a [f64], &'a [f64], usize);

/// Where a block finds a slot's fields (raw, for the engine's parallel pieces).
#[derive(Clone, Copy)]
struct TimedView {
    k: usize,
    epoch: u64,
    data: *mut f64,
    stamp: *mut u64,
    stretch: *const u64,
}
// SAFETY: the pointers are used only inside one `rhs_part_into` call, for the disjoint
// pieces the engine hands out (each block's stamp and values by the one thread holding it).
unsafe impl Send for TimedView {}
unsafe impl Sync for TimedView {}

impl TimedCache {
    fn new(k: usize, n: usize) -> Self {
        let slot = || TimedSlot {
            key: None,
            epoch: 0,
            last_used: 0,
            data: vec![0.0; k * n],
            stamp: vec![0; n],
            stretch: vec![0; n.div_ceil(Self::STRETCH)],
        };
        TimedCache {
            k,
            slots: [slot(), slot()],
            epoch: 0,
            clock: 0,
            computed: Default::default(),
            prefilled: 0,
            prefill_pause: 0,
            bounds: Vec::new(),
        }
    }

    /// Points per stretch the prefill analyses at once.
    const STRETCH: usize = 4096;
    /// Distinct times without a prefill after one that found nothing constant.
    const PAUSE: u32 = 7;

    /// For a slot just given to time t (`view`'s index `i`): fill, without evaluating them,
    /// the stretches of [`STRETCH`](Self::STRETCH) points where the flux proves every timed
    /// field constant ([`Flux::timed_constant`]), and mark them with the slot's epoch. Where a prefill finds no
    /// such stretch (a source supported everywhere), the next few times skip it, so a
    /// problem without vanishing stretches pays one analysis per stretch every
    /// [`PAUSE`](Self::PAUSE) + 1 distinct times.
    fn prefill(&mut self, i: usize, t: f64, flux: &dyn Flux, coords: &[f64], pre: &[f64], n_pre: usize) {
        use rayon::prelude::*;
        if self.prefill_pause > 0 {
            self.prefill_pause -= 1;
            return;
        }
        let (k, n) = (self.k, self.slots[i].stamp.len());
        let stretches = n.div_ceil(Self::STRETCH);
        let fields_of = |p: usize, len: usize| {
            let mut fields: [&[f64]; MAX_DIM] = [&[]; MAX_DIM];
            for (f, slot) in fields.iter_mut().enumerate().take(n_pre) {
                *slot = &pre[f * n + p..][..len];
            }
            fields
        };
        if self.bounds.len() != stretches {
            self.bounds = (0..stretches)
                .into_par_iter()
                .map(|c| {
                    let p = c * Self::STRETCH;
                    let len = Self::STRETCH.min(n - p);
                    let fields = fields_of(p, len);
                    SpanBounds::of(Fields::new(coords, n, p, len), Fields::from_axes(&fields[..n_pre]))
                })
                .collect();
        }
        let bounds = &self.bounds;
        let epoch = self.slots[i].epoch;
        let data = OutPtr(self.slots[i].data.as_mut_ptr());
        let filled: u64 = self.slots[i]
            .stretch
            .par_iter_mut()
            .enumerate()
            .map(|(c, mark)| {
                let p = c * Self::STRETCH;
                let len = Self::STRETCH.min(n - p);
                let mut vals = vec![0.0; k];
                let constant = flux.timed_constant_within(t, &bounds[c], &mut vals).unwrap_or_else(|| {
                    let fields = fields_of(p, len);
                    let x = Fields::new(coords, n, p, len);
                    flux.timed_constant(t, x, Fields::from_axes(&fields[..n_pre]), &mut vals)
                });
                if !constant {
                    return 0;
                }
                for (f, &v) in vals.iter().enumerate().take(k) {
                    // SAFETY: stretch c owns the points p .. p + len of every field (the
                    // chunks of the stamps are disjoint, and so are these ranges of data).
                    unsafe { std::slice::from_raw_parts_mut(data.get().add(f * n + p), len) }.fill(v);
                }
                *mark = epoch;
                len as u64
            })
            .sum();
        self.prefilled += filled;
        if filled == 0 {
            self.prefill_pause = Self::PAUSE;
        }
    }

    /// The slot for time t: the one holding it, or else the least recently used one,
    /// emptied (a new epoch) and given to t.
    /// `fill = Some((flux, coords, pre, n_pre))` prefills a slot that is given to t
    /// ([`prefill`](Self::prefill)).
    fn view(&mut self, t: f64, fill: Option<Prefill<'_>>) -> TimedView {
        self.clock += 1;
        let key = t.to_bits();
        let i = match self.slots.iter().position(|s| s.key == Some(key)) {
            Some(i) => i,
            None => {
                let i = usize::from(self.slots[1].last_used < self.slots[0].last_used);
                self.epoch += 1;
                let s = &mut self.slots[i];
                s.key = Some(key);
                s.epoch = self.epoch;
                if let Some((flux, coords, pre, n_pre)) = fill {
                    self.prefill(i, t, flux, coords, pre, n_pre);
                }
                i
            }
        };
        let s = &mut self.slots[i];
        s.last_used = self.clock;
        TimedView {
            k: self.k,
            epoch: s.epoch,
            data: s.data.as_mut_ptr(),
            stamp: s.stamp.as_mut_ptr(),
            stretch: s.stretch.as_ptr(),
        }
    }
}

impl SemiDiscrete {
    /// The system for `flux` on `grid`, with the kernel scaled by `eps`, using the direct engine.
    pub fn new(grid: Grid, kernel: &Kernel, eps: f64, flux: Arc<dyn Flux>) -> Self {
        Self::with_engine(grid, kernel, eps, flux, Engine::Direct)
    }

    /// The same with a choice of convolution engine ([`Engine::Auto`] is resolved with the
    /// built-in cost ratio [`cost::BUILT_IN`]; resolve it first to use a calibration).
    pub fn with_engine(grid: Grid, kernel: &Kernel, eps: f64, flux: Arc<dyn Flux>, engine: Engine) -> Self {
        assert_eq!(grid.dim(), kernel.dim(), "kernel and grid dimensions differ");
        let stencil = Stencil::new(kernel, grid.h(), eps);
        Self::with_stencil(grid, stencil, flux, engine)
    }

    /// The same with a stencil already built (on `grid`'s spacing), so that a caller that
    /// needed it first, for the engine choice, does not build it twice.
    pub fn with_stencil(grid: Grid, stencil: Stencil, flux: Arc<dyn Flux>, engine: Engine) -> Self {
        assert_eq!(grid.dim(), flux.dim(), "flux and grid dimensions differ");
        assert_eq!(grid.h(), stencil.h(), "stencil and grid spacings differ");
        let mut engine: Box<dyn ConvolutionEngine> =
            match engine.resolve(&grid, &stencil, &flux.needs(), cost::BUILT_IN) {
                Engine::Fft => Box::new(FftEngine::new(&grid, &stencil)),
                _ => Box::new(DirectEngine::new(&grid, &stencil)),
            };
        // `values` and `grad` below are written by the engine alone, always these two.
        engine.keep_outputs();
        let n = grid.len();
        let dim = grid.dim();
        let coords = grid.coordinates_axis_major();
        let pre = precompute(&*flux, &coords, n);
        let vanishes = flux.vanishes_at_zero() && vanishes_on_grid(&*flux, &coords, n);
        let timed = timed_cache(&*flux, n);
        SemiDiscrete {
            pre,
            timed,
            vanishes,
            skip_empty: true,
            fold: true,
            coords,
            values: vec![0.0; n],
            grad: vec![0.0; dim * n],
            needs: flux.needs(),
            inner_needs: flux.needs(),
            observed: true,
            grid,
            stencil,
            engine,
            flux,
            evaluations: 0,
            nonzero: (0..n.div_ceil(ZERO_BLOCK)).map(|_| AtomicBool::new(false)).collect(),
            output_set: false,
        }
    }

    /// Skip (default) or compute the convolutions on windows where the state is zero.
    pub fn set_skip_empty(&mut self, on: bool) {
        self.engine.set_skip_empty(on);
        self.skip_empty = on;
    }

    /// True if blocks whose convolutions are all zero skip the evaluation of f (f vanishes
    /// there, and the skip is on).
    pub fn skips_zero_blocks(&self) -> bool {
        self.vanishes && self.skip_empty
    }

    /// Evaluate the parts of f that depend on the coordinates alone once per grid point at
    /// start-up (default, when the flux offers any) or, with `false`, at every evaluation.
    /// The results are bitwise the same.
    pub fn set_hoist(&mut self, on: bool) {
        if !on {
            self.pre = Vec::new();
            self.timed = None;
        } else if self.pre.is_empty() && self.timed.is_none() {
            self.pre = precompute(&*self.flux, &self.coords, self.grid.len());
            self.timed = timed_cache(&*self.flux, self.grid.len());
        }
    }

    /// Number of timed fields cached per distinct t ([`Flux::timed_fields`]; 0 without
    /// hoisting).
    pub fn timed_fields(&self) -> usize {
        self.timed.as_ref().map_or(0, |c| c.k)
    }

    /// Points at which the timed fields were computed so far (each point once per distinct
    /// t it was needed at, if the cache works).
    pub fn timed_points_computed(&self) -> u64 {
        self.timed
            .as_ref()
            .map_or(0, |c| c.computed.load(std::sync::atomic::Ordering::Relaxed))
    }

    /// Points whose timed fields were filled as constants of a stretch without being
    /// evaluated ([`Flux::timed_constant`]), so far.
    pub fn timed_points_prefilled(&self) -> u64 {
        self.timed.as_ref().map_or(0, |c| c.prefilled)
    }

    /// Let a compiled f skip, block by block, what is constant over the block (default);
    /// `false` evaluates it in full everywhere. The results are bitwise the same.
    pub fn set_fold(&mut self, on: bool) {
        self.fold = on;
    }

    /// Number of precomputed fields in use.
    pub fn precomputed_fields(&self) -> usize {
        self.pre.len() / self.grid.len().max(1)
    }

    /// The precomputed fields at points `start .. start + len` (for evaluating the flux
    /// elsewhere, e.g. the stability estimate).
    pub fn precomputed(&self, start: usize, len: usize) -> Fields<'_> {
        Fields::new(&self.pre, self.grid.len(), start, len)
    }

    /// See [`ConvolutionEngine::set_skip_scale`].
    pub fn set_skip_scale(&mut self, scale: Option<f64>) {
        self.engine.set_skip_scale(scale);
    }

    /// See [`ConvolutionEngine::set_output_sets`]: false if the engine computes every output
    /// whatever is selected.
    pub fn set_output_sets(&mut self, sets: Vec<Vec<crate::grid::GridBox>>) -> bool {
        self.engine.set_output_sets(sets)
    }

    /// See [`ConvolutionEngine::select_output_set`]: later evaluations write `out` (and
    /// \[ρ\], ∇\[ρ\]) only at the points of set `k`.
    pub fn select_output_set(&mut self, set: Option<usize>) {
        self.engine.select_output_set(set);
        self.output_set = set.is_some();
    }

    /// Count one evaluation done in parts by [`rhs_part_into`](Self::rhs_part_into).
    pub fn count_evaluation(&mut self) {
        self.evaluations += 1;
    }

    /// Also compute \[ρ\] on every observed evaluation even if f does not read it (for error
    /// metrics, guards and snapshots): those at a step's start, not a Runge–Kutta step's inner
    /// stages ([`OdeSystem::observe`]).
    pub fn require_values(&mut self) {
        self.needs.values = true;
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    /// The stencil.
    pub fn stencil(&self) -> &Stencil {
        &self.stencil
    }
    /// Which convolutions an observed evaluation computes (an inner stage's may be fewer).
    pub fn needs(&self) -> &Needs {
        &self.needs
    }
    /// Number of right-hand-side evaluations so far.
    pub fn evaluations(&self) -> u64 {
        self.evaluations
    }
    /// Name of the convolution engine.
    pub fn engine_name(&self) -> &'static str {
        self.engine.name()
    }

    /// \[ρ\] of the state of the last observed evaluation (valid if values are needed by f
    /// or [`require_values`](Self::require_values) was called; see [`OdeSystem::observe`]).
    pub fn reconstruction(&self) -> &[f64] {
        &self.values
    }
    /// Coordinates of the grid points, axis-major (`coords[d·N + i]`).
    pub fn coordinates(&self) -> &[f64] {
        &self.coords
    }
    /// ∇\[ρ\] (axis-major) of the last evaluated state, in the components that were needed.
    pub fn gradient(&self) -> &[f64] {
        &self.grad
    }

    /// Compute \[ρ\] and ∇\[ρ\] of `rho` into the internal buffers.
    pub fn convolve(&mut self, rho: &[f64]) {
        self.engine.apply(rho, &self.needs, &mut self.values, &mut self.grad);
    }

    /// `out = −f(t, x_i, \[ρ\]_i, ∇\[ρ\]_i)` for every grid point.
    ///
    /// f is evaluated piece by piece as the engine finishes the convolutions of a piece
    /// ([`ConvolutionEngine::apply_then`]): one parallel phase per evaluation, on outputs
    /// still in cache.
    pub fn rhs_into(&mut self, t: f64, rho: &[f64], out: &mut [f64]) {
        self.evaluations += 1;
        self.rhs_part_into(t, rho, out);
    }

    /// [`rhs_into`](Self::rhs_into) at the points of the selected output set, without
    /// counting an evaluation.
    pub fn rhs_part_into(&mut self, t: f64, rho: &[f64], out: &mut [f64]) {
        self.rhs_of_input(t, Input::Stored(rho), out, None);
    }

    /// [`rhs_into`](Self::rhs_into) of a Runge–Kutta stage's state, computed where the
    /// convolution engine copies its input ([`ConvolutionEngine::reads_sources`]) instead
    /// of in a vector of its own first; with an engine that does not, `stage` receives
    /// the state. The same values either way (the same operations on every point).
    pub fn rhs_of_combination(&mut self, t: f64, c: &Combination<'_>, stage: &mut [f64], out: &mut [f64]) {
        self.rhs_of_combination_marking(t, c, stage, out, None);
    }

    /// Whether evaluations can mark the blocks of their output that are zero
    /// ([`OdeSystem::rhs_into_marked`]): when they write the whole output.
    fn marks_zero_blocks(&self) -> bool {
        !self.output_set
    }

    fn rhs_of_combination_marking(
        &mut self,
        t: f64,
        c: &Combination<'_>,
        stage: &mut [f64],
        out: &mut [f64],
        zero: Option<&mut [bool]>,
    ) {
        self.evaluations += 1;
        if self.engine.reads_sources() {
            self.rhs_of_input(t, Input::Combined(c), out, zero);
        } else {
            c.write_all(stage);
            self.rhs_of_input(t, Input::Stored(stage), out, zero);
        }
    }

    /// With `zero`: also set `zero[b]` to whether block b of [`ZERO_BLOCK`] points of `out`
    /// is all zero (±0): the blocks skipped on zero inputs are, and an evaluated block is
    /// looked at while it is in cache. Only where
    /// [`marks_zero_blocks`](Self::marks_zero_blocks).
    fn rhs_of_input(&mut self, t: f64, input: Input<'_, '_>, out: &mut [f64], zero: Option<&mut [bool]>) {
        debug_assert!(zero.is_none() || self.marks_zero_blocks());
        let marking = zero.is_some();
        if marking {
            self.nonzero.iter().for_each(|e| e.store(false, Ordering::Relaxed));
        }
        let nonzero = &self.nonzero;
        assert_eq!(out.len(), self.grid.len());
        let n = self.grid.len();
        let flux = &*self.flux;
        let coords = &self.coords;
        let pre = &self.pre;
        let skip_zero = self.skips_zero_blocks();
        let fold = self.fold;
        let needs = if self.observed { &self.needs } else { &self.inner_needs };
        let n_pre = self.precomputed_fields();
        let fill = fold.then_some((flux, &coords[..], &pre[..], n_pre));
        let timed = self.timed.as_mut().map(|c| c.view(t, fill));
        let computed = self.timed.as_ref().map(|c| &c.computed);
        let out_ptr = OutPtr(out.as_mut_ptr());
        let done = move |start: usize, vals: &[f64], grads: &[&[f64]], live: std::ops::Range<usize>| {
            let len = vals.len();
            assert!(start + len <= n);
            // SAFETY: the engine hands out disjoint pieces of 0..n, each once, and `out`
            // (length n) is borrowed mutably for the whole call.
            let chunk = unsafe { std::slice::from_raw_parts_mut(out_ptr.get().add(start), len) };
            let mut gs: [&[f64]; MAX_DIM] = [&[]; MAX_DIM];
            for b in (0..len).step_by(BLOCK) {
                let bl = BLOCK.min(len - b);
                for (g, src) in gs.iter_mut().zip(grads) {
                    *g = &src[b..b + bl];
                }
                let rho = &vals[b..b + bl];
                let grad = Fields::from_axes(&gs[..grads.len()]);
                let o = &mut chunk[b..b + bl];
                // f vanishes where all its inputs do: nothing to evaluate on such a block.
                // Outside the engine's live range they are zero without looking.
                let known_zero = b + bl <= live.start || b >= live.end;
                if skip_zero
                    && (known_zero
                        || (!needs.values || all_zero(rho))
                            && (0..grads.len()).all(|d| !needs.grad[d] || all_zero(grad.axis(d))))
                {
                    crate::scan::fill_zero(o);
                    continue;
                }
                let p = start + b;
                let x = Fields::new(coords, n, p, bl);
                let mut fields: [&[f64]; MAX_DIM] = [&[]; MAX_DIM];
                for (f, slot) in fields.iter_mut().enumerate().take(n_pre) {
                    *slot = &pre[f * n + p..][..bl];
                }
                let mut n_fields = n_pre;
                if let Some(tv) = timed {
                    // SAFETY: this block's points p .. p + bl belong to this piece only (see
                    // above), and the slot's buffers have k·n values and n stamps.
                    unsafe {
                        let stamp = &mut *tv.stamp.add(p);
                        let tag = (tv.epoch << 16) | bl as u64;
                        // Computed for this block, or inside one stretch the prefill filled.
                        // The stretch is tested first: its marks are a small array, while
                        // each block's stamp is a cache line of its own (often a miss).
                        let c = p / TimedCache::STRETCH;
                        let filled = (p + bl - 1) / TimedCache::STRETCH == c && *tv.stretch.add(c) == tv.epoch;
                        if !filled && *stamp != tag {
                            let mut outs: [&mut [f64]; MAX_DIM] = std::array::from_fn(|f| {
                                if f < tv.k {
                                    std::slice::from_raw_parts_mut(tv.data.add(f * n + p), bl)
                                } else {
                                    &mut []
                                }
                            });
                            flux.eval_timed(t, x, Fields::from_axes(&fields[..n_pre]), &mut outs[..tv.k], fold);
                            *stamp = tag;
                            if let Some(c) = computed {
                                c.fetch_add(bl as u64, std::sync::atomic::Ordering::Relaxed);
                            }
                        }
                        for f in 0..tv.k {
                            fields[n_pre + f] = std::slice::from_raw_parts(tv.data.add(f * n + p), bl);
                        }
                    }
                    n_fields += tv.k;
                }
                let block = FluxBlock {
                    t,
                    x,
                    rho,
                    grad,
                    pre: Fields::from_axes(&fields[..n_fields]),
                    fold,
                };
                flux.eval_block(&block, o);
                for v in o.iter_mut() {
                    *v = -*v;
                }
                if marking {
                    // The parts of this block in each zero-map block, from p on.
                    let mut q = p;
                    while q < p + bl {
                        let end = ((q / ZERO_BLOCK + 1) * ZERO_BLOCK).min(p + bl);
                        if !all_zero(&o[q - p..end - p]) {
                            nonzero[q / ZERO_BLOCK].store(true, Ordering::Relaxed);
                        }
                        q = end;
                    }
                }
            }
        };
        // Only an observed evaluation's convolutions are read after the call
        // (`reconstruction`, `gradient`); the others only in `done`.
        self.engine.hand_on_only(!self.observed);
        match input {
            Input::Stored(rho) => self
                .engine
                .apply_then(rho, needs, &mut self.values, &mut self.grad, &done),
            Input::Combined(c) => {
                self.engine
                    .apply_source_then(&Stage(c), needs, &mut self.values, &mut self.grad, &done)
            }
        }
        if let Some(zero) = zero {
            for (z, e) in zero.iter_mut().zip(&self.nonzero) {
                *z = !e.load(Ordering::Relaxed);
            }
        }
    }
}

/// What a right-hand side is evaluated at.
enum Input<'a, 'b> {
    /// A state in memory.
    Stored(&'a [f64]),
    /// A Runge–Kutta stage's state, computed where the engine reads it.
    Combined(&'a Combination<'b>),
}

/// A stage's state as the engines' [`Source`].
struct Stage<'a, 'b>(&'a Combination<'b>);

impl Source for Stage<'_, '_> {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn write_into(&self, at: usize, out: &mut [f64]) {
        self.0.write_into(at, out);
    }
    fn known_zero(&self, at: usize, len: usize) -> bool {
        self.0.known_zero(at, len)
    }
}

/// f(0, x_i, 0, 0) == 0 at every grid point (a check of the flux's symbolic claim, which
/// also rejects fluxes like ln(ρ)·ρ whose simplified form is 0 but whose value is NaN).
fn vanishes_on_grid(flux: &dyn Flux, coords: &[f64], n: usize) -> bool {
    use rayon::prelude::*;
    let dim = flux.dim();
    let zeros = vec![0.0; BLOCK];
    let zero_grad: Vec<f64> = vec![0.0; dim * BLOCK];
    (0..n.div_ceil(BLOCK)).into_par_iter().all(|c| {
        let (start, len) = (c * BLOCK, BLOCK.min(n - c * BLOCK));
        let block = FluxBlock {
            t: 0.0,
            x: Fields::new(coords, n, start, len),
            rho: &zeros[..len],
            grad: Fields::new(&zero_grad[..dim * len], len, 0, len),
            pre: Fields::empty(),
            fold: true,
        };
        let mut out = vec![0.0; len];
        flux.eval_block(&block, &mut out);
        out.iter().all(|&v| v == 0.0)
    })
}

/// A cache for the flux's timed fields on `n` points, if it has any.
fn timed_cache(flux: &dyn Flux, n: usize) -> Option<TimedCache> {
    let k = flux.timed_fields();
    (k > 0 && n > 0).then(|| TimedCache::new(k, n))
}

/// The flux's precomputed fields on `n` points with coordinates `coords` (axis-major).
fn precompute(flux: &dyn Flux, coords: &[f64], n: usize) -> Vec<f64> {
    use rayon::prelude::*;
    let k = flux.precomputed_fields();
    if k == 0 || n == 0 {
        return Vec::new();
    }
    let mut out = vec![0.0; k * n];
    // Per chunk of points, into a scratch laid out for the chunk, then scattered.
    const CH: usize = 4096;
    let parts: Vec<(usize, Vec<f64>)> = (0..n.div_ceil(CH))
        .into_par_iter()
        .map(|c| {
            let (start, len) = (c * CH, CH.min(n - c * CH));
            let mut buf = vec![0.0; k * len];
            flux.precompute(Fields::new(coords, n, start, len), &mut buf);
            (start, buf)
        })
        .collect();
    for (start, buf) in parts {
        let len = buf.len() / k;
        for f in 0..k {
            out[f * n + start..][..len].copy_from_slice(&buf[f * len..][..len]);
        }
    }
    out
}

impl OdeSystem for SemiDiscrete {
    fn len(&self) -> usize {
        self.grid.len()
    }
    fn observe(&mut self, observed: bool) {
        self.observed = observed;
    }
    fn rhs_into(&mut self, t: f64, y: &[f64], dydt: &mut [f64]) {
        SemiDiscrete::rhs_into(self, t, y, dydt)
    }
    fn rhs_of(&mut self, t: f64, c: &Combination<'_>, stage: &mut [f64], dydt: &mut [f64]) {
        self.rhs_of_combination(t, c, stage, dydt)
    }
    fn rhs_into_marked(&mut self, t: f64, y: &[f64], dydt: &mut [f64], zero: &mut [bool]) -> bool {
        let marking = self.marks_zero_blocks();
        self.evaluations += 1;
        self.rhs_of_input(t, Input::Stored(y), dydt, marking.then_some(zero));
        marking
    }
    fn rhs_of_marked(
        &mut self,
        t: f64,
        c: &Combination<'_>,
        stage: &mut [f64],
        dydt: &mut [f64],
        zero: &mut [bool],
    ) -> bool {
        let marking = self.marks_zero_blocks();
        self.rhs_of_combination_marking(t, c, stage, dydt, marking.then_some(zero));
        marking
    }
}
