//! Explicit Runge–Kutta time stepping: one engine for every [`Tableau`].
//!
//! The integrator knows nothing of kernels or grids; it advances any [`OdeSystem`].
//! All stage buffers are allocated when the integrator is built, so a step allocates
//! nothing.
// `!(a <= b)` is deliberate: it is true for NaN, so a NaN error rejects a step.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod tableau;

pub use tableau::{Tableau, TableauError};

use crate::scan::MaxAbs;

/// Default blow-up threshold: max|ρ_i| beyond 100 × its initial value (or, for zero
/// initial data, its value after the first step).
pub const DEFAULT_MAX_GROWTH: f64 = 100.0;

/// How the time step is chosen: one type for the problem file's `[time]` table, the
/// command line and the solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeStep {
    /// At most this dt; the step is shortened so that an integer number of steps ends at T.
    Fixed(f64),
    /// dt = c·ε (then shortened to land on T).
    EpsFraction(f64),
    /// dt = c × the stable step (`stability`), estimated at the start and again every few
    /// steps; needs ∂f/∂ρ and ∂f/∂∇ρ. If f does not depend on ρ at all the estimate is
    /// infinite and dt = c·ε is used instead.
    Cfl(f64),
    /// Adaptive steps of an embedded pair (the tableau must have `b_hat`) with these
    /// tolerances ([`Tolerance`]), each step capped by `cfl` × the stable step.
    Adaptive {
        /// Fraction of the stable step that caps every step.
        cfl: f64,
        /// Relative tolerance.
        rtol: f64,
        /// Absolute tolerance.
        atol: f64,
    },
}

impl TimeStep {
    /// The fixed step, if the step is fixed.
    pub fn fixed(&self) -> Option<f64> {
        match *self {
            TimeStep::Fixed(dt) => Some(dt),
            _ => None,
        }
    }
}

/// Proportional-integral step-size control (Gustafsson's PI controller as in Hairer &
/// Wanner, *Solving ODEs II*, IV.2): dt_new = dt · safety · err^(−α) · err_prev^(β) with
/// α = 0.7/k, β = 0.4/k, k = (embedded order) + 1, the factor clamped to [0.2, 5].
#[derive(Clone, Copy, Debug)]
pub struct PiController {
    k: f64,
    alpha: f64,
    beta: f64,
    prev: f64,
}

impl PiController {
    /// A controller for a pair whose error estimate has order `embedded_order + 1`.
    pub fn new(embedded_order: usize) -> Self {
        let k = (embedded_order + 1) as f64;
        PiController {
            k,
            alpha: 0.7 / k,
            beta: 0.4 / k,
            prev: 1.0,
        }
    }
    /// The controller's memory (the previous accepted error), for checkpoints.
    pub fn memory(&self) -> f64 {
        self.prev
    }
    /// Restore the memory saved by [`memory`](Self::memory).
    pub fn restore(&mut self, prev: f64) {
        self.prev = prev;
    }
    /// The next step after an accepted step with scaled error `err` (≤ 1).
    pub fn accepted(&mut self, dt: f64, err: f64) -> f64 {
        let err = err.max(1e-10);
        let factor = 0.9 * err.powf(-self.alpha) * self.prev.powf(self.beta);
        self.prev = err;
        dt * factor.clamp(0.2, 5.0)
    }
    /// The retry after a rejected step with scaled error `err` (> 1, or NaN).
    pub fn rejected(&mut self, dt: f64, err: f64) -> f64 {
        if !err.is_finite() {
            return dt * 0.2;
        }
        dt * (0.9 * err.powf(-1.0 / self.k)).clamp(0.2, 0.9)
    }
}

use rayon::prelude::*;

/// A system of ODEs y' = F(t, y).
pub trait OdeSystem {
    /// Number of unknowns.
    fn len(&self) -> usize;
    /// True for a system without unknowns.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// `dydt = F(t, y)`.
    fn rhs_into(&mut self, t: f64, y: &[f64], dydt: &mut [f64]);
    /// `dydt = F(t, c)` for a stage state `c` not yet computed; `stage` (length
    /// [`len`](Self::len)) is scratch. The default writes `c` into `stage` and calls
    /// [`rhs_into`](Self::rhs_into); a system may instead compute `c` where it first reads
    /// its input, leaving `stage` as it was. Either way the result must be bitwise that of
    /// the default.
    fn rhs_of(&mut self, t: f64, c: &Combination<'_>, stage: &mut [f64], dydt: &mut [f64]) {
        c.write_all(stage);
        self.rhs_into(t, stage, dydt);
    }
    /// [`rhs_into`](Self::rhs_into), also setting `zero[b]` (one flag per block of
    /// [`ZERO_BLOCK`] points) to whether block b of `dydt` is zero (±0) at every point.
    /// Returns whether it did: the default marks nothing and returns false, and the flags
    /// then mean nothing. A system that knows where its right-hand side vanishes lets the
    /// integrator's combinations skip reading those blocks.
    fn rhs_into_marked(&mut self, t: f64, y: &[f64], dydt: &mut [f64], zero: &mut [bool]) -> bool {
        let _ = zero;
        self.rhs_into(t, y, dydt);
        false
    }
    /// [`rhs_of`](Self::rhs_of) marking the zero blocks of `dydt` as
    /// [`rhs_into_marked`](Self::rhs_into_marked) does.
    fn rhs_of_marked(
        &mut self,
        t: f64,
        c: &Combination<'_>,
        stage: &mut [f64],
        dydt: &mut [f64],
        zero: &mut [bool],
    ) -> bool {
        let _ = zero;
        self.rhs_of(t, c, stage, dydt);
        false
    }
    /// Whether what the next evaluations compute besides F will be read before the one
    /// after them (for the kernel scheme: the reconstruction \[ρ\], for error metrics, guards
    /// and snapshots). The [`Integrator`] says true before the evaluation at each step's start
    /// (and before a first-same-as-last pair's last stage, which becomes that) and false
    /// before the other stages. F must be the same either way; a system may skip work only
    /// observers use. The default ignores it.
    fn observe(&mut self, observed: bool) {
        let _ = observed;
    }
}

/// Points per block of the zero maps ([`OdeSystem::rhs_into_marked`], [`ZeroMaps`]).
pub const ZERO_BLOCK: usize = 256;

/// Which blocks of [`ZERO_BLOCK`] points of a combination's y and slopes k_j are known to be
/// exactly zero: a run of points where all of them are (those with a non-zero coefficient)
/// is +0 in the combination whatever the coefficients, for dt > 0, and is written as such
/// without reading them.
#[derive(Clone, Copy, Debug)]
pub struct ZeroMaps<'a> {
    /// Per block of y: every value is ±0.
    pub y: &'a [bool],
    /// Per k_j, per block: every value is ±0 (meaningful where `known[j]`).
    pub k: &'a [Vec<bool>],
    /// Whether `k[j]` was marked by the system.
    pub known: &'a [bool],
}

impl ZeroMaps<'_> {
    /// Whether the points at .. at + len are zero in y and in every k_j with coefficient
    /// `coef[j] != 0`.
    fn zero(&self, at: usize, len: usize, coef: &[f64]) -> bool {
        let blocks = at / ZERO_BLOCK..=(at + len - 1) / ZERO_BLOCK;
        self.y[blocks.clone()].iter().all(|&z| z)
            && coef
                .iter()
                .zip(self.k.iter().zip(self.known))
                .filter(|(a, _)| **a != 0.0)
                .all(|(_, (k, &known))| known && k[blocks.clone()].iter().all(|&z| z))
    }
}

/// Values per parallel task of the vector updates (long enough to amortise a task).
const PER_TASK: usize = 16384;

/// An explicit Runge–Kutta integrator with its workspace.
///
/// After every [`step`](Self::step) the system has just been evaluated at the new
/// (t, y) — that evaluation is the first stage of the next step — so observers can read
/// whatever the system computed there (for the kernel scheme: the reconstruction \[ρ\]).
#[derive(Debug)]
pub struct Integrator {
    tableau: Tableau,
    t: f64,
    y: Vec<f64>,
    k: Vec<Vec<f64>>,
    stage: Vec<f64>,
    /// Zero maps ([`ZeroMaps`]): of y (valid when `y_known`), of the stage buffer as the
    /// last full combination wrote it, and of each k_j (valid where `k_known`).
    y_zero: Vec<bool>,
    y_known: bool,
    stage_zero: Vec<bool>,
    k_zero: Vec<Vec<bool>>,
    k_known: Vec<bool>,
    k1_valid: bool,
    steps: u64,
    /// The state's [`MaxAbs`], where the last [`step`](Self::step) found it while writing
    /// the state (None: not known).
    state_max: Option<MaxAbs>,
    /// b − b̂ of an embedded pair.
    err_weights: Option<Vec<f64>>,
}

impl Integrator {
    /// Start at (t0, y0).
    pub fn new(tableau: Tableau, t0: f64, y0: Vec<f64>) -> Self {
        let n = y0.len();
        let s = tableau.stages();
        let err_weights = tableau
            .b_hat
            .as_ref()
            .map(|bh| tableau.b.iter().zip(bh).map(|(b, h)| b - h).collect());
        Integrator {
            err_weights,
            tableau,
            t: t0,
            y: y0,
            k: (0..s).map(|_| vec![0.0; n]).collect(),
            stage: vec![0.0; n],
            y_zero: vec![false; n.div_ceil(ZERO_BLOCK)],
            y_known: false,
            stage_zero: vec![false; n.div_ceil(ZERO_BLOCK)],
            k_zero: (0..s).map(|_| vec![false; n.div_ceil(ZERO_BLOCK)]).collect(),
            k_known: vec![false; s],
            k1_valid: false,
            steps: 0,
            state_max: None,
        }
    }

    /// Current time.
    pub fn t(&self) -> f64 {
        self.t
    }
    /// Current state.
    pub fn state(&self) -> &[f64] {
        &self.y
    }

    /// The state's [`MaxAbs`] (its largest finite |y_i|, where, and the first non-finite
    /// index), if the last [`step`](Self::step) found it while writing the state: bitwise
    /// what [`crate::scan::max_abs_at`] over the whole state gives. None after
    /// [`new`](Self::new) and [`accept`](Self::accept).
    pub fn state_max_abs(&self) -> Option<MaxAbs> {
        self.state_max
    }
    /// The state before the last step (valid right after [`step`](Self::step) or
    /// [`accept`](Self::accept), until the next step starts).
    pub fn previous_state(&self) -> &[f64] {
        &self.stage
    }
    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// The tableau.
    pub fn tableau(&self) -> &Tableau {
        &self.tableau
    }

    /// Evaluate F at the current (t, y) if that has not been done yet.
    pub fn prime<S: OdeSystem + ?Sized>(&mut self, sys: &mut S) {
        if !self.k1_valid {
            sys.observe(true);
            self.k_known[0] = sys.rhs_into_marked(self.t, &self.y, &mut self.k[0], &mut self.k_zero[0]);
            self.k1_valid = true;
        }
    }

    /// Stages 2 … s of a step of length `dt` from the current point (stage 1 is primed).
    fn stages<S: OdeSystem + ?Sized>(&mut self, sys: &mut S, dt: f64) {
        self.prime(sys);
        let s = self.tableau.stages();
        for i in 1..s {
            let ti = self.t + self.tableau.c[i] * dt;
            sys.observe(i == s - 1 && self.tableau.fsal());
            let (done, rest) = self.k.split_at_mut(i);
            let (zdone, zrest) = self.k_zero.split_at_mut(i);
            let c = Combination {
                y: &self.y,
                dt,
                coef: &self.tableau.a[i],
                k: done,
                zero: self.y_known.then_some(ZeroMaps {
                    y: &self.y_zero,
                    k: zdone,
                    known: &self.k_known[..i],
                }),
            };
            self.k_known[i] = sys.rhs_of_marked(ti, &c, &mut self.stage, &mut rest[0], &mut zrest[0]);
        }
    }

    /// Advance by `dt`, then evaluate F at the new point (first stage of the next step).
    pub fn step<S: OdeSystem + ?Sized>(&mut self, sys: &mut S, dt: f64) {
        self.stages(sys, dt);
        let c = Combination {
            y: &self.y,
            dt,
            coef: &self.tableau.b,
            k: &self.k,
            zero: self.y_known.then_some(ZeroMaps {
                y: &self.y_zero,
                k: &self.k_zero,
                known: &self.k_known,
            }),
        };
        self.state_max = Some(c.write_all_marking(&mut self.stage, &mut self.stage_zero));
        std::mem::swap(&mut self.y, &mut self.stage);
        std::mem::swap(&mut self.y_zero, &mut self.stage_zero);
        self.y_known = true;
        self.t += dt;
        self.steps += 1;
        sys.observe(true);
        self.k_known[0] = sys.rhs_into_marked(self.t, &self.y, &mut self.k[0], &mut self.k_zero[0]);
        self.k1_valid = true;
    }
}

/// Tolerances of adaptive stepping: a component's error is measured against
/// `atol + rtol · max(|y_n|, |y_{n+1}|)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance.
    pub atol: f64,
}

impl Integrator {
    /// Try a step of an embedded pair: compute the stages and the candidate y_{n+1}, and
    /// return the error estimate in the max norm scaled by the tolerances (≤ 1: acceptable).
    /// Nothing changes until [`accept`](Self::accept) is called; a rejected trial leaves the
    /// integrator as it was (the first stage stays valid).
    pub fn try_step<S: OdeSystem + ?Sized>(&mut self, sys: &mut S, dt: f64, tol: Tolerance) -> f64 {
        assert!(
            self.err_weights.is_some(),
            "try_step needs an embedded pair (a tableau with b_hat)"
        );
        self.stages(sys, dt);
        let e = self.err_weights.as_deref().expect("checked above");
        combine_with_error(&mut self.stage, &self.y, dt, &self.tableau.b, e, &self.k, tol)
    }

    /// Accept the last trial of length `dt`: y_{n+1} becomes the state and F is evaluated
    /// there (for a first-same-as-last pair that evaluation is the last stage, already done).
    pub fn accept<S: OdeSystem + ?Sized>(&mut self, sys: &mut S, dt: f64) {
        std::mem::swap(&mut self.y, &mut self.stage);
        // The embedded pair's combination does not mark the new state's zero blocks, nor
        // find its maximum.
        self.y_known = false;
        self.state_max = None;
        self.t += dt;
        self.steps += 1;
        if self.tableau.fsal() {
            let s = self.tableau.stages();
            self.k.swap(0, s - 1);
            self.k_zero.swap(0, s - 1);
            self.k_known.swap(0, s - 1);
        } else {
            sys.observe(true);
            self.k_known[0] = sys.rhs_into_marked(self.t, &self.y, &mut self.k[0], &mut self.k_zero[0]);
        }
        self.k1_valid = true;
    }
}

/// `out = y + dt Σ_j b_j k_j`, returning max_i |dt Σ_j e_j k_j[i]| / (atol + rtol·max(|y_i|, |out_i|)).
fn combine_with_error(
    out: &mut [f64],
    y: &[f64],
    dt: f64,
    b: &[f64],
    e: &[f64],
    k: &[Vec<f64>],
    tol: Tolerance,
) -> f64 {
    out.par_chunks_mut(PER_TASK)
        .enumerate()
        .map(|(c, chunk)| {
            let start = c * PER_TASK;
            let mut worst = 0.0f64;
            for (o, i) in chunk.iter_mut().zip(start..) {
                let (mut acc, mut err) = (0.0, 0.0);
                for ((bj, ej), kj) in b.iter().zip(e).zip(k) {
                    acc += bj * kj[i];
                    err += ej * kj[i];
                }
                *o = y[i] + dt * acc;
                let scale = tol.atol + tol.rtol * y[i].abs().max(o.abs());
                let r = (dt * err).abs() / scale;
                // `!(r <= worst)` lets a NaN through, so a NaN stage rejects the step.
                if !(r <= worst) {
                    worst = r;
                }
            }
            worst
        })
        .reduce(|| 0.0, |a, b| if !(b <= a) { b } else { a })
}

/// A Runge–Kutta stage's state `y + dt Σ_j coef_j k_j`, not yet computed: a system that
/// reads its input once (a copy into its own buffers) can compute it there
/// ([`OdeSystem::rhs_of`]) instead of from a stage vector written just before.
///
/// Per point: acc = 0, then acc += coef_j·k_j\[i\] over the non-zero coef_j in order, then
/// y\[i\] + dt·acc. Every way of evaluating it ([`write_into`](Self::write_into) on any
/// piece, [`write_all`](Self::write_all)) performs exactly these operations, so the values
/// are bitwise the same whichever is used. With [`zero`](Self::zero) maps, runs of points
/// where every input is zero are written as +0 without being read: the same value.
#[derive(Clone, Copy, Debug)]
pub struct Combination<'a> {
    /// The state the step starts from.
    pub y: &'a [f64],
    /// The step.
    pub dt: f64,
    /// One coefficient per slope.
    pub coef: &'a [f64],
    /// The slopes computed so far.
    pub k: &'a [Vec<f64>],
    /// Where y and the slopes are known to be zero (`None`: nowhere).
    pub zero: Option<ZeroMaps<'a>>,
}

impl Combination<'_> {
    /// Number of unknowns.
    pub fn len(&self) -> usize {
        self.y.len()
    }
    /// True without unknowns.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }

    /// Whether [`write_into`](Self::write_into) writes +0 at every point of `at .. at +
    /// len` without reading them (every input is zero there, by the zero maps).
    pub fn known_zero(&self, at: usize, len: usize) -> bool {
        len > 0 && self.dt > 0.0 && self.zero.is_some_and(|z| z.zero(at, len, self.coef))
    }

    /// The values at the points `at .. at + out.len()` into `out`.
    pub fn write_into(&self, at: usize, out: &mut [f64]) {
        debug_assert_eq!(self.coef.len(), self.k.len());
        // A short run of points at a time, one term after another, so the loops vectorise.
        const RUN: usize = 256;
        let mut acc = [0.0f64; RUN];
        for (r, run) in out.chunks_mut(RUN).enumerate() {
            let (at, len) = (at + r * RUN, run.len());
            // All inputs zero (±0): the sum below is +0 (+0 + a·(±0) is +0), dt·(+0) is +0
            // for dt > 0, and y + (+0) is +0 for y = ±0.
            if self.known_zero(at, len) {
                crate::scan::fill_zero(run);
                continue;
            }
            let acc = &mut acc[..len];
            acc.fill(0.0);
            for (&a, kj) in self.coef.iter().zip(self.k).filter(|(a, _)| **a != 0.0) {
                for (s, &v) in acc.iter_mut().zip(&kj[at..at + len]) {
                    *s += a * v;
                }
            }
            for ((o, &yi), &s) in run.iter_mut().zip(&self.y[at..at + len]).zip(acc.iter()) {
                *o = yi + self.dt * s;
            }
        }
    }

    /// [`write_all`](Self::write_all), and `zero[b]` set to whether block b of
    /// [`ZERO_BLOCK`] points of `out` is all zero (±0) afterwards. Returns `out`'s
    /// [`MaxAbs`], taken from each piece just written (still in cache) rather than in a pass
    /// of its own over the new state.
    pub fn write_all_marking(&self, out: &mut [f64], zero: &mut [bool]) -> MaxAbs {
        assert_eq!(out.len(), self.len());
        assert_eq!(zero.len(), out.len().div_ceil(ZERO_BLOCK));
        const _: () = assert!(PER_TASK.is_multiple_of(ZERO_BLOCK));
        out.par_chunks_mut(PER_TASK)
            .zip(zero.par_chunks_mut(PER_TASK / ZERO_BLOCK))
            .enumerate()
            .map(|(c, (chunk, z))| {
                self.write_into(c * PER_TASK, chunk);
                for (b, z) in chunk.chunks(ZERO_BLOCK).zip(z) {
                    *z = crate::scan::all_zero(b);
                }
                crate::scan::max_abs_at(chunk, c * PER_TASK)
            })
            .reduce(|| (0.0, 0, None), crate::scan::merge_max_abs)
    }

    /// All values into `out` (of length [`len`](Self::len)), in parallel.
    pub fn write_all(&self, out: &mut [f64]) {
        assert_eq!(out.len(), self.len());
        out.par_chunks_mut(PER_TASK)
            .enumerate()
            .for_each(|(c, chunk)| self.write_into(c * PER_TASK, chunk));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Decay;
    impl OdeSystem for Decay {
        fn len(&self) -> usize {
            1
        }
        fn rhs_into(&mut self, _t: f64, y: &[f64], d: &mut [f64]) {
            d[0] = -y[0];
        }
    }

    #[test]
    fn an_embedded_pair_controls_the_local_error() {
        // y' = −y from 1 to t = 2 with bs32: the global error follows the tolerance.
        let mut errors = Vec::new();
        for rtol in [1e-4, 1e-6, 1e-8] {
            let tol = Tolerance { rtol, atol: rtol };
            let mut it = Integrator::new(Tableau::bs32(), 0.0, vec![1.0]);
            let mut ctl = PiController::new(2);
            let mut dt: f64 = 0.01;
            let mut rejected = 0;
            while it.t() < 2.0 - 1e-12 {
                dt = dt.min(2.0 - it.t());
                let err = it.try_step(&mut Decay, dt, tol);
                if err <= 1.0 {
                    it.accept(&mut Decay, dt);
                    dt = ctl.accepted(dt, err);
                } else {
                    rejected += 1;
                    dt = ctl.rejected(dt, err);
                }
            }
            let e = (it.state()[0] - (-2f64).exp()).abs();
            assert!(e < 20.0 * rtol, "rtol {rtol}: error {e}");
            assert!(rejected < 5, "{rejected} rejections for a smooth decay");
            errors.push((e, it.steps()));
        }
        // Tighter tolerances take more steps: about 100^(1/3) ≈ 4.6 times more per factor 100.
        for w in errors.windows(2) {
            let ratio = w[1].1 as f64 / w[0].1 as f64;
            assert!((3.0..7.0).contains(&ratio), "{errors:?}");
        }
    }

    /// y' = −y, recording for every evaluation its state and whether it was observed.
    #[derive(Default)]
    struct Watched {
        observed: bool,
        log: Vec<(f64, bool)>,
    }
    impl OdeSystem for Watched {
        fn len(&self) -> usize {
            1
        }
        fn rhs_into(&mut self, _t: f64, y: &[f64], d: &mut [f64]) {
            self.log.push((y[0], self.observed));
            d[0] = -y[0];
        }
        fn observe(&mut self, observed: bool) {
            self.observed = observed;
        }
    }

    #[test]
    fn exactly_the_evaluations_at_a_step_start_are_observed() {
        // Observers read what the system computed at the state after each step, so that
        // evaluation (and the first) must be marked observed, and the inner stages not.
        let mut sys = Watched::default();
        let mut it = Integrator::new(Tableau::rk4(), 0.0, vec![1.0]);
        it.prime(&mut sys);
        for _ in 0..3 {
            it.step(&mut sys, 0.1);
            let &(y, observed) = sys.log.last().unwrap();
            assert!(
                observed && y == it.state()[0],
                "the step's last evaluation is at y_n+1, observed"
            );
        }
        let flags: Vec<bool> = sys.log.iter().map(|e| e.1).collect();
        let step = [false, false, false, true];
        let want: Vec<bool> = std::iter::once(true)
            .chain(step.iter().copied().cycle().take(12))
            .collect();
        assert_eq!(flags, want);

        // A first-same-as-last pair: its last stage becomes the next step's first, so it is
        // observed, also in a trial that is then rejected; an accepted trial adds nothing.
        let mut sys = Watched::default();
        let mut it = Integrator::new(Tableau::bs32(), 0.0, vec![1.0]);
        let tol = Tolerance { rtol: 1e-3, atol: 1e-3 };
        it.try_step(&mut sys, 0.1, tol);
        it.try_step(&mut sys, 0.05, tol);
        it.accept(&mut sys, 0.05);
        let flags: Vec<bool> = sys.log.iter().map(|e| e.1).collect();
        assert_eq!(flags, [true, false, false, true, false, false, true]);
        assert_eq!(sys.log.last().unwrap().0, it.state()[0]);
    }

    #[test]
    fn euler_step_is_what_it_says() {
        let mut it = Integrator::new(Tableau::euler(), 0.0, vec![1.0]);
        it.step(&mut Decay, 0.1);
        assert_eq!(it.state()[0], 0.9);
        assert_eq!(it.steps(), 1);
    }

    /// y' = −y on many points, for the state maxima.
    struct DecayAll(usize);
    impl OdeSystem for DecayAll {
        fn len(&self) -> usize {
            self.0
        }
        fn rhs_into(&mut self, _t: f64, y: &[f64], d: &mut [f64]) {
            for (d, y) in d.iter_mut().zip(y) {
                *d = -y;
            }
        }
    }

    /// The maximum a step finds while writing the state against one sequential pass over
    /// the state it wrote: the largest finite |y_i|, its first index and the first
    /// non-finite index, over piece boundaries (16384 points), ties, zero stretches, NaN
    /// and infinities.
    #[test]
    fn a_step_finds_the_state_maximum_of_one_pass() {
        let mut next = crate::scan::xorshift(0x510e_527f_ade6_82d1);
        for case in 0..40 {
            let n = [1, 300, 16384, 16385, 40_000][case % 5];
            let mut y0: Vec<f64> = (0..n).map(|_| ((next() % 16) as f64 - 8.0) / 4.0).collect();
            if case % 3 == 0 {
                // Zero but for one value: a tie-free maximum far from index 0.
                y0.iter_mut().for_each(|v| *v = 0.0);
                let k = (next() % n as u64) as usize;
                y0[k] = -0.75;
            }
            if case % 4 == 1 {
                for _ in 0..2 {
                    let k = (next() % n as u64) as usize;
                    y0[k] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][(next() % 3) as usize];
                }
            }
            if case % 10 == 7 {
                y0.iter_mut().for_each(|v| *v = 0.0);
            }
            let mut it = Integrator::new(Tableau::rk4(), 0.0, y0);
            assert!(it.state_max_abs().is_none());
            let mut sys = DecayAll(n);
            for step in 0..2 {
                it.step(&mut sys, 0.125);
                let mut want = (0.0f64, 0usize, None);
                for (i, v) in it.state().iter().enumerate() {
                    if !v.is_finite() {
                        want.2 = want.2.or(Some(i));
                    } else if v.abs() > want.0 {
                        want = (v.abs(), i, want.2);
                    }
                }
                let got = it.state_max_abs().expect("a step finds the maximum");
                assert_eq!(
                    (got.0.to_bits(), got.1, got.2),
                    (want.0.to_bits(), want.1, want.2),
                    "case {case}, step {step}"
                );
            }
        }
        // An embedded pair's accepted step does not find it.
        let mut it = Integrator::new(Tableau::bs32(), 0.0, vec![1.0; 10]);
        let tol = Tolerance { rtol: 1e-6, atol: 1e-9 };
        let mut sys = DecayAll(10);
        let _ = it.try_step(&mut sys, 0.01, tol);
        it.accept(&mut sys, 0.01);
        assert!(it.state_max_abs().is_none());
    }
}
