//! How accurate a run is when nothing tells us: an a-posteriori estimate of the L∞ error
//! of \[ρ\] at t_end from cheap companion solves ([`estimate`]), and the choice of
//! (h, ε) that reaches a requested tolerance at the least predicted cost ([`plan`]).
//!
//! # The estimate of a plain run
//!
//! The plain kernel's error has two parts: an ε-term (its continuous moments vanish only to
//! its order) and a quadrature term (its sampled weights' discrete moments are not the
//! continuous ones). They scale differently, and a well-tuned run sits where they balance, so
//! no path of companions along which both keep their form exists: companions that keep
//! eps/h see the quadrature term only at coarse resolutions, where it is not what it is at the
//! run (issue 44: burgers.kpde at 0.40× its true error), and companions that lower eps/h let
//! it grow faster than any model (3.5×).
//!
//! The estimate does not extrapolate the run's error; it measures it against a more
//! accurate companion. The **reference** is the run's problem at (k·h, ε) — the same ε, a
//! coarser grid — with the stencil corrected to reproduce polynomials of degree < P
//! ([`crate::stencil::reproduce`], P = order + 2: [`reference_degrees`]). It has no
//! quadrature term and two orders more in ε. k is the largest power of two that leaves it
//! eps/h ≥ [`MIN_REFERENCE_RATIO`] (at least 2), and it costs about k^{−2n} of the run's
//! stencil work (points k^{−n}, taps k^{−n}, the same ε and so about the same steps) and
//! k^{−n} of its evaluations of f. At every point of the reference,
//!
//!   \[ρ\]_run − u = (\[ρ\]_run − \[ρ\]_ref) + (\[ρ\]_ref − u),
//!
//! an identity: the first part is measured, and only the reference's own error, usually a
//! small share, is extrapolated. That is Richardson's along the reference's path, which keeps
//! its eps/h (a corrected stencil's error at a fixed eps/h behaves like C h^q, q = 2⌊P/2⌋,
//! below): companions at (2kh, 2ε) and (4kh, 4ε) give it as
//! (\[ρ\]_{2kh} − \[ρ\]_ref) / (2^q − 1), and the second checks the premise. A reference at
//! 2ε instead, a quarter of the cost, was tried and is far too coarse (BENCHMARKS.md).
//!
//! Measured on the 13 files in `problems/` (BENCHMARKS.md, `cargo test --release --test
//! accuracy -- --nocapture`): 0.88× to 1.12× the true `linf_error_final`, vouched for on 11.
//! The two that are not (transport_3d, transport_rotation_2d) have errors of 8 % and 11 % of
//! the solution, where their coarse companions fit no power law. The companions' work is 0.5
//! to 13.5 % of the run's, their seconds 1.7 to 34 %. Over a sweep of each file's (h, ε)
//! (`-- --ignored`), the 77 vouched estimates are within 0.78× to 1.17×. A plain run at
//! eps/h below about 8 has no reference (no corrected stencil at eps/h = 2) and no estimate.
//!
//! # The estimate of a reproducing run
//!
//! A reproducing stencil (`[kernel] reproduce = P`) has no quadrature term: at a fixed
//! eps/h its error behaves like C h^q with one exponent, measured as q = 2⌊P/2⌋ (observed
//! orders in h at fixed eps/h: 3.8–4.0 for P = 4, 5.7–6.0 for P = 6, 7.4–7.9 for P = 8, on
//! 1-D and 2-D periodic transport, tests/reproducing.rs; an odd P adds a value condition
//! that symmetry already met and no gradient one). Where a stencil of degree P + 2 exists at
//! (k·h, ε) with eps/h ≥ [`MIN_REFERENCE_RATIO`] and k ≥ 4 in 1-D (at 2h it would cost about
//! 45 % of a 1-D run), k ≥ 2 otherwise, it is the reference, as for a plain run: with
//! reproduce = 6 at the problem files' own (h, ε), 0.66× to 1.84× the truth and 8 of 13
//! vouched for (the run's own path gave 0.39× to 8.86× and 1). Else (the usual eps/h of 3 to
//! 4) the run is its own base: companions keep its eps/h on the path (λh, λε), (2λh, 2λε),
//! where they cost λ^{−(n+1)} and (2λ)^{−(n+1)} of the run: λ = 2, or 4 in 1-D
//! ([`path_lambda`]).
//!
//! # Both
//!
//! The value is the largest |estimated error| over the points of the first path companion.
//! The path's observed exponent, from the two path companions, is clamped to [q/2, q] for the
//! value; the estimate is vouched for when the observed exponent exists and moves the value by
//! at most [`VOUCH_FACTOR`] from the model's (and, for a plain run, the reference has eps/h ≥
//! [`MIN_REFERENCE_RATIO`]).
//!
//! What the estimate does not see: a time error that does not shrink with ε (a fixed
//! `dt` in the file stays the same in the companions and cancels), and errors that do
//! not shrink along the path at all (a solution that has left the box, a shock).

pub mod fit;
mod plan;
mod plan_reproducing;

pub use plan::{plan, reproducing_candidates, Pilot, Plan, PlanError, PlanModel, PlanRequest};
pub use plan_reproducing::plan_reproducing;

use crate::grid::Grid;
use crate::guards::{GuardAction, Guards};
use crate::problem::Problem;
use crate::rhs::Discretisation;
use crate::solve::{solve_observed, Observer, Solution, SolveError, SolveOptions};
use serde::Serialize;

/// The largest factor λ^q − 1 by which a run that is its own base (a reproducing run without
/// a reference) may be extrapolated from its companions and be vouched for: 63 (λ = 2, q = 6)
/// is within it, 4095 (λ = 4 in 1-D) and 255 (q = 8) are not.
pub const MAX_EXTRAPOLATION: f64 = 100.0;

/// The factor an estimate may move by under the observed exponent and still be vouched for.
pub const VOUCH_FACTOR: f64 = 2.0;

/// One companion solve of an estimate.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Companion {
    /// Its grid spacing.
    pub h: f64,
    /// Its kernel scale.
    pub eps: f64,
    /// Its stencil's reproduction degree (0: plain).
    pub reproduce: usize,
    /// max over the shared grid points of |\[ρ\]_companion − \[ρ\]_run| at t_end.
    pub max_difference: f64,
    /// Seconds of its solve (on one thread when the companions ran side by side: see
    /// [`SIDE_BY_SIDE_POINTS`]).
    pub wall_seconds: f64,
    /// Its work ([`work_of`]).
    pub work: f64,
}

/// A solve's work in stencil multiply-adds, points × right-hand sides × taps: the
/// convolutions' count, which dominates a solve and scales as its other parts do. Unlike
/// seconds it does not depend on the machine or its load, nor on fixed costs such as
/// compiling f.
pub fn work_of(sol: &Solution) -> f64 {
    sol.points as f64 * sol.rhs_evaluations as f64 * sol.taps as f64
}

/// An estimate of a run's `linf_error_final`, or why there is none.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ErrorEstimate {
    /// The estimated L∞ error of \[ρ\] at t_end (None: not available, see `note`).
    pub value: Option<f64>,
    /// How it was obtained.
    pub method: String,
    /// True when the companions agree with the model's growth rate (the estimate is in
    /// its asymptotic range); false: treat `value` as a rough indication only.
    pub vouched: bool,
    /// Why it is not vouched for, or not available.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The path factor λ: companions at λ and 2λ times the base's (h, ε) (the base: the run
    /// itself when it is reproducing, else the reference companion).
    pub lambda: f64,
    /// The model's exponent of the error's growth along the path (q of the path's stencil).
    pub model_exponent: f64,
    /// The exponent the two path companions show.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub observed_exponent: Option<f64>,
    /// The estimate with the observed exponent instead of the model's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value_observed_exponent: Option<f64>,
    /// A plain run's largest difference from its reference companion at the reference's
    /// points: the part of the estimate that is measured rather than extrapolated.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_difference: Option<f64>,
    /// The companion solves.
    pub companions: Vec<Companion>,
    /// The run's h (the companions' spacings are printed as multiples of it).
    #[serde(skip)]
    pub run_h: f64,
    /// Seconds spent on the estimate.
    pub seconds: f64,
    /// Those seconds over the run's time loop.
    pub share_of_run: f64,
    /// The companions' work over the run's ([`work_of`]): the share in a measure that
    /// does not depend on the machine.
    pub work_share: f64,
}

impl ErrorEstimate {
    /// No estimate, for `reason`.
    pub fn unavailable(reason: impl Into<String>) -> ErrorEstimate {
        ErrorEstimate {
            value: None,
            method: METHOD.into(),
            vouched: false,
            note: Some(reason.into()),
            lambda: 0.0,
            model_exponent: 0.0,
            observed_exponent: None,
            value_observed_exponent: None,
            reference_difference: None,
            companions: Vec::new(),
            run_h: 1.0,
            seconds: 0.0,
            share_of_run: 0.0,
            work_share: 0.0,
        }
    }
}

impl std::fmt::Display for ErrorEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.value {
            None => write!(f, "none ({})", self.note.as_deref().unwrap_or("unavailable")),
            Some(v) => {
                let at: Vec<String> = self
                    .companions
                    .iter()
                    .map(|c| format!("{}h", c.h / self.run_h))
                    .collect();
                write!(
                    f,
                    "linf_error_final ≈ {v:.2e} (companions at {}, {:.3} s = {:.0} % of the run)",
                    at.join(", "),
                    self.seconds,
                    100.0 * self.share_of_run
                )?;
                match (&self.note, self.vouched) {
                    (_, true) => Ok(()),
                    (Some(n), false) => write!(f, "; NOT VOUCHED FOR: {n}"),
                    (None, false) => write!(f, "; not vouched for"),
                }
            }
        }
    }
}

const METHOD_REPRODUCING: &str = "Richardson along (λh, λ·ε), eps/h kept: ([ρ]_companion − [ρ]) / (λ^q − 1) at the \
                                   shared grid points, q = 2⌊P/2⌋ for reproduce = P, checked by a second companion at 2λ";

const METHOD: &str = "a reference companion at (k·h, ε) with the stencil corrected to reproduce polynomials of degree \
                      < P: the run's difference from it, measured at its points, plus its own error by Richardson \
                      along (λk·h, λ·ε), checked by a second companion at 2λ";

/// The model's error exponent a for a kernel of `order`.
pub fn model_a(order: usize) -> f64 {
    order as f64 - 0.5
}

/// The ε-term's exponent as the method paper's least-squares fit finds it: a − 0.3, 3.2 for
/// its order-4 kernel (1.32 measured for order 2, against 1.2 from this rule). `--tol`'s plan
/// uses it.
pub fn fitted_a(order: usize) -> f64 {
    model_a(order) - 0.3
}

/// The model's order in h at fixed eps/h of a reproducing stencil of degree `p` (module
/// docs): 2⌊P/2⌋.
pub fn model_reproducing_order(p: usize) -> f64 {
    (2 * (p / 2)) as f64
}

/// The path factor of a reproducing run's companions, (λh, λε): 2 when the two at λ and 2λ
/// cost at most 15 % of the run (λ^{−(n+1)} and (2λ)^{−(n+1)}), else 4 (1-D).
pub fn path_lambda(dim: usize) -> f64 {
    let exponent = dim as f64 + 1.0;
    let share = |l: f64| l.powf(-exponent) * (1.0 + 2f64.powf(-exponent));
    if share(2.0) <= 0.15 {
        2.0
    } else {
        4.0
    }
}

/// Keeps \[ρ\] of the final step.
#[derive(Default)]
pub struct FinalReconstruction(pub Option<Vec<f64>>);

impl Observer for FinalReconstruction {
    fn wants_snapshot(&self, _t: f64, last: bool) -> bool {
        last
    }
    fn needs_reconstruction(&self) -> bool {
        true
    }
    fn snapshot(&mut self, _t: f64, _step: u64, _state: &[f64], recon: &[f64], _exact: Option<&[f64]>) {
        self.0 = Some(recon.to_vec());
    }
}

/// A solve of `problem` at (h, ε) and its final \[ρ\]; no guards, no checkpoint, and errors
/// only if `track`, then at t_end alone (its `errors` hold the final figures; the maxima over
/// time cover t_end only).
pub fn solve_at(
    problem: &Problem,
    disc: &Discretisation,
    options: &SolveOptions,
    h: f64,
    eps: f64,
    track: bool,
) -> Result<(Solution, Vec<f64>), SolveError> {
    solve_with(problem, disc, disc.reproduce, options, h, eps, track)
}

/// [`solve_at`] with the stencil corrected to reproduce polynomials of degree < `reproduce`
/// (0: the plain stencil) whatever `disc` says.
fn solve_with(
    problem: &Problem,
    disc: &Discretisation,
    reproduce: usize,
    options: &SolveOptions,
    h: f64,
    eps: f64,
    track: bool,
) -> Result<(Solution, Vec<f64>), SolveError> {
    let disc = Discretisation {
        kernel: disc.kernel.clone(),
        h,
        eps,
        reproduce,
    };
    let options = SolveOptions {
        track_errors: track,
        errors_at_end_only: true,
        resume: None,
        initial: None,
        guards: Guards {
            edge: GuardAction::Off,
            smoothness: GuardAction::Off,
            ..options.guards
        },
        ..options.clone()
    };
    let mut keep = FinalReconstruction::default();
    let sol = solve_observed(problem, &disc, &options, &mut keep)?;
    let recon = keep.0.unwrap_or_default();
    Ok((sol, recon))
}

/// max over the points of `coarse` of |coarse − fine| (both grids over the same box, the
/// coarse spacing an integer multiple of the fine one). None when the grids do not nest.
pub fn max_difference(fine: &Grid, fine_values: &[f64], coarse: &Grid, coarse_values: &[f64]) -> Option<f64> {
    let k = coarse.h() / fine.h();
    let ki = k.round();
    if (k - ki).abs() > 1e-9 || ki < 1.0 || fine.dim() != coarse.dim() {
        return None;
    }
    let ki = ki as i64;
    let dim = coarse.dim();
    let mut idx = vec![0usize; dim];
    let mut worst = 0.0f64;
    for (j, &c) in coarse_values.iter().enumerate() {
        coarse.unflatten(j, &mut idx);
        let mut flat = 0usize;
        for (d, &i) in idx.iter().enumerate() {
            let global = (coarse.first_index()[d] + i as i64) * ki;
            let local = global - fine.first_index()[d];
            if local < 0 || local as usize >= fine.shape()[d] {
                return None;
            }
            flat += local as usize * fine.strides()[d];
        }
        let diff = (c - fine_values[flat]).abs();
        if diff.is_nan() {
            return None;
        }
        worst = worst.max(diff);
    }
    Some(worst)
}

/// The flat index in `fine` of point `j` of `coarse` (the coarse spacing an integer multiple
/// of the fine one, both grids over the same box); None when it is not a point of `fine`.
fn nested_index(fine: &Grid, coarse: &Grid, j: usize) -> Option<usize> {
    let ki = (coarse.h() / fine.h()).round() as i64;
    let dim = coarse.dim();
    let mut idx = [0usize; crate::grid::MAX_DIM];
    coarse.unflatten(j, &mut idx[..dim]);
    let mut flat = 0usize;
    for (d, &i) in idx[..dim].iter().enumerate() {
        let local = (coarse.first_index()[d] + i as i64) * ki - fine.first_index()[d];
        if local < 0 || local as usize >= fine.shape()[d] {
            return None;
        }
        flat += local as usize * fine.strides()[d];
    }
    Some(flat)
}

/// The exponent q with ((2λ)^q − 1) / (λ^q − 1) = `ratio` (> 2^q·… increasing in q), if any
/// in (0, 40).
pub fn observed_exponent(lambda: f64, ratio: f64) -> Option<f64> {
    let g = |q: f64| ((2.0 * lambda).powf(q) - 1.0) / (lambda.powf(q) - 1.0);
    // g increases from log(2λ)/log(λ) at q → 0 towards 2^q.
    let (mut lo, mut hi) = (1e-6, 40.0);
    if !(ratio > g(lo) && ratio < g(hi)) {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) < ratio {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// The inputs of an estimate: the run's problem, discretisation and options, its final
/// \[ρ\] on its grid and its loop's seconds.
pub struct RunResult<'a> {
    /// The problem.
    pub problem: &'a Problem,
    /// Its discretisation.
    pub disc: &'a Discretisation,
    /// The run's solver options (the companions use them, without guards or checkpoint).
    pub options: &'a SolveOptions,
    /// The kernel's order.
    pub order: usize,
    /// \[ρ\] at t_end at the run's grid points.
    pub recon: &'a [f64],
    /// Seconds of the run's time loop.
    pub wall_seconds: f64,
    /// The run's work ([`work_of`]).
    pub work: f64,
}

/// Grids of at most this many points are solved side by side, one thread each, where a run
/// needs several small solves (a `--tol` level's three pilots, an estimate's companions),
/// rather than one after another on every thread. Two threads gave one pilot-sized solve
/// little: eikonal_regularised_2d at ε = 2⁻³ ran 0.9–1.1× faster on two threads than on one
/// at 9 409 and 37 249 points, 1.3–1.6× at 148 225 and 1.5× at 591 361 (AMD EPYC, two cores,
/// 2026-12-23). Side by side beats that while two threads give less than ≈ 1.8× (in 2-D the
/// three pilots cost about 1 : 1.4 : 2); above this size, where they may scale better and
/// three grids at once take more memory, the pilots run one after another.
pub const SIDE_BY_SIDE_POINTS: usize = 1 << 18;

/// Whether solves of `p` at the spacings `hs` run side by side ([`SIDE_BY_SIDE_POINTS`]):
/// with several threads, in 1-D always (one solve uses two threads poorly there, as the sweep
/// finds), in more dimensions when every grid is small.
fn side_by_side(p: &Problem, hs: &[f64], jobs: usize) -> bool {
    jobs > 1
        && (p.dim == 1
            || hs
                .iter()
                .all(|&h| p.grid(h).is_ok_and(|g| g.len() <= SIDE_BY_SIDE_POINTS)))
}

/// `f(0, o)`, …, `f(n − 1, o)` for `n` solves of `p` at the spacings `hs`: side by side, each
/// with `o` = `options` on one thread, where [`side_by_side`] says so; else one after another
/// with `o` = `options`. The results in the indices' order.
fn small_solves<R: Send>(
    p: &Problem,
    hs: &[f64],
    options: &SolveOptions,
    n: usize,
    f: impl Fn(usize, &SolveOptions) -> R + Sync,
) -> Vec<R> {
    let jobs = options.threads.unwrap_or_else(rayon::current_num_threads);
    if !side_by_side(p, hs, jobs) {
        return (0..n).map(|k| f(k, options)).collect();
    }
    let one = SolveOptions {
        threads: Some(1),
        ..options.clone()
    };
    crate::solve::side_by_side(jobs, n, |k| f(k, &one))
}

/// The reference companion of a run: the stencil corrected to reproduce polynomials of
/// degree < `reproduce`, at (k·h, ε).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Reference {
    k: f64,
    reproduce: usize,
}

/// The reproduction degrees a plain run's reference companion tries, best first: two above
/// the kernel's order, then the order itself (module docs).
pub fn reference_degrees(order: usize) -> [usize; 2] {
    [order + 2, order.max(2)]
}

/// The eps/h of a reference companion, (k·h, ε): k is the largest power of two that leaves it
/// at least this (and 2 at least); below it the estimate is not vouched for.
pub const MIN_REFERENCE_RATIO: f64 = 4.0;

/// The grid of a companion at (`hc`, `ec`), or why it cannot be solved there.
fn companion_grid(run: &RunResult, hc: f64, ec: f64) -> Result<Grid, String> {
    let p = run.problem;
    let cgrid = p.grid(hc).map_err(|_| {
        format!(
            "a companion grid with h = {hc} does not fit the box (a periodic axis's length must be a multiple of it)"
        )
    })?;
    if cgrid.shape().iter().any(|&s| s < 4) {
        return Err(format!(
            "the companion grid h = {hc} has fewer than 4 points on an axis"
        ));
    }
    let m = crate::stencil::Stencil::half_width_for(run.disc.kernel.support() * ec, hc);
    if (0..p.dim).any(|d| cgrid.periodic(d) && 2 * m + 1 > cgrid.shape()[d]) {
        return Err(format!(
            "the companion stencil (2m + 1 = {}) at h = {hc}, eps = {ec} is wider than its periodic axis",
            2 * m + 1
        ));
    }
    Ok(cgrid)
}

/// Companions' (h, ε) with their grids.
type Companions = Vec<(f64, f64, Grid)>;

/// The companions at `factors` × (`hb`, `eb`) with their grids ([`companion_grid`]), or why
/// one cannot be solved.
fn path_grids(run: &RunResult, hb: f64, eb: f64, factors: &[f64]) -> Result<Companions, String> {
    factors
        .iter()
        .map(|&f| companion_grid(run, f * hb, f * eb).map(|g| (f * hb, f * eb, g)))
        .collect()
}

/// The reference of a run at (h, ε): the largest k (a power of two, at least `min_k`) with
/// eps/(k·h) ≥ [`MIN_REFERENCE_RATIO`] whose companions' grids exist, with the first of
/// `degrees` whose corrected stencil exists at (k·h, ε); smaller k where none does. With it,
/// the reference and its path companions at 2k·h and 4k·h, and their grids.
fn choose_reference(
    run: &RunResult,
    h: f64,
    eps: f64,
    degrees: &[usize],
    min_k: f64,
) -> Result<(Reference, Companions), String> {
    let ratio = eps / h;
    let mut k = 2.0f64;
    while ratio / (2.0 * k) >= MIN_REFERENCE_RATIO {
        k *= 2.0;
    }
    let mut why = None;
    while k >= min_k {
        match path_grids(run, k * h, eps, &[1.0, 2.0, 4.0]) {
            Err(e) => why = why.or(Some(e)),
            Ok(at) => {
                for &reproduce in degrees {
                    if crate::stencil::Stencil::build(&run.disc.kernel, k * h, eps, reproduce).is_ok() {
                        return Ok((Reference { k, reproduce }, at));
                    }
                }
                why = why.or(Some(format!(
                    "at eps/h = {:.2} no corrected stencil exists (too few taps for its moment conditions, or an \
                     ill-conditioned system); a larger eps/h has one",
                    eps / (k * h)
                )));
            }
        }
        k /= 2.0;
    }
    Err(format!(
        "no estimate at eps/h = {ratio:.2}: it needs a reference companion with a corrected stencil at (2h, ε) or \
         coarser, and {}",
        why.unwrap_or_default()
    ))
}

/// Estimate the run's `linf_error_final` from companion solves (module docs).
pub fn estimate(run: &RunResult) -> ErrorEstimate {
    let started = std::time::Instant::now();
    if run.options.initial.is_some() {
        return ErrorEstimate::unavailable("the run started from given coefficients, which the companions do not have");
    }
    let p = run.problem;
    let (h, eps) = (run.disc.h, run.disc.eps);
    let Ok(grid) = p.grid(h) else {
        return ErrorEstimate::unavailable("the run's grid could not be built");
    };
    if grid.len() != run.recon.len() {
        return ErrorEstimate::unavailable("the run's final reconstruction is missing");
    }
    let reproducing = run.disc.reproduce > 0;
    // The base of the Richardson path: the run itself (a reproducing run), or the reference
    // companion (a plain run), whose difference from the run is measured at its points.
    // The companions (reference first, where there is one) with their grids.
    let chosen = if reproducing {
        // A reference two degrees above the run's where one exists at 4h or coarser in 1-D (at
        // 2h it would cost about 45 % of the run), 2h in more dimensions; else the run is its
        // own base.
        let min_k = if p.dim == 1 { 4.0 } else { 2.0 };
        choose_reference(run, h, eps, &[run.disc.reproduce + 2], min_k).ok()
    } else {
        match choose_reference(run, h, eps, &reference_degrees(run.order), 2.0) {
            Ok(r) => Some(r),
            Err(e) => return ErrorEstimate::unavailable(e),
        }
    };
    let (reference, lambda, path_reproduce, at) = match chosen {
        Some((r, at)) => (Some(r), 2.0, r.reproduce, at),
        None => {
            let lambda = path_lambda(p.dim);
            match path_grids(run, h, eps, &[lambda, 2.0 * lambda]) {
                Ok(at) => (None, lambda, run.disc.reproduce, at),
                Err(e) => return ErrorEstimate::unavailable(e),
            }
        }
    };
    let q = model_reproducing_order(path_reproduce);
    let (hb, eb) = (reference.map_or(1.0, |r| r.k) * h, eps);
    // The companions at once where their grids are small; the same solves either way.
    let hs: Vec<f64> = at.iter().map(|c| c.0).collect();
    let solved = small_solves(p, &hs, run.options, at.len(), |k, options| {
        let t0 = std::time::Instant::now();
        let r = solve_with(p, run.disc, path_reproduce, options, at[k].0, at[k].1, false);
        (r, t0.elapsed().as_secs_f64())
    });
    let mut companions = Vec::new();
    let mut finals = Vec::new();
    for ((hc, ec, cgrid), (solved, seconds)) in at.iter().zip(solved) {
        let (csol, recon) = match solved {
            Ok(r) => r,
            Err(e) => {
                return ErrorEstimate::unavailable(format!("the companion solve at h = {hc}, eps = {ec} failed: {e}"))
            }
        };
        let Some(d) = max_difference(&grid, run.recon, cgrid, &recon) else {
            return ErrorEstimate::unavailable(format!("the companion grid h = {hc} does not nest in the run's grid"));
        };
        companions.push(Companion {
            h: *hc,
            eps: *ec,
            reproduce: path_reproduce,
            max_difference: d,
            wall_seconds: seconds,
            work: work_of(&csol),
        });
        finals.push(recon);
    }
    // The base's values and grid, and the two path companions'.
    let off = usize::from(reference.is_some());
    let (base_grid, base): (&Grid, &[f64]) = match reference {
        Some(_) => (&at[0].2, &finals[0]),
        None => (&grid, run.recon),
    };
    let (g1, g2) = (&at[off].2, &at[off + 1].2);
    let (f1, f2) = (&finals[off], &finals[off + 1]);
    let (Some(d1), Some(d2)) = (
        max_difference(base_grid, base, g1, f1),
        max_difference(base_grid, base, g2, f2),
    ) else {
        return ErrorEstimate::unavailable("the companion grids do not nest in the base's grid");
    };
    let observed = if d1 > 0.0 {
        observed_exponent(lambda, d2 / d1)
    } else {
        None
    };
    // The path's companions, at 2λ and 4λ times the base's h, are often short of the
    // asymptotic range: their observed order sits below the model's (4.3 against 6 for a
    // reproducing stencil on transport_periodic_1d at h = 2⁻⁸), and the model's order then
    // promises too much. The value uses the observed order clamped to [q/2, q]; it is vouched
    // for when that moves it by at most VOUCH_FACTOR from the model's.
    let q_value = observed.map_or(q, |qo| qo.clamp(0.5 * q, q));
    // At the points of the first path companion: the base's error extrapolated from it, plus
    // (a plain run) the run's measured difference from the reference.
    let at_points = |exponent: f64| -> Option<f64> {
        let mut worst = 0.0f64;
        for (j, &v1) in f1.iter().enumerate() {
            let ib = nested_index(base_grid, g1, j)?;
            let mut e = (v1 - base[ib]) / (lambda.powf(exponent) - 1.0);
            if reference.is_some() {
                e += run.recon[nested_index(&grid, g1, j)?] - base[ib];
            }
            if e.is_nan() {
                return None;
            }
            worst = worst.max(e.abs());
        }
        Some(worst)
    };
    let (Some(value), Some(value_model)) = (at_points(q_value), at_points(q)) else {
        return ErrorEstimate::unavailable("the companions' values are not finite at a shared point");
    };
    let value_observed = observed.and_then(at_points);
    let reference_difference = reference.map(|_| companions[0].max_difference);
    let base_ratio = eb / hb;
    let note = match value_observed {
        _ if reference.is_some() && base_ratio < MIN_REFERENCE_RATIO => Some(format!(
            "the reference companion has eps/h = {base_ratio:.2}, below {MIN_REFERENCE_RATIO}: too few points per \
             kernel width to be in the asymptotic range (use a larger eps/h)"
        )),
        None => Some(format!(
            "the companions do not grow apart as a power of the path factor (differences {d1:.2e} at {lambda}×, \
             {d2:.2e} at {}× the base's h): not in the asymptotic range",
            2.0 * lambda
        )),
        Some(vo) if vo > VOUCH_FACTOR * value_model || vo < value_model / VOUCH_FACTOR => Some(format!(
            "the companions' observed exponent {:.2} is far from the model's {q:.2} (it would give {vo:.2e}): \
             outside the asymptotic range",
            observed.unwrap_or(f64::NAN)
        )),
        // A run that is its own base is extrapolated whole, by λ^q − 1 from companions at λh
        // and 2λh: an error term of lower order (the time stepping's, or one the data's
        // smoothness limits) that is small there is most of the error at the run, and the
        // companions cannot see it (burgers.kpde, reproduce = 6 at h = 2⁻¹⁰, eps/h = 4: 0.05×
        // the truth, the exponent observed 5.9 against 6).
        Some(_) if reference.is_none() && lambda.powf(q_value) - 1.0 > MAX_EXTRAPOLATION => Some(format!(
            "the companions at {lambda}h and {}h are far from the run: their difference is divided by {:.0} to \
             reach it, and an error term of lower order than {q_value:.2} would be missed",
            2.0 * lambda,
            lambda.powf(q_value) - 1.0
        )),
        Some(_) => None,
    };
    let seconds = started.elapsed().as_secs_f64();
    let companion_work: f64 = companions.iter().map(|c| c.work).sum();
    ErrorEstimate {
        value: Some(value),
        method: if reference.is_none() {
            METHOD_REPRODUCING
        } else {
            METHOD
        }
        .into(),
        vouched: note.is_none(),
        note,
        lambda,
        model_exponent: q,
        observed_exponent: observed,
        value_observed_exponent: value_observed,
        reference_difference,
        companions,
        run_h: h,
        seconds,
        share_of_run: if run.wall_seconds > 0.0 {
            seconds / run.wall_seconds
        } else {
            0.0
        },
        work_share: if run.work > 0.0 { companion_work / run.work } else { 0.0 },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_observed_exponent_inverts_the_power_law() {
        for lambda in [2.0f64, 4.0] {
            for q in [0.5, 1.0, 1.75, 3.0] {
                let ratio = ((2.0 * lambda).powf(q) - 1.0) / (lambda.powf(q) - 1.0);
                let got = observed_exponent(lambda, ratio).unwrap();
                assert!((got - q).abs() < 1e-9, "λ {lambda} q {q}: {got}");
            }
            // Differences that shrink towards the coarser companion fit no power law.
            assert_eq!(observed_exponent(lambda, 0.9), None);
        }
    }

    #[test]
    fn the_path_factor_keeps_the_companions_cheap() {
        assert_eq!(path_lambda(1), 4.0);
        assert_eq!(path_lambda(2), 2.0);
        assert_eq!(path_lambda(3), 2.0);
    }

    #[test]
    fn differences_are_taken_at_the_shared_points() {
        let fine = Grid::new(&[-1.0], &[1.0], 0.25).unwrap();
        let coarse = Grid::new(&[-1.0], &[1.0], 0.5).unwrap();
        let fv: Vec<f64> = (0..fine.len()).map(|i| fine.coord(0, i)).collect();
        let mut cv: Vec<f64> = (0..coarse.len()).map(|i| coarse.coord(0, i)).collect();
        assert_eq!(max_difference(&fine, &fv, &coarse, &cv), Some(0.0));
        cv[1] += 0.125;
        assert_eq!(max_difference(&fine, &fv, &coarse, &cv), Some(0.125));
        let odd = Grid::new(&[-1.0], &[1.0], 0.3).unwrap();
        assert_eq!(max_difference(&fine, &fv, &odd, &vec![0.0; odd.len()]), None);
    }
}
