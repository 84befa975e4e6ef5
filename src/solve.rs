//! `solve(&problem, &discretisation, &options)`: grid, stencil, semi-discrete system, time stepping
//! and error metrics in one call.
// `!(a <= b)` is deliberate: it is true for NaN, so a NaN is never taken for a small value.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::expr::SpanBounds;
use crate::grid::{Grid, GridError, MAX_DIM};
use crate::guards::{GuardAction, GuardKind, GuardState, GuardWarning, Guards};
use crate::integrate::{Integrator, OdeSystem, PiController, Tableau, Tolerance};
use crate::metrics::{ErrorReport, ErrorTracker, StepErrors};
use crate::problem::Problem;
use crate::rhs::{Engine, Fields, SemiDiscrete};
use crate::stability::{StabilityEstimator, StableStep};
use crate::stencil::Stencil;
use rayon::prelude::*;
use std::borrow::Cow;
use std::sync::Arc;
use std::time::Instant;

pub use crate::integrate::TimeStep;
pub use crate::rhs::Discretisation;

pub use crate::integrate::DEFAULT_MAX_GROWTH;

/// Options of a solve.
#[derive(Clone, Debug)]
pub struct SolveOptions {
    /// The Runge–Kutta method.
    pub tableau: Tableau,
    /// The time step.
    pub time_step: TimeStep,
    /// Worker threads (None: rayon's default, one per core).
    pub threads: Option<usize>,
    /// Track errors against the exact solution at every step (if the problem has one).
    pub track_errors: bool,
    /// With `track_errors`: compare with the exact solution at t_end only, not at every step.
    /// linf_error_final and the other final figures are the same; the maxima over time then
    /// cover t_end alone. For solves that read only the final error (`--tol`'s pilots).
    pub errors_at_end_only: bool,
    /// Stop (as a blow-up) when max|ρ_i| exceeds this factor times its initial value.
    pub max_growth: f64,
    /// Re-estimate the stable step every this many steps (CFL and adaptive modes).
    pub reestimate_every: u64,
    /// Convolution engine ([`Engine::Auto`]: the cost model's choice with
    /// [`direct_over_fft`](Self::direct_over_fft)).
    pub engine: Engine,
    /// The engine cost model's ratio: a direct multiply-add's cost over an FFT operation's
    /// ([`crate::stencil::cost::BUILT_IN`] unless the front end hands in a calibration).
    pub direct_over_fft: f64,
    /// Skip convolutions over windows where the state is zero (direct engine).
    pub skip_empty: bool,
    /// Evaluate the sub-expressions of f that depend on the coordinates alone once per
    /// grid point at start-up (bitwise the same results).
    pub hoist: bool,
    /// Fold f and the exact solution per block of points: carry each block's input ranges
    /// through the compiled program first and skip what is constant there (bitwise the
    /// same results).
    pub fold: bool,
    /// Continue from a checkpoint instead of the initial data.
    pub resume: Option<std::sync::Arc<Checkpoint>>,
    /// Distributed runs: compute only the owned points, the interior ones while the halo
    /// is being exchanged (with an engine that can restrict its outputs); false: the whole
    /// extended box after the exchange.
    pub overlap_exchange: bool,
    /// The validity guards (box edge, smoothness; [`crate::guards`]).
    pub guards: Guards,
    /// The coefficients at t = 0, instead of ρ₀ at the grid points (the grid's length, row
    /// major; one process only).
    pub initial: Option<std::sync::Arc<[f64]>>,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            tableau: Tableau::rk4(),
            time_step: TimeStep::EpsFraction(0.05),
            threads: None,
            track_errors: true,
            errors_at_end_only: false,
            max_growth: DEFAULT_MAX_GROWTH,
            reestimate_every: 10,
            engine: Engine::Direct,
            direct_over_fft: crate::stencil::cost::BUILT_IN,
            skip_empty: true,
            hoist: true,
            fold: true,
            resume: None,
            overlap_exchange: true,
            guards: Guards::default(),
            initial: None,
        }
    }
}

fn stable_note(dt: Option<f64>) -> String {
    match dt {
        Some(d) if d.is_finite() => format!("; the estimated stable step is {d:.4e}"),
        _ => String::new(),
    }
}

/// Everything the time loop needs to continue a run exactly where it stopped (floating-point
/// values as their bit patterns, so that infinities survive JSON and nothing is rounded).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Checkpoint {
    /// t (bits).
    pub t: u64,
    /// Accepted steps.
    pub steps: u64,
    /// Rejected trial steps.
    pub rejected: u64,
    /// Largest and smallest step so far (bits).
    pub dt_max: u64,
    /// Smallest step (bits).
    pub dt_min: u64,
    /// The last stable-step estimate and the smallest (bits).
    pub stable_dt: Option<u64>,
    /// Smallest estimate (bits).
    pub stable_dt_min: Option<u64>,
    /// The first estimate, encoded by [`encode_stable`].
    pub first_estimate: Option<Vec<u64>>,
    /// Blow-up reference (bits).
    pub reference: u64,
    /// Adaptive stepping: the next trial step and the controller's previous error (bits).
    pub dt_try: u64,
    /// The controller's memory (bits).
    pub controller_prev: u64,
    /// The error tracker.
    pub tracker: ErrorTracker,
    /// The guards' state (what has fired, S₀).
    #[serde(default)]
    pub guards: GuardState,
    /// Wall seconds spent before the interruption.
    pub wall_seconds: f64,
    /// Of those, the seconds spent in the validity guards' checks.
    #[serde(default)]
    pub guard_seconds: f64,
    /// Right-hand-side evaluations before the interruption.
    pub rhs_evaluations: u64,
    /// The coefficients ρ_i (written separately by the command line; empty in JSON).
    #[serde(skip)]
    pub state: Vec<f64>,
}

/// A stable-step estimate as bit patterns (for checkpoints).
pub fn encode_stable(s: &crate::stability::StableStep) -> Vec<u64> {
    let mut v = vec![
        s.dt.to_bits(),
        s.sigma_values.to_bits(),
        s.max_d_rho.to_bits(),
        s.r_imag.to_bits(),
        s.r_real.to_bits(),
        s.non_finite as u64,
        s.sigma_grad.len() as u64,
    ];
    v.extend(s.sigma_grad.iter().map(|x| x.to_bits()));
    v.extend(s.max_d_grad.iter().map(|x| x.to_bits()));
    v
}

/// The inverse of [`encode_stable`].
pub fn decode_stable(v: &[u64]) -> Option<crate::stability::StableStep> {
    let n = *v.get(6)? as usize;
    if v.len() != 7 + 2 * n {
        return None;
    }
    let f = |i: usize| f64::from_bits(v[i]);
    Some(crate::stability::StableStep {
        dt: f(0),
        sigma_values: f(1),
        max_d_rho: f(2),
        r_imag: f(3),
        r_real: f(4),
        non_finite: v[5] as usize,
        sigma_grad: (0..n).map(|i| f(7 + i)).collect(),
        max_d_grad: (0..n).map(|i| f(7 + n + i)).collect(),
    })
}

/// The state before a failed step, kept so that it can be written out.
#[derive(Clone, PartialEq)]
pub struct LastState {
    /// Its time.
    pub t: f64,
    /// Coefficients ρ_i.
    pub state: Vec<f64>,
}

impl std::fmt::Debug for LastState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "LastState {{ t: {}, state: [{} values] }}", self.t, self.state.len())
    }
}

impl SolveError {
    /// The last finite state, for failures that have one.
    pub fn last_state(&self) -> Option<&LastState> {
        match self {
            SolveError::NonFinite { last, .. } | SolveError::BlowUp { last, .. } | SolveError::Guard { last, .. } => {
                Some(last)
            }
            _ => None,
        }
    }

    /// True if the cause is the input (parameters, initial data, exact solution, grid size),
    /// false if the solve itself failed (blow-up, no stable step, threads).
    pub fn is_input_error(&self) -> bool {
        matches!(
            self,
            SolveError::Grid(_)
                | SolveError::Unsupported { .. }
                | SolveError::Parameter { .. }
                | SolveError::Dimension { .. }
                | SolveError::NonFiniteInitial { .. }
                | SolveError::NonFiniteExact { .. }
                | SolveError::NoDerivatives
        )
    }
}

/// Why a solve failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// The grid could not be built.
    #[error(transparent)]
    Grid(#[from] GridError),
    /// A feature the chosen mode of running does not offer (a distributed run's limits).
    #[error("{what}")]
    Unsupported {
        /// What is not available, and what to do instead.
        what: String,
    },
    /// Parameters of the scheme are unusable.
    #[error("{what} = {value} must be positive and finite")]
    Parameter {
        /// Which parameter.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// The reproducing correction of the stencil is not possible at this (h, ε).
    #[error(transparent)]
    Reproduce(#[from] crate::stencil::ReproduceError),
    /// Dimensions of problem and kernel disagree.
    #[error("problem has dimension {problem} but the kernel has dimension {kernel}")]
    Dimension {
        /// Problem's.
        problem: usize,
        /// Kernel's.
        kernel: usize,
    },
    /// The initial data is not finite somewhere.
    #[error("initial data is {value} at x = {x:?}")]
    NonFiniteInitial {
        /// The point.
        x: Vec<f64>,
        /// The value.
        value: f64,
    },
    /// The exact solution evaluated to NaN or ±∞ (a domain error in its expression).
    #[error("the exact solution is {value} at t = {t}, x = {x:?}")]
    NonFiniteExact {
        /// Time.
        t: f64,
        /// The point.
        x: Vec<f64>,
        /// The value.
        value: f64,
    },
    /// The solution became non-finite.
    #[error("the solution became {value} at t = {t:.6}, x = {x:?} (step {step}, dt = {dt:.4e}){}", stable_note(*stable_dt))]
    NonFinite {
        /// Time reached.
        t: f64,
        /// Worst point.
        x: Vec<f64>,
        /// The value.
        value: f64,
        /// Step number.
        step: u64,
        /// Time step.
        dt: f64,
        /// The last stable-step estimate, if one was made.
        stable_dt: Option<f64>,
        /// The last finite state.
        last: Box<LastState>,
    },
    /// The solution grew beyond the blow-up threshold.
    #[error(
        "the solution blew up: max|ρ| = {value:.4e} at t = {t:.6}, x = {x:?} (step {step}, dt = {dt:.4e}) exceeds \
         {factor} × its reference value {reference:.4e}{}; reduce dt or cfl",
        stable_note(*stable_dt)
    )]
    BlowUp {
        /// Time reached.
        t: f64,
        /// Worst point.
        x: Vec<f64>,
        /// max|ρ_i| there.
        value: f64,
        /// The reference max|ρ_i| (initial).
        reference: f64,
        /// The threshold factor.
        factor: f64,
        /// Step number.
        step: u64,
        /// Time step.
        dt: f64,
        /// The last stable-step estimate, if one was made.
        stable_dt: Option<f64>,
        /// The last finite state (the step before).
        last: Box<LastState>,
    },
    /// A guard set to stop fired.
    #[error("{warning} (the guard is set to stop: [checks] {} = \"stop\" or --strict)", match warning.kind { GuardKind::Edge => "edge", GuardKind::Smoothness | GuardKind::Initial | GuardKind::Kink => "smoothness" })]
    Guard {
        /// What fired.
        warning: GuardWarning,
        /// The state when it fired.
        last: Box<LastState>,
    },
    /// The observer asked to stop (e.g. on SIGINT); the checkpoint continues the run.
    #[error("interrupted at t = {t} after step {step}")]
    Interrupted {
        /// Time reached.
        t: f64,
        /// Steps taken.
        step: u64,
        /// Everything needed to resume.
        checkpoint: Box<Checkpoint>,
    },
    /// Adaptive stepping could not meet the tolerances.
    #[error("adaptive stepping failed at t = {t}: the step fell to {dt:e} after {rejected} rejections in a row")]
    StepTooSmall {
        /// Time reached.
        t: f64,
        /// The step.
        dt: f64,
        /// Consecutive rejections.
        rejected: u64,
    },
    /// A CFL-based step was requested but the problem carries no derivatives of f.
    #[error("a time step from the stability estimate needs ∂f/∂ρ and ∂f/∂(∇ρ); this problem does not provide them (give a fixed dt)")]
    NoDerivatives,
    /// The method has no stable step for this problem.
    #[error("{scheme} has no stable time step here: {reason}")]
    NoStableStep {
        /// The method.
        scheme: &'static str,
        /// Why.
        reason: String,
    },
    /// The thread pool could not be built.
    #[error("could not start {threads} worker threads: {message}")]
    Threads {
        /// Requested threads.
        threads: usize,
        /// The reason.
        message: String,
    },
}

/// The outcome of a solve.
#[derive(Clone, Debug)]
pub struct Solution {
    /// Number of grid points.
    pub points: usize,
    /// Points per axis.
    pub shape: Vec<usize>,
    /// Stencil half-width m and number of taps.
    pub half_width: usize,
    /// Taps (offsets with non-zero weight).
    pub taps: usize,
    /// The moment correction of a reproducing stencil ([`crate::stencil::reproduce`]).
    pub correction: Option<crate::stencil::Correction>,
    /// S₀ = max_i |ρ₀(x_i) − \[ρ₀\]_i| / max|ρ₀|: how well the kernel reconstructs the initial
    /// data (the guards' reference level and the initial check's figure; None when no guard
    /// looked, as in a distributed run's other ranks or a run with the guards off).
    pub initial_reconstruction: Option<f64>,
    /// Time steps taken (accepted).
    pub steps: u64,
    /// Rejected trial steps (adaptive stepping).
    pub rejected_steps: u64,
    /// The largest time step taken.
    pub dt: f64,
    /// The smallest time step taken (the last step may be shortened to land on T).
    pub dt_min: f64,
    /// Right-hand-side evaluations.
    pub rhs_evaluations: u64,
    /// Final time reached.
    pub t_end: f64,
    /// Wall-clock seconds of the time loop (set-up excluded).
    pub wall_seconds: f64,
    /// Of those, the seconds spent in the validity guards' checks (their cost, measured).
    pub guard_seconds: f64,
    /// Final coefficients ρ_i(T).
    pub state: Vec<f64>,
    /// Errors, when the problem has an exact solution and tracking was on.
    pub errors: Option<ErrorReport>,
    /// The first stable-step estimate, when the step was chosen from it.
    pub stable: Option<crate::stability::StableStep>,
    /// The smallest stable step estimated during the run.
    pub stable_dt_min: Option<f64>,
    /// Name of the convolution engine.
    pub engine: &'static str,
    /// Worker threads used.
    pub threads: usize,
    /// What the guards reported (empty when nothing fired).
    pub warnings: Vec<GuardWarning>,
}

/// Hooks called by the solver as the run advances (progress, snapshots); every method has
/// a no-op default. The solver never prints or writes files itself.
pub trait Observer: Send {
    /// After every accepted step: time, step number, dt and the step's reconstruction error
    /// (max over grid points of |ρ − \[ρ\]|) when the problem has an exact solution.
    fn step(&mut self, _t: f64, _step: u64, _dt: f64, _linf_error: Option<f64>) {}
    /// Whether a snapshot is wanted at time `t` (`last`: the final step; t = 0 is asked too).
    fn wants_snapshot(&self, _t: f64, _last: bool) -> bool {
        false
    }
    /// A snapshot: coefficients ρ_i, reconstruction \[ρ\]_i and, if known, the exact solution.
    fn snapshot(&mut self, _t: f64, _step: u64, _state: &[f64], _recon: &[f64], _exact: Option<&[f64]>) {}
    /// True if snapshots will be asked for (the reconstruction is then always computed).
    fn needs_reconstruction(&self) -> bool {
        false
    }
    /// Checked after every step: true stops the run with [`SolveError::Interrupted`].
    fn should_stop(&self) -> bool {
        false
    }
    /// A guard fired (once per guard and run; also when it is set to stop, just before the
    /// solve returns [`SolveError::Guard`]).
    fn warning(&mut self, _warning: &GuardWarning) {}
}

/// The first stable-step estimate, the current one and the smallest so far: from the
/// checkpoint when resuming, else from `estimate` at t = 0.
fn stability_start(
    resume: Option<&Checkpoint>,
    estimate: impl FnOnce() -> Option<crate::stability::StableStep>,
) -> (Option<crate::stability::StableStep>, Option<f64>, Option<f64>) {
    match resume {
        Some(c) => (
            c.first_estimate.as_deref().and_then(decode_stable),
            c.stable_dt.map(f64::from_bits),
            c.stable_dt_min.map(f64::from_bits),
        ),
        None => {
            let first = estimate();
            let dt = first.as_ref().map(|e| e.dt);
            (first, dt, dt)
        }
    }
}

/// An observer that does nothing.
pub struct NoObserver;
impl Observer for NoObserver {}

/// The semi-discrete system a process integrates: [`SemiDiscrete`] itself, or (MPI) the
/// same on an extended box with a halo exchange before each evaluation.
pub trait LocalSystem: OdeSystem {
    /// The semi-discrete system inside (for the reconstruction, the stencil, the counts).
    fn semi(&self) -> &SemiDiscrete;
}

impl LocalSystem for SemiDiscrete {
    fn semi(&self) -> &SemiDiscrete {
        self
    }
}

/// How the processes of a solve cooperate: which of its local points a process owns, how
/// it builds the system it integrates, and the reductions over the owned points of every
/// process. The one time loop ([`solve_on`]) is written against this trait; [`Single`] is
/// one process owning the whole grid, and the MPI implementation is
/// `distributed::Decomposed`.
///
/// Indices handed out by the reductions are global flat indices of the whole grid.
pub trait Comm {
    /// The system this process integrates.
    type System<'c>: LocalSystem
    where
        Self: 'c;
    /// The grid this process holds (the whole grid, or its box with halos) inside `global`.
    fn local_grid(&self, global: &Grid, half_width: usize) -> Result<Grid, SolveError>;
    /// Wrap the semi-discrete system on the local grid.
    fn system<'c>(&'c self, semi: SemiDiscrete, options: &SolveOptions) -> Self::System<'c>;
    /// Refuse what this way of running cannot do (e.g. adaptive stepping under MPI).
    fn check(&self, options: &SolveOptions) -> Result<(), SolveError>;
    /// Points this process owns.
    fn owned_len(&self, local: &Grid) -> usize;
    /// Which local points this process owns (None: all of them).
    fn owned_points(&self) -> Option<&[bool]> {
        None
    }
    /// The owned values of a local array (in the owned points' order).
    fn owned<'a>(&self, local: &'a [f64]) -> Cow<'a, [f64]>;
    /// A local array holding `owned` at the owned points (zeros elsewhere).
    fn scatter(&self, owned: &[f64], local_len: usize) -> Vec<f64>;
    /// The first owned non-finite value over all processes: (global index, value).
    fn first_non_finite(&self, y: &[f64]) -> Option<(usize, f64)>;
    /// max |y_i| over all owned points with its global index, and the first non-finite
    /// owned value (global index, value).
    fn max_abs(&self, y: &[f64]) -> (f64, usize, Option<(usize, f64)>);
    /// [`max_abs`](Self::max_abs), given the local state's [`crate::scan::MaxAbs`] if the
    /// integrator found it while writing the state. A single process's owned points are the
    /// whole state, so it answers from `known` without another pass; the default (for
    /// processes that own part of their state) ignores it.
    fn max_abs_known(&self, y: &[f64], known: Option<crate::scan::MaxAbs>) -> (f64, usize, Option<(usize, f64)>) {
        let _ = known;
        self.max_abs(y)
    }
    /// Errors at time `t` over all owned points; `exact_buf` (local) receives the exact
    /// solution. The index in the result is global. Without `sums` the sums of squares are
    /// not computed ([`StepErrors::maxima_of`]): only the last step's are reported.
    fn step_errors(
        &self,
        t: f64,
        exact: &(dyn Fn(usize, &mut [f64]) + Sync),
        exact_buf: &mut [f64],
        recon: &[f64],
        y: &[f64],
        sums: bool,
    ) -> StepErrors;
    /// The value to report when [`step_errors`](Self::step_errors) is not finite because the
    /// exact solution is not (None: it is finite, so the state is at fault).
    fn non_finite_exact(&self, errors: &StepErrors, exact_buf: &[f64]) -> Option<f64>;
    /// The stable step over all owned points.
    fn estimate(&self, e: &StabilityEstimator, semi: &SemiDiscrete, t: f64) -> StableStep;
    /// True on every process if `flag` is on any.
    fn any(&self, flag: bool) -> bool;
    /// max of `value(i)` over the owned points i < `local_len` of the local grid (those with
    /// `mask[i]` if given), over all processes, with the global index where it is attained.
    fn max_where(&self, local_len: usize, value: &(dyn Fn(usize) -> f64 + Sync), mask: Option<&[bool]>)
        -> (f64, usize);
    /// The copy of the state before a failed step kept for the failure report (a
    /// distributed run keeps none: each rank holds only its box).
    fn last_state(&self, previous: &[f64]) -> Vec<f64>;
}

/// One process owning the whole grid.
pub struct Single;

impl Comm for Single {
    type System<'c> = SemiDiscrete;
    fn local_grid(&self, global: &Grid, _half_width: usize) -> Result<Grid, SolveError> {
        Ok(global.clone())
    }
    fn system(&self, semi: SemiDiscrete, _options: &SolveOptions) -> SemiDiscrete {
        semi
    }
    fn check(&self, _options: &SolveOptions) -> Result<(), SolveError> {
        Ok(())
    }
    fn owned_len(&self, local: &Grid) -> usize {
        local.len()
    }
    fn owned<'a>(&self, local: &'a [f64]) -> Cow<'a, [f64]> {
        Cow::Borrowed(local)
    }
    fn scatter(&self, owned: &[f64], _local_len: usize) -> Vec<f64> {
        owned.to_vec()
    }
    fn first_non_finite(&self, y: &[f64]) -> Option<(usize, f64)> {
        y.iter().position(|v| !v.is_finite()).map(|i| (i, y[i]))
    }
    fn max_abs(&self, y: &[f64]) -> (f64, usize, Option<(usize, f64)>) {
        self.max_abs_known(y, None)
    }
    fn max_abs_known(&self, y: &[f64], known: Option<crate::scan::MaxAbs>) -> (f64, usize, Option<(usize, f64)>) {
        let (norm, worst, bad) = known.unwrap_or_else(|| max_abs(y));
        (norm, worst, bad.map(|i| (i, y[i])))
    }
    fn step_errors(
        &self,
        t: f64,
        exact: &(dyn Fn(usize, &mut [f64]) + Sync),
        exact_buf: &mut [f64],
        recon: &[f64],
        y: &[f64],
        sums: bool,
    ) -> StepErrors {
        let of = if sums { StepErrors::of } else { StepErrors::maxima_of };
        // Chunks in parallel, merged in chunk order: rayon's reduce would combine them in a
        // tree shaped by work stealing, and the sums of squares (not associative in floating
        // point) would then change in the last bits from run to run.
        let parts: Vec<StepErrors> = exact_buf
            .par_chunks_mut(POINTS_PER_TASK)
            .enumerate()
            .map(|(c, chunk)| {
                let off = c * POINTS_PER_TASK;
                exact(off, chunk);
                of(
                    t,
                    off,
                    chunk,
                    &recon[off..off + chunk.len()],
                    &y[off..off + chunk.len()],
                )
            })
            .collect();
        parts.into_iter().fold(
            StepErrors {
                t,
                ..Default::default()
            },
            StepErrors::merge,
        )
    }
    fn non_finite_exact(&self, errors: &StepErrors, exact_buf: &[f64]) -> Option<f64> {
        // A NaN error wins every comparison, so its index points at the culprit.
        let v = exact_buf[errors.linf_recon_index];
        (!v.is_finite()).then_some(v)
    }
    fn estimate(&self, e: &StabilityEstimator, semi: &SemiDiscrete, t: f64) -> StableStep {
        e.estimate(semi, t)
    }
    fn any(&self, flag: bool) -> bool {
        flag
    }
    fn max_where(
        &self,
        local_len: usize,
        value: &(dyn Fn(usize) -> f64 + Sync),
        mask: Option<&[bool]>,
    ) -> (f64, usize) {
        max_where(local_len, value, mask)
    }
    fn last_state(&self, previous: &[f64]) -> Vec<f64> {
        previous.to_vec()
    }
}

/// max of `value(i)` for i < n (with `mask[i]` if given) and the first index attaining it;
/// chunks in parallel, merged in order.
pub(crate) fn max_where(n: usize, value: &(dyn Fn(usize) -> f64 + Sync), mask: Option<&[bool]>) -> (f64, usize) {
    const CH: usize = 16384;
    let parts: Vec<(f64, usize)> = (0..n.div_ceil(CH))
        .into_par_iter()
        .map(|c| {
            let mut best = (f64::NEG_INFINITY, 0);
            for i in c * CH..(c * CH + CH).min(n) {
                if mask.is_none_or(|m| m[i]) {
                    let v = value(i);
                    if v > best.0 {
                        best = (v, i);
                    }
                }
            }
            best
        })
        .collect();
    parts
        .into_iter()
        .fold((f64::NEG_INFINITY, 0), |a, b| if b.0 > a.0 { b } else { a })
}

/// Points per parallel task when the initial data and the exact solution are evaluated
/// (a multiple of the flux block, so blocks are the same whichever way the work is split).
const POINTS_PER_TASK: usize = 2048;

/// Solve `problem` with `disc` and `options`.
pub fn solve(problem: &Problem, disc: &Discretisation, options: &SolveOptions) -> Result<Solution, SolveError> {
    solve_observed(problem, disc, options, &mut NoObserver)
}

/// [`solve`] with an [`Observer`] for progress and snapshots.
pub fn solve_observed(
    problem: &Problem,
    disc: &Discretisation,
    options: &SolveOptions,
    observer: &mut dyn Observer,
) -> Result<Solution, SolveError> {
    with_threads(options.threads, || {
        solve_on(&Single, problem, disc, options, observer, |_, _| ())
    })
    .map(|(s, ())| s)
}

/// Run `f` on a pool of `threads` workers (None: as many as rayon's global pool has). The
/// time loop itself runs on a worker: each of its parallel phases then starts and ends on
/// the pool, and the calling thread does not sleep and wake for every one of them (the
/// wake-ups took a third of the time of a 16 385-point 1-D run).
fn with_threads<T>(threads: Option<usize>, f: impl FnOnce() -> Result<T, SolveError> + Send) -> Result<T, SolveError>
where
    T: Send,
{
    // Already on a worker (a sweep's pool, an MPI rank's global pool): stay there.
    let threads = match threads {
        None if rayon::current_thread_index().is_some() => return f(),
        None => rayon::current_num_threads(),
        Some(t) => t,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| SolveError::Threads {
            threads,
            message: e.to_string(),
        })?;
    pool.install(f)
}

/// `f(0)`, …, `f(n − 1)`, side by side on `jobs` plain threads that take the indices in
/// turn, in order; the results in the indices' order. For solves too small to use several
/// threads well, each on a pool of one thread (`threads: Some(1)` in its options). Plain
/// threads, not a rayon pool of `jobs` workers: a worker waiting for another pool runs
/// further jobs of its own meanwhile, so every job would start at once.
pub fn side_by_side<R: Send>(jobs: usize, n: usize, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
    if jobs <= 1 || n <= 1 {
        return (0..n).map(f).collect();
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut out: Vec<(usize, R)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs.min(n))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if k >= n {
                            break mine;
                        }
                        mine.push((k, f(k)));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().expect("a side-by-side thread panicked"))
            .collect()
    });
    out.sort_by_key(|&(k, _)| k);
    out.into_iter().map(|(_, r)| r).collect()
}

/// `value` if positive and finite, else [`SolveError::Parameter`] naming `what`.
pub(crate) fn positive(what: &'static str, value: f64) -> Result<f64, SolveError> {
    if value > 0.0 && value.is_finite() {
        Ok(value)
    } else {
        Err(SolveError::Parameter { what, value })
    }
}

/// The one time loop, for any [`Comm`]: set-up, steps (fixed, CFL or adaptive), the
/// blow-up and non-finite guards, errors, snapshots, stable-step re-estimates, stopping with
/// a checkpoint. Every process of a distributed run calls it with the same arguments; the
/// figures of the [`Solution`] are global, its `state` is this process's owned part.
/// `finish` is handed the system and the exact solution (local, empty unless errors were
/// tracked) at t_end, for what a front end wants of them beyond the solution.
///
/// MPI is called from the calling thread only (inside the [`Comm`]); rayon's workers only
/// compute.
pub fn solve_on<C: Comm, R>(
    comm: &C,
    problem: &Problem,
    disc: &Discretisation,
    options: &SolveOptions,
    observer: &mut dyn Observer,
    finish: impl FnOnce(&C::System<'_>, &[f64]) -> R,
) -> Result<(Solution, R), SolveError> {
    comm.check(options)?;
    if problem.dim != disc.kernel.dim() {
        return Err(SolveError::Dimension {
            problem: problem.dim,
            kernel: disc.kernel.dim(),
        });
    }
    let h = positive("h", disc.h)?;
    let eps = positive("eps", disc.eps)?;
    let t_end = positive("t_end", problem.t_end)?;
    let cfl = match options.time_step {
        TimeStep::Cfl(c) | TimeStep::Adaptive { cfl: c, .. } => Some(positive("cfl", c)?),
        _ => None,
    };
    if cfl.is_some() && problem.derivatives.is_none() {
        return Err(SolveError::NoDerivatives);
    }
    let tolerance = match options.time_step {
        TimeStep::Adaptive { rtol, atol, .. } => Some(Tolerance { rtol, atol }),
        _ => None,
    };
    if let Some(tol) = tolerance {
        if options.tableau.b_hat.is_none() {
            return Err(SolveError::NoStableStep {
                scheme: options.tableau.name,
                reason: "adaptive stepping needs an embedded pair such as bs32".into(),
            });
        }
        positive("rtol", tol.rtol)?;
        positive("atol", tol.atol)?;
    }
    positive("max_growth", options.max_growth)?;
    let grid = problem.grid(h)?;
    let n = grid.len();
    let dim = grid.dim();
    let point = |i: usize| {
        let mut x = [0.0; MAX_DIM];
        grid.point(i, &mut x);
        x[..dim].to_vec()
    };
    let stencil = Stencil::build(&disc.kernel, h, eps, disc.reproduce)?;
    let local = comm.local_grid(&grid, stencil.half_width())?;
    let ne = local.len();

    // Initial coefficients ρ_i(0) = ρ₀(x_i), evaluated over blocks of points.
    let coords = local.coordinates_axis_major();
    let mut y0 = vec![0.0; ne];
    match &options.initial {
        Some(given) => {
            if given.len() != ne || comm.owned_len(&local) != ne {
                return Err(SolveError::Unsupported {
                    what: format!(
                        "initial coefficients: {} values given for a grid of {n} points (and a distributed run \
                         takes none)",
                        given.len()
                    ),
                });
            }
            y0.copy_from_slice(given);
        }
        None => y0.par_chunks_mut(POINTS_PER_TASK).enumerate().for_each(|(c, chunk)| {
            let x = Fields::new(&coords, ne, c * POINTS_PER_TASK, chunk.len());
            problem.initial.eval_block_with(0.0, x, chunk, options.fold);
        }),
    }
    if let Some((i, value)) = comm.first_non_finite(&y0) {
        return Err(SolveError::NonFiniteInitial { x: point(i), value });
    }

    let track = options.track_errors && problem.exact.is_some();
    // The engine is chosen for the global grid, so every process of a distributed run uses
    // the one a single process would.
    let engine = options
        .engine
        .resolve(&grid, &stencil, &problem.flux.needs(), options.direct_over_fft);
    let mut semi = SemiDiscrete::with_stencil(local.clone(), stencil, problem.flux.clone(), engine);
    semi.set_skip_empty(options.skip_empty);
    semi.set_hoist(options.hoist);
    semi.set_fold(options.fold);
    let guards = options.guards;
    let local_half_width = semi.stencil().half_width();
    let edge_band = (guards.edge != GuardAction::Off)
        .then(|| crate::guards::edge_band(&grid, &local, semi.stencil().half_width()))
        .flatten();
    // One process scans the band's points alone (a distributed rank masks its owned ones).
    let band_points: Option<Vec<usize>> = edge_band
        .as_ref()
        .filter(|_| comm.owned_points().is_none())
        .map(|b| (0..b.len()).filter(|&i| b[i]).collect());
    let smoothness_on = guards.smoothness != GuardAction::Off;
    // The kernel's smallest scale's support in grid spacings (for the initial check's message).
    let finest_support = disc.kernel.smallest_support() * eps / h;
    // The guards read [ρ]: computed on every evaluation when one is on (an extra convolution
    // only for an f that does not read ρ, run without an exact solution and snapshots).
    if track || observer.needs_reconstruction() || edge_band.is_some() || smoothness_on {
        semi.require_values();
    }
    let sys_needs_grad = semi.needs().grad.clone();
    let mut exact_buf = vec![0.0; if track { ne } else { 0 }];
    let resume = options.resume.as_deref();
    if let Some(c) = resume {
        if c.state.len() != comm.owned_len(&local) {
            return Err(SolveError::Parameter {
                what: "checkpoint state length (points owned by this process)",
                value: c.state.len() as f64,
            });
        }
    }
    let mut tracker = resume.map_or_else(ErrorTracker::new, |c| c.tracker.clone());
    let mut guard_state = resume.map_or_else(GuardState::default, |c| c.guards.clone());
    let mut integ = match resume {
        // A halo is overwritten by the exchange before every evaluation, so only the owned
        // values matter.
        Some(c) => Integrator::new(options.tableau.clone(), f64::from_bits(c.t), comm.scatter(&c.state, ne)),
        None => Integrator::new(options.tableau.clone(), 0.0, y0),
    };

    let start = Instant::now();
    let mut sys = comm.system(semi, options);
    integ.prime(&mut sys);
    // The estimate is made whenever f's derivatives are known: it sets the step in the CFL
    // and adaptive modes and is reported (and quoted in a blow-up message) for a fixed dt.
    let estimator = problem
        .derivatives
        .as_ref()
        .map(|d| StabilityEstimator::new(sys.semi(), &options.tableau, d.clone(), problem.flux.clone()));
    let (first_estimate, mut stable_dt, mut stable_dt_min) =
        stability_start(resume, || estimator.as_ref().map(|e| comm.estimate(e, sys.semi(), 0.0)));
    // Where ∂f/∂ρ and ∂f/∂(∇ρ) depend on x alone (and were finite everywhere at t = 0), every
    // re-estimate would return the first one: none is made.
    let frozen = problem
        .derivatives
        .as_ref()
        .zip(first_estimate.as_ref())
        .is_some_and(|(d, s)| crate::stability::frozen(&**d, s));
    // The step the stability estimate allows (c·ε when f does not depend on ρ at all).
    let stable_cap = |sd: Option<f64>| -> Result<f64, SolveError> {
        let (Some(c), Some(d)) = (cfl, sd) else {
            return Ok(f64::INFINITY);
        };
        let dt = if d.is_infinite() { c * eps } else { c * d };
        if dt > 0.0 && dt.is_finite() {
            Ok(dt)
        } else {
            Err(SolveError::NoStableStep {
                scheme: options.tableau.name,
                reason: format!(
                    "its stability region contains no part of the imaginary axis, and f transports \
                     (max |∂f/∂∇ρ| = {:?}); use rk4, ssprk3 or bs32, or give a fixed dt",
                    first_estimate
                        .as_ref()
                        .map(|e| e.max_d_grad.clone())
                        .unwrap_or_default()
                ),
            })
        }
    };
    let fixed = match options.time_step {
        TimeStep::Fixed(dt) => Some(positive("dt", dt)?),
        TimeStep::EpsFraction(c) => Some(positive("dt/eps", c)? * eps),
        _ => None,
    };
    let mut cap = stable_cap(stable_dt)?;
    // The exact solution is evaluated on the same pieces at every step: their coordinate
    // ranges (for the analysis of spans where it is constant) are kept, per piece.
    let exact_bounds: std::sync::Mutex<std::collections::HashMap<(usize, usize), Arc<SpanBounds>>> = Default::default();
    let exact_at = |t: f64, off: usize, out: &mut [f64]| {
        let exact = problem.exact.as_ref().expect("tracking implies an exact solution");
        let x = Fields::new(&coords, ne, off, out.len());
        if !options.fold {
            // The ranges serve only the folding's analysis.
            return exact.eval_block_with(t, x, out, false);
        }
        let key = (off, out.len());
        let known = exact_bounds
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&key)
            .cloned();
        // A piece's ranges are computed once, outside the lock (pieces run in parallel).
        let bounds = known.unwrap_or_else(|| {
            let b = Arc::new(SpanBounds::of(x, Fields::empty()));
            exact_bounds
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(key, b.clone());
            b
        });
        exact.eval_block_within(t, x, &bounds, out, true);
    };
    if resume.is_none() && observer.wants_snapshot(0.0, false) {
        let exact0 = problem.exact.as_ref().map(|_| {
            let mut e = vec![0.0; ne];
            exact_at(0.0, 0, &mut e);
            comm.owned(&e).into_owned()
        });
        let y = integ.state();
        observer.snapshot(
            0.0,
            0,
            &comm.owned(y),
            &comm.owned(sys.semi().reconstruction()),
            exact0.as_deref(),
        );
    }

    // Blow-up reference: max|ρ_i(0)|, or after the first step for zero initial data.
    let mut reference = comm.max_abs(integ.state()).0;
    // The guards' checks: the smoothness indicator S = max|ρ_i − [ρ]_i| / max|ρ| and the
    // largest |ρ|, |[ρ]| in the edge band, against max|ρ|. Fires each guard at most once.
    // The gradient components the kink indicator differentiates: those f reads (the others
    // are not computed).
    // None unless f's derivatives are known and f is not affine in ∇ρ (an affine f has no
    // Riccati term: kinks are not created through the gradient).
    let curved = problem.derivatives.as_ref().is_some_and(|d| !d.affine_in_gradient());
    let kink_components: Vec<usize> = (0..sys_needs_grad.len())
        .filter(|&c| sys_needs_grad[c] && curved)
        .collect();
    let check_guards = |t: f64,
                        y: &[f64],
                        recon: &[f64],
                        grad: &[f64],
                        norm: f64,
                        state: &mut GuardState,
                        kink_due: bool,
                        observer: &mut dyn Observer|
     -> Result<(), SolveError> {
        let mut fired = Vec::new();
        let mut initial: Option<(bool, GuardWarning)> = None;
        // The kink indicator: the growth of the reconstruction's Hessian since t = 0.
        if kink_due && smoothness_on && !kink_components.is_empty() && !state.fired(GuardKind::Kink) {
            let usable = comm.owned_points();
            // One process: by lines over the whole grid; a rank of a distributed run: point by
            // point over the points it owns (the same values).
            let steepest = || match usable {
                None => crate::guards::max_steepness(&local, grad, &kink_components),
                Some(_) => comm.max_where(
                    ne,
                    &|i: usize| crate::guards::steepness_at(&local, grad, &kink_components, usable, i),
                    None,
                ),
            };
            if state.kink0.is_none() {
                let (a0, _) = steepest();
                let (g0, _) = comm.max_where(
                    ne,
                    &|i| {
                        kink_components
                            .iter()
                            .map(|&c| grad[c * ne + i].abs())
                            .fold(0.0, f64::max)
                    },
                    None,
                );
                state.kink0 = Some(crate::guards::kink_reference(a0, g0, eps).to_bits());
            } else if let Some(reference) = state.kink_reference().filter(|&r| r > 0.0) {
                let (a, at) = steepest();
                if a > crate::guards::KINK_GROWTH * reference {
                    let x = point(at);
                    fired.push((
                        guards.smoothness,
                        GuardWarning {
                            kind: GuardKind::Kink,
                            t,
                            message: crate::guards::kink_message(t, &x, a, reference),
                            x,
                        },
                    ));
                }
            }
        }
        // S (needed at t = 0 for S₀, which scales both thresholds, and later while the
        // smoothness guard is armed).
        let smooth_armed = smoothness_on && !state.fired(GuardKind::Smoothness);
        let s = (state.s0.is_none() || smooth_armed).then(|| {
            let (s, at) = match comm.owned_points() {
                None => crate::guards::max_abs_difference(&y[..ne], &recon[..ne]),
                Some(_) => comm.max_where(ne, &|i| (y[i] - recon[i]).abs(), None),
            };
            (if norm > 0.0 { s / norm } else { 0.0 }, at)
        });
        if state.s0.is_none() {
            state.s0 = s.map(|(s, _)| s.to_bits());
            // The initial check: S₀ is the reconstruction error of the initial data.
            if let (true, Some((s0, at))) = (smoothness_on, s) {
                if s0 > crate::guards::INITIAL_LIMIT {
                    let x = point(at);
                    let near_edge = crate::guards::near_zero_edge(&grid, &x, local_half_width);
                    let message = crate::guards::initial_message(&x, s0, near_edge.as_deref(), finest_support);
                    initial = Some((
                        near_edge.is_some(),
                        GuardWarning {
                            kind: GuardKind::Initial,
                            t,
                            x,
                            message,
                        },
                    ));
                }
            }
        }
        // Before the first step the edge is judged by the absolute threshold alone: S₀ would
        // scale it, and data that does not vanish at the edge inflates S₀ itself.
        let at_start = t == 0.0;
        if let Some(band) = &edge_band {
            if !state.fired(GuardKind::Edge) && norm > 0.0 {
                let (e, at) = match &band_points {
                    Some(points) => crate::guards::max_abs_at(y, recon, points),
                    None => comm.max_where(ne, &|i| y[i].abs().max(recon[i].abs()), Some(band)),
                };
                let threshold = if at_start {
                    crate::guards::EDGE_THRESHOLD
                } else {
                    state.edge_threshold()
                };
                if e > threshold * norm {
                    let x = point(at);
                    let edge = crate::guards::edge_name(&grid, &x, local_half_width);
                    let message = if at_start {
                        crate::guards::edge_start_message(&x, &edge, e / norm, threshold)
                    } else {
                        crate::guards::edge_message(t, &x, &edge, e / norm, threshold)
                    };
                    fired.push((
                        guards.edge,
                        GuardWarning {
                            kind: GuardKind::Edge,
                            t,
                            x,
                            message,
                        },
                    ));
                }
            }
        }
        if let (true, Some((s, at))) = (smooth_armed && t > 0.0, s) {
            let threshold = state.smoothness_threshold();
            if s > threshold {
                let x = point(at);
                let s0 = state.s0_value();
                let message = crate::guards::smoothness_message(t, &x, s, s0, threshold);
                fired.push((
                    guards.smoothness,
                    GuardWarning {
                        kind: GuardKind::Smoothness,
                        t,
                        x,
                        message,
                    },
                ));
            }
        }
        // The initial check's warning, unless the edge one already says why (its point is
        // at a zero edge and the edge guard fired).
        if let Some((at_edge, w)) = initial {
            if !(at_edge
                && fired
                    .iter()
                    .any(|(_, f): &(GuardAction, GuardWarning)| f.kind == GuardKind::Edge))
            {
                fired.insert(0, (guards.smoothness, w));
            }
        }
        for (action, w) in fired {
            observer.warning(&w);
            state.warnings.push(w.clone());
            if action == GuardAction::Stop {
                return Err(SolveError::Guard {
                    warning: w,
                    last: Box::new(LastState {
                        t,
                        state: comm.last_state(y),
                    }),
                });
            }
        }
        Ok(())
    };
    // The guards' checks' own time (the one at t = 0 included): their cost, measured.
    let mut guard_seconds = 0.0;
    if resume.is_none() {
        // S₀, and the edge of the initial data (after priming, [ρ] is that of ρ(0)).
        let t0 = std::time::Instant::now();
        check_guards(
            0.0,
            integ.state(),
            sys.semi().reconstruction(),
            sys.semi().gradient(),
            reference,
            &mut guard_state,
            true,
            observer,
        )?;
        guard_seconds += t0.elapsed().as_secs_f64();
    }
    let mut controller = PiController::new(options.tableau.order_embedded);
    let mut dt_try = cap.min(t_end);
    let (mut steps, mut rejected, mut in_a_row) = (0u64, 0u64, 0u64);
    let (mut dt_max, mut dt_min) = (0.0f64, f64::INFINITY);
    // The guards' cadence: every `guards.every` steps, and at least
    // [`crate::guards::MIN_CHECKS`] times in a run of the expected length (every step in a
    // run of 50 steps or fewer), so that a short run cannot carry a solution out of its box
    // between two checks. A check is two reductions over [ρ] and ρ, which every step has.
    let first_dt = if tolerance.is_some() {
        dt_try.min(cap)
    } else {
        fixed.unwrap_or(cap)
    };
    let expected_steps = ((t_end / first_dt) - 1e-9).ceil().clamp(1.0, 1e18) as u64;
    let check_every = guards
        .every
        .max(1)
        .min((expected_steps / crate::guards::MIN_CHECKS).max(1));
    // The kink indicator, the dearest check (a Hessian of the gradient), at a multiple of that
    // cadence: at least every `guards.every` steps and KINK_MIN_CHECKS times a run.
    let kink_every =
        check_every * (guards.every.max(1).min(expected_steps / crate::guards::KINK_MIN_CHECKS) / check_every).max(1);
    let mut t = 0.0;
    let mut wall_before = 0.0;
    let mut evaluations_before = 0;
    if let Some(c) = resume {
        // The resumed run re-evaluates the right-hand side at the checkpoint's state (the
        // first stage of its next step), which the interrupted run had already counted.
        evaluations_before = c.rhs_evaluations.saturating_sub(1);
        reference = f64::from_bits(c.reference);
        controller.restore(f64::from_bits(c.controller_prev));
        dt_try = f64::from_bits(c.dt_try);
        steps = c.steps;
        rejected = c.rejected;
        dt_max = f64::from_bits(c.dt_max);
        dt_min = f64::from_bits(c.dt_min);
        t = f64::from_bits(c.t);
        wall_before = c.wall_seconds;
        guard_seconds = c.guard_seconds;
    }
    while t < t_end {
        let left = t_end - t;
        let dt = if tolerance.is_some() {
            let dt = dt_try.min(cap);
            if dt >= left * (1.0 - 1e-9) {
                left
            } else {
                dt
            }
        } else {
            let target = fixed.unwrap_or(cap);
            // Equal steps that end exactly at t_end (recomputed when the estimate changes).
            let n_left = ((left / target) - 1e-9).ceil().max(1.0);
            left / n_left
        };
        if let Some(tol) = tolerance {
            let err = integ.try_step(&mut sys, dt, tol);
            if !(err <= 1.0) {
                rejected += 1;
                in_a_row += 1;
                dt_try = controller.rejected(dt, err);
                if in_a_row > 50 || dt_try < 1e-14 * t_end.max(1.0) {
                    return Err(SolveError::StepTooSmall {
                        t,
                        dt: dt_try,
                        rejected: in_a_row,
                    });
                }
                continue;
            }
            in_a_row = 0;
            integ.accept(&mut sys, dt);
            dt_try = controller.accepted(dt, err);
        } else {
            integ.step(&mut sys, dt);
        }
        steps += 1;
        let last_step = dt >= left * (1.0 - 1e-12);
        t = if last_step { t_end } else { integ.t() };
        dt_max = dt_max.max(dt);
        dt_min = dt_min.min(dt);

        // Stop before a NaN can be written: non-finite values, or growth beyond the threshold.
        let y = integ.state();
        let (norm, worst, non_finite) = comm.max_abs_known(y, integ.state_max_abs());
        let last = || {
            Box::new(LastState {
                t: t - dt,
                state: comm.last_state(integ.previous_state()),
            })
        };
        if let Some((i, value)) = non_finite {
            return Err(SolveError::NonFinite {
                t,
                x: point(i),
                value,
                step: steps,
                dt,
                stable_dt,
                last: last(),
            });
        }
        if reference == 0.0 {
            reference = norm;
        } else if norm > options.max_growth * reference {
            return Err(SolveError::BlowUp {
                t,
                x: point(worst),
                value: norm,
                reference,
                factor: options.max_growth,
                step: steps,
                dt,
                stable_dt,
                last: last(),
            });
        }
        // The exact solution and the errors at this step (every step, or t_end alone).
        let errors_now = track && (last_step || !options.errors_at_end_only);
        if errors_now {
            let errs = comm.step_errors(
                t,
                &|off, out| exact_at(t, off, out),
                &mut exact_buf,
                sys.semi().reconstruction(),
                y,
                // The report reads the sums of squares of the last step only.
                last_step,
            );
            if !errs.linf_recon.is_finite() {
                // The state is finite (checked above), so the exact solution is not.
                if let Some(value) = comm.non_finite_exact(&errs, &exact_buf) {
                    return Err(SolveError::NonFiniteExact {
                        t,
                        x: point(errs.linf_recon_index),
                        value,
                    });
                }
            }
            observer.step(t, steps, dt, Some(errs.linf_recon));
            tracker.record(errs);
        } else {
            observer.step(t, steps, dt, None);
        }
        if (edge_band.is_some() || smoothness_on) && (steps % check_every == 0 || last_step) {
            let t0 = std::time::Instant::now();
            check_guards(
                t,
                y,
                sys.semi().reconstruction(),
                sys.semi().gradient(),
                norm,
                &mut guard_state,
                steps % kink_every == 0 || last_step,
                observer,
            )?;
            guard_seconds += t0.elapsed().as_secs_f64();
        }
        if observer.wants_snapshot(t, last_step) {
            let exact_now = errors_now.then(|| comm.owned(&exact_buf));
            observer.snapshot(
                t,
                steps,
                &comm.owned(y),
                &comm.owned(sys.semi().reconstruction()),
                exact_now.as_deref(),
            );
        }
        if let (Some(e), Some(_)) = (&estimator, cfl) {
            if steps % options.reestimate_every.max(1) == 0 && !last_step && !frozen {
                let d = comm.estimate(e, sys.semi(), t).dt;
                stable_dt = Some(d);
                stable_dt_min = stable_dt_min.map(|m| m.min(d));
                cap = stable_cap(stable_dt)?;
            }
        }
        // Every process takes part in the decision, so all stop after the same step.
        if !last_step && comm.any(observer.should_stop()) {
            let checkpoint = Checkpoint {
                t: t.to_bits(),
                steps,
                rejected,
                dt_max: dt_max.to_bits(),
                dt_min: dt_min.to_bits(),
                stable_dt: stable_dt.map(f64::to_bits),
                stable_dt_min: stable_dt_min.map(f64::to_bits),
                first_estimate: first_estimate.as_ref().map(encode_stable),
                reference: reference.to_bits(),
                dt_try: dt_try.to_bits(),
                controller_prev: controller.memory().to_bits(),
                tracker: tracker.clone(),
                guards: guard_state.clone(),
                wall_seconds: wall_before + start.elapsed().as_secs_f64(),
                guard_seconds,
                rhs_evaluations: evaluations_before + sys.semi().evaluations(),
                state: comm.owned(integ.state()).into_owned(),
            };
            return Err(SolveError::Interrupted {
                t,
                step: steps,
                checkpoint: Box::new(checkpoint),
            });
        }
    }
    let wall_seconds = wall_before + start.elapsed().as_secs_f64();
    let errors = if track {
        tracker.report(h.powi(dim as i32), point)
    } else {
        None
    };
    let semi = sys.semi();
    let solution = Solution {
        points: n,
        shape: grid.shape().to_vec(),
        half_width: semi.stencil().half_width(),
        taps: semi.stencil().taps(),
        correction: semi.stencil().correction().cloned(),
        steps,
        rejected_steps: rejected,
        dt: dt_max,
        dt_min,
        rhs_evaluations: evaluations_before + semi.evaluations(),
        // The last step is shortened to land on t_end; report that, not the rounded sum of steps.
        t_end,
        wall_seconds,
        guard_seconds,
        state: comm.owned(integ.state()).into_owned(),
        errors,
        stable: first_estimate,
        stable_dt_min,
        engine: semi.engine_name(),
        threads: rayon::current_num_threads(),
        initial_reconstruction: guard_state.s0.map(f64::from_bits),
        warnings: guard_state.warnings,
    };
    Ok((solution, finish(&sys, &exact_buf)))
}

/// (max_i |y_i|, its index, the first non-finite index): [`crate::scan::MaxAbs`] of the
/// whole state, by pieces in parallel.
fn max_abs(y: &[f64]) -> crate::scan::MaxAbs {
    const CH: usize = 16384;
    y.par_chunks(CH)
        .enumerate()
        .map(|(c, chunk)| crate::scan::max_abs_at(chunk, c * CH))
        .reduce(|| (0.0, 0, None), crate::scan::merge_max_abs)
}

/// S₀ = max_i |ρ₀(x_i) − \[ρ₀\]_i| / max|ρ₀| and the point where it is reached, without solving
/// (the figure of the guards' initial check, [`crate::guards::INITIAL_LIMIT`]): the initial
/// data on the grid and its reconstruction by the discretisation's stencil.
pub fn initial_reconstruction(problem: &Problem, scheme: &Discretisation) -> Result<(f64, Vec<f64>), SolveError> {
    let (grid, y0) = initial_coefficients(problem, scheme)?;
    let n = grid.len();
    let stencil = scheme.stencil()?;
    let mut engine = crate::stencil::DirectEngine::new(&grid, &stencil);
    let needs = crate::stencil::Needs {
        values: true,
        grad: vec![false; grid.dim()],
    };
    let mut rec = vec![0.0; n];
    let mut grad = vec![0.0; grid.dim() * n];
    crate::stencil::ConvolutionEngine::apply(&mut engine, &y0, &needs, &mut rec, &mut grad);
    let norm = y0.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let (mut worst, mut at) = (0.0f64, 0usize);
    for (i, (a, b)) in y0.iter().zip(&rec).enumerate() {
        if (a - b).abs() > worst {
            (worst, at) = ((a - b).abs(), i);
        }
    }
    let mut x = vec![0.0; grid.dim()];
    grid.point(at, &mut x);
    Ok((if norm > 0.0 { worst / norm } else { 0.0 }, x))
}

/// The grid of `scheme` and the initial coefficients ρ_i(0) = ρ₀(x_i) on it, checked finite
/// (for the computations at t = 0 that need no solve).
fn initial_coefficients(problem: &Problem, scheme: &Discretisation) -> Result<(Grid, Vec<f64>), SolveError> {
    let h = positive("h", scheme.h)?;
    positive("eps", scheme.eps)?;
    let grid = problem.grid(h)?;
    let n = grid.len();
    let coords = grid.coordinates_axis_major();
    let mut y0 = vec![0.0; n];
    problem.initial.eval_block(0.0, Fields::new(&coords, n, 0, n), &mut y0);
    if let Some(i) = y0.iter().position(|v| !v.is_finite()) {
        let mut x = vec![0.0; grid.dim()];
        grid.point(i, &mut x);
        return Err(SolveError::NonFiniteInitial { x, value: y0[i] });
    }
    Ok((grid, y0))
}

/// The stable-step estimate at t = 0 without solving: builds the grid and the initial
/// coefficients, evaluates the right-hand side once and applies [`crate::stability`].
pub fn initial_stable_step(
    problem: &Problem,
    scheme: &Discretisation,
    tableau: &Tableau,
) -> Result<crate::stability::StableStep, SolveError> {
    let derivatives = problem.derivatives.as_ref().ok_or(SolveError::NoDerivatives)?;
    let (grid, y0) = initial_coefficients(problem, scheme)?;
    let n = grid.len();
    let stencil = scheme.stencil()?;
    let mut semi = SemiDiscrete::with_stencil(grid, stencil, problem.flux.clone(), crate::rhs::Engine::Direct);
    let mut out = vec![0.0; n];
    semi.rhs_into(0.0, &y0, &mut out);
    Ok(crate::stability::estimate(
        &semi,
        derivatives.clone(),
        problem.flux.clone(),
        0.0,
        tableau,
    ))
}

/// Bytes a solve will hold at its peak, approximately: the state, the stages and stage
/// buffer of the integrator, the initial copy, \[ρ\] and ∇\[ρ\], the coordinates, the padded
/// array of the direct engine and, when errors are tracked, the exact values.
pub fn memory_estimate(shape: &[usize], half_width: usize, stages: usize, track_errors: bool) -> u64 {
    let dim = shape.len() as u64;
    let n: u64 = shape.iter().map(|&s| s as u64).product();
    let padded: u64 = shape.iter().map(|&s| (s + 2 * half_width) as u64).product();
    let vectors = 1 + stages as u64 + 1 + 1 + 1 + dim + dim + u64::from(track_errors);
    8 * (vectors * n + padded)
}

#[cfg(test)]
mod tests {
    /// `max_abs` (lanes where a chunk is finite, the loop elsewhere) against one sequential
    /// pass: the largest finite |v| and its first index, and the first non-finite index.
    #[test]
    fn max_abs_is_the_sequential_scan() {
        let mut next = crate::scan::xorshift(0x6a09_e667_f3bc_c908);
        for case in 0..60 {
            let n = [0, 1, 7, 16384, 16385, 50_000][case % 6];
            let mut y: Vec<f64> = (0..n).map(|_| ((next() % 64) as f64 - 32.0) / 8.0).collect();
            if case % 3 == 0 && n > 0 {
                y.iter_mut().for_each(|v| *v = 0.0);
                let k = (next() % n as u64) as usize;
                y[k] = -0.5;
            }
            if case % 4 == 1 && n > 0 {
                let k = (next() % n as u64) as usize;
                y[k] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][case % 3];
            }
            let mut want = (0.0f64, 0usize, None);
            for (i, v) in y.iter().enumerate() {
                if !v.is_finite() {
                    want.2 = want.2.or(Some(i));
                } else if v.abs() > want.0 {
                    want = (v.abs(), i, want.2);
                }
            }
            let got = super::max_abs(&y);
            assert_eq!(
                (got.0.to_bits(), got.1, got.2),
                (want.0.to_bits(), want.1, want.2),
                "case {case}"
            );
        }
    }
}
