//! `--tol`: pilot solves on a coarse lattice fit the error model's constants, and the
//! (h, ε) with the least predicted cost whose predicted error meets the tolerance is chosen.
//!
//! For a file with the plain kernel, the reproducing stencils of [`reproducing_candidates`]
//! are planned beside it from their own pilots ([`super::plan_reproducing`]), and the kind
//! with the least predicted time wins; a file that sets `[kernel] reproduce` is planned with
//! its own P and eps/h only. What follows is the plain kernel's plan.
//!
//! The lattice: level s has h = h₀·2^s and three scales ε = ε₀·2^{s/2}·{2^{-1/2}, 1, 2^{1/2}}
//! around the estimate's path through the file's (h₀, ε₀). Levels are solved from coarse to
//! fine. After each, the constants C₁, C₂ of C₁ ε^a + C₂ h^b / ε^c are fitted to the
//! pilots of the last two levels, with the exponents held (a from the kernel's order as
//! in [`super::model_a`] less 0.3, which gives the paper's 3.2 for order 4; b = 3.8 and
//! c = 4.4 from the paper's fit) and bounded as [`constrain`] says (among the bounds, the
//! h-term as pairs of pilots at one ε measure it in their final \[ρ\], [`measured_pairs`]),
//! and the cheapest (h, ε) meeting the tolerance under that model is found. The next, finer level is solved only while it would cost at most an
//! eighth of that choice: the pilots stay a small share of the run and the last step of
//! extrapolation stays short.
//!
//! A level's three pilots run side by side, one thread each, where their grids are small
//! ([`super::SIDE_BY_SIDE_POINTS`]); they are the same solves either way, so the plan is too.
//!
//! A pilot's error is its exact error when the problem has an exact solution, else the
//! companion estimate of [`super::estimate`]. Cost is counted in the cost model's units
//! (grid points × the cheaper engine's work per point × right-hand sides) and turned into
//! seconds by the pilots' own measured rate.

use super::fit::{fit_c1, fit_constants, ErrorFit};
use super::{estimate, solve_at, RunResult};
use crate::integrate::TimeStep;
use crate::problem::Problem;
use crate::rhs::Discretisation;
use crate::solve::SolveOptions;
use crate::stencil::{cost, Stencil};
use serde::Serialize;

/// The paper's exponents b and c of the h-term (§6, series A).
pub const PAPER_B: f64 = 3.8;
/// See [`PAPER_B`].
pub const PAPER_C: f64 = 4.4;
/// The smallest eps/h a choice may have (unless the file's own is smaller).
pub const MIN_RATIO: f64 = 8.0;
/// Levels of pilots at most.
pub const MAX_LEVELS: usize = 8;
/// A finer pilot level is solved only while it costs at most this share of the choice.
pub const PILOT_SHARE: f64 = 1.0 / 8.0;

/// What to plan for.
pub struct PlanRequest<'a> {
    /// The problem.
    pub problem: &'a Problem,
    /// The file's discretisation (its kernel, h₀ and ε₀ anchor the lattice).
    pub disc: &'a Discretisation,
    /// The solver options of the run (the pilots use them).
    pub options: &'a SolveOptions,
    /// The kernel's order.
    pub order: usize,
    /// The tolerance on linf_error_final.
    pub tol: f64,
    /// Whether a run at (h, ε) fits the resource limits: no finer pilots are solved once
    /// the choice does not.
    pub fits: &'a (dyn Fn(f64, f64) -> bool + Sync),
}

impl<'a> PlanRequest<'a> {
    /// The request for a loaded problem file: its problem, kernel order and (in `disc`) its
    /// discretisation.
    pub fn of(
        loaded: &'a crate::problem::load::Loaded,
        disc: &'a Discretisation,
        options: &'a SolveOptions,
        tol: f64,
        fits: &'a (dyn Fn(f64, f64) -> bool + Sync),
    ) -> PlanRequest<'a> {
        PlanRequest {
            problem: &loaded.problem,
            disc,
            options,
            order: loaded.kernel_settings.order,
            tol,
            fits,
        }
    }
}

/// The shortest side of the problem's box.
pub(super) fn shortest_side(p: &Problem) -> f64 {
    (0..p.dim)
        .map(|d| p.upper[d] - p.lower[d])
        .fold(f64::INFINITY, f64::min)
}

/// One pilot solve.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Pilot {
    /// Its kernel kind (0: plain, else P of the reproducing stencil).
    pub reproduce: usize,
    /// Its h.
    pub h: f64,
    /// Its ε.
    pub eps: f64,
    /// Its linf_error_final (exact, or estimated).
    pub error: f64,
    /// "exact" or "estimated".
    pub error_source: &'static str,
    /// Seconds of the solve (set-up included, and its estimate's companions), on one thread
    /// when its level ran side by side ([`super::SIDE_BY_SIDE_POINTS`]).
    pub seconds: f64,
    /// Seconds of its time loop alone.
    pub loop_seconds: f64,
    /// The cost model's units of the solve.
    pub units: f64,
}

/// The fitted model the choice was made with.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PlanModel {
    /// C₁.
    pub c1: f64,
    /// a (held).
    pub a: f64,
    /// C₂.
    pub c2: f64,
    /// b (held).
    pub b: f64,
    /// c (held).
    pub c: f64,
    /// Root mean square of ln(error / model) over the pilots fitted.
    pub rms_log_residual: f64,
    /// The pilots fitted (the last two levels).
    pub fitted_pilots: usize,
    /// The h-term's constant as the fitted pilots' same-ε pairs measured it (the largest
    /// difference of their final \[ρ\], scaled by the model), when they could: at least two
    /// pairs at eps/h ≥ 8, their constants not growing towards the smaller ε. C₂ is at most
    /// this.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measured_c2: Option<f64>,
}

/// The choice for a tolerance.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Plan {
    /// The tolerance.
    pub tol: f64,
    /// Chosen h.
    pub h: f64,
    /// Chosen ε.
    pub eps: f64,
    /// The step the run will take (None: chosen by the stable-step rule as it goes).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dt: Option<f64>,
    /// The model's error at the choice.
    pub predicted_error: f64,
    /// The predicted seconds of the run's time loop.
    pub predicted_seconds: f64,
    /// The model.
    pub model: PlanModel,
    /// The kernel kind chosen: 0 for the plain kernel, else P of the reproducing stencil
    /// ([`super::plan_reproducing`]).
    pub reproduce: usize,
    /// Every pilot, coarse to fine (of every kernel kind tried, the chosen one's last).
    pub pilots: Vec<Pilot>,
    /// Seconds of all pilots (wall time: a level's pilots may run side by side, so this is
    /// less than the sum of their `seconds`).
    pub pilot_seconds: f64,
}

/// Why there is no plan.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The tolerance is not a positive finite number.
    #[error("--tol {0}: expected a positive finite number (the L∞ error of [ρ] at t_end to reach)")]
    BadTolerance(f64),
    /// Too few pilots could be solved.
    #[error("the pilot solves gave too few usable errors to fit the error model ({0})")]
    NoPilots(String),
    /// The model cannot meet the tolerance within the grids considered.
    #[error(
        "no (h, eps) with h ≥ 2^-20 × the box width and eps/h ≤ 1024 meets --tol {tol:e} under the fitted model \
         {c1:.3e}·eps^{a} + {c2:.3e}·h^{b}/eps^{c}"
    )]
    Unreachable {
        /// The tolerance.
        tol: f64,
        /// C₁.
        c1: f64,
        /// a.
        a: f64,
        /// C₂.
        c2: f64,
        /// b.
        b: f64,
        /// c.
        c: f64,
    },
}

/// The cost model's units of a solve at (h, ε); None when the grid cannot be built.
pub(super) fn units(req: &PlanRequest, h: f64, eps: f64, dt_over_eps: f64) -> Option<f64> {
    let p = req.problem;
    let grid = p.grid(h).ok()?;
    let dim = p.dim;
    let m = Stencil::half_width_for(req.disc.kernel.support() * eps, h);
    // The stencil's offsets inside the support ball, half of them as (k, −k) pairs.
    let ball = [1.0, std::f64::consts::PI / 4.0, std::f64::consts::PI / 6.0][dim - 1];
    let pairs = (((2 * m + 1) as f64).powi(dim as i32) * ball / 2.0).max(1.0) as usize;
    let direct = cost::direct_units(grid.len(), pairs, dim) * req.options.direct_over_fft;
    let fft = cost::fft_grid_units(grid.shape(), |d| grid.periodic(d), m, dim + 1);
    let dt = match req.options.time_step {
        TimeStep::Fixed(dt) => dt,
        TimeStep::EpsFraction(c) => c * eps,
        _ => dt_over_eps * eps,
    };
    let rhs = (p.t_end / dt).ceil() * req.options.tableau.stages() as f64;
    Some(direct.min(fft) * rhs)
}

/// Solve the pilot (h, ε) with `options` (the run's, perhaps on fewer threads) and measure or
/// estimate its error; with its step over ε and its final \[ρ\] (for [`measured_pairs`]).
fn pilot(req: &PlanRequest, options: &SolveOptions, h: f64, eps: f64) -> Option<(Pilot, f64, Vec<f64>)> {
    let exact = req.problem.exact.is_some();
    let t0 = std::time::Instant::now();
    let (sol, recon) = solve_at(req.problem, req.disc, options, h, eps, exact).ok()?;
    let (error, source) = if exact {
        (sol.errors.as_ref()?.linf_error_final, "exact")
    } else {
        let disc = Discretisation {
            kernel: req.disc.kernel.clone(),
            h,
            eps,
            reproduce: req.disc.reproduce,
        };
        let e = estimate(&RunResult {
            problem: req.problem,
            disc: &disc,
            options,
            order: req.order,
            recon: &recon,
            wall_seconds: sol.wall_seconds,
            work: super::work_of(&sol),
        });
        (e.value?, "estimated")
    };
    if !(error.is_finite() && error > 0.0) {
        return None;
    }
    let dt_over_eps = sol.dt / eps;
    let u = units(req, h, eps, dt_over_eps)?;
    Some((
        Pilot {
            reproduce: 0,
            h,
            eps,
            error,
            error_source: source,
            seconds: t0.elapsed().as_secs_f64(),
            loop_seconds: sol.wall_seconds,
            units: u,
        },
        dt_over_eps,
        recon,
    ))
}

/// The cheapest (h, ε) under `fit` with a predicted error ≤ `tol`: (h, ε, units, error).
fn cheapest(req: &PlanRequest, fit: &ErrorFit, dt_over_eps: f64) -> Option<(f64, f64, f64, f64)> {
    let p = req.problem;
    let width = shortest_side(p);
    let e0 = req.disc.eps;
    let min_ratio = (e0 / req.disc.h).min(MIN_RATIO);
    let mut best: Option<(f64, f64, f64, f64)> = None;
    // ε over 2^-12 … 2^8 of the file's, in steps of 2^(1/16).
    for k in -192..=128 {
        let eps = e0 * 2f64.powf(k as f64 / 16.0);
        let room = req.tol - fit.c1 * eps.powf(fit.a);
        if room <= 0.0 {
            continue;
        }
        let mut h = (room * eps.powf(fit.c) / fit.c2).powf(1.0 / fit.b);
        // eps/h at least 8 (or the file's own ratio if that is smaller), the paper's
        // smallest: below it the h-term grows far faster than the model says.
        h = h.min(eps / min_ratio);
        if eps / h > 1024.0 || h < width * 2f64.powi(-20) || h > width / 8.0 {
            continue;
        }
        let h = fit_grid(p, h).unwrap_or(h);
        let Some(u) = units(req, h, eps, dt_over_eps) else {
            continue;
        };
        if best.is_none_or(|b| u < b.2) {
            best = Some((h, eps, u, fit.eval(h, eps)));
        }
    }
    best
}

/// The largest h ≤ `h` whose grid the box takes with the estimate's companions: on periodic
/// axes a period of a multiple of 8 points (companions up to 8h: a reproducing run's, and a
/// plain run's reference at 2h with its path), 32 in 1-D (a plain run's reference at 4h or
/// 8h, whose path reaches 32h; with 8 it would fall back to 2h, which costs 1-D runs about
/// 45 % more).
pub(super) fn fit_grid(p: &Problem, h: f64) -> Option<f64> {
    let periodic: Vec<usize> = (0..p.dim)
        .filter(|&d| p.boundary[d] == crate::grid::Boundary::Periodic)
        .collect();
    let &d = periodic.first()?;
    let len = p.upper[d] - p.lower[d];
    let multiple = if p.dim == 1 { 32.0 } else { 8.0 };
    let n = ((len / h / multiple).ceil() * multiple).max(multiple);
    let h = len / n;
    // Every periodic axis must take it.
    periodic
        .iter()
        .all(|&e| crate::grid::period_points(p.lower[e], p.upper[e], h).is_ok())
        .then_some(h)
}

/// How much of a pilot's error a change of h at one ε may hide beside the h-term (the
/// errors are maxima over grids that differ, so they are not exactly additive): 10 %, twice
/// the largest spread seen between same-ε pilots whose h-term is otherwise invisible
/// (eikonal_2d, 4.8 %).
pub const PAIR_SLACK: f64 = 0.1;

/// Whether two pilots' ε are the same lattice point (they are computed alike, so equal up
/// to rounding).
fn same_eps(e1: f64, e2: f64) -> bool {
    (e1 - e2).abs() <= 1e-12 * e1
}

/// The largest C₂ that the pilots' pairs at one ε allow, if they agree on it: between two
/// pilots at the same ε the ε-term cancels, so their errors differ by the h-term's change,
/// C₂ ε^−c (h₁^b − h₂^b) for h₁ > h₂. A pair whose errors differ by Δ puts C₂ between
/// (Δ ∓ s)·ε^c/(h₁^b − h₂^b), with s the slack, [`PAIR_SLACK`] of its larger error. The cap
/// is the smallest upper end over all pairs; `None` without pairs, or when some pair's lower
/// end exceeds it (the pairs contradict each other under the model: outside its range, as
/// for pilots at eps/h < 8, they say nothing about C₂ that can be trusted).
pub fn h_term_cap(data: &[(f64, f64, f64)], b: f64, c: f64) -> Option<f64> {
    let (mut cap, mut need) = (f64::INFINITY, 0.0f64);
    for (i, &(h1, e1, err1)) in data.iter().enumerate() {
        for &(h2, e2, err2) in &data[i + 1..] {
            if !same_eps(e1, e2) || h1 == h2 {
                continue;
            }
            let (hc, hf) = (h1.max(h2), h1.min(h2));
            let per = e1.powf(c) / (hc.powf(b) - hf.powf(b));
            let (delta, slack) = ((err1 - err2).abs(), PAIR_SLACK * err1.max(err2));
            cap = cap.min((delta + slack) * per);
            need = need.max((delta - slack) * per);
        }
    }
    (cap.is_finite() && need <= cap).then_some(cap)
}

/// The h-term as pilots at one ε measure it: for each pair of fitted pilots (indices
/// `fitted` into `pilots` and `recons`) at the same ε and h₁ = 2h₂, the coarser one at
/// eps/h ≥ [`MIN_RATIO`] (the range the choice keeps to), (ε, D ε^c/(h₁^b − h₂^b)) with D the
/// largest difference of their final \[ρ\] at the coarse grid's points. The ε-term is the
/// same function for both, so D is the change of the h-term alone, as a maximum over the
/// grid: unlike the difference of the two errors ([`h_term_cap`]), which are maxima taken
/// where the larger ε-term is and may hide an h-term elsewhere, it needs no slack. Pairs
/// whose grids do not nest are left out.
pub fn measured_pairs(
    p: &Problem,
    pilots: &[Pilot],
    recons: &[Vec<f64>],
    fitted: &[usize],
    b: f64,
    c: f64,
) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for &i in fitted {
        for &j in fitted {
            let (pi, pj) = (&pilots[i], &pilots[j]);
            if !(same_eps(pi.eps, pj.eps)
                && (pi.h / pj.h - 2.0).abs() < 1e-9
                && pi.eps / pi.h >= MIN_RATIO * (1.0 - 1e-12))
            {
                continue;
            }
            let (Ok(coarse), Ok(fine)) = (p.grid(pi.h), p.grid(pj.h)) else {
                continue;
            };
            let Some(d) = super::max_difference(&fine, &recons[j], &coarse, &recons[i]) else {
                continue;
            };
            out.push((pi.eps, d * pi.eps.powf(c) / (pi.h.powf(b) - pj.h.powf(b))));
        }
    }
    out
}

/// The cap on C₂ that [`measured_pairs`] give: the largest of their constants, when there
/// are at least two and they do not grow towards the smaller ε (ordered by ε, each at most
/// the next). The choice lies at a smaller ε than the pilots; a constant that grows as ε
/// shrinks says the h-term steepens faster than ε^−c there (burgers.kpde at 1e-5: 0.41 at
/// ε = 2⁻⁵·√2, 0.79 at 2⁻⁶, and 5.3 at 2⁻⁷ for pilots finer still), and the largest measured
/// would understate it at the choice. One pair cannot show the trend. None then: the other
/// bounds decide.
pub fn measured_cap(pairs: &[(f64, f64)]) -> Option<f64> {
    if pairs.len() < 2 || pairs.iter().any(|&(_, k)| !(k.is_finite() && k > 0.0)) {
        return None;
    }
    let mut sorted = pairs.to_vec();
    sorted.sort_by(|x, y| x.0.total_cmp(&y.0));
    let rising = sorted.windows(2).all(|w| w[0].1 <= w[1].1);
    rising.then(|| sorted.iter().map(|x| x.1).fold(0.0, f64::max))
}

/// The largest C₁ the pilots allow: under the model both terms are non-negative, so at every
/// pilot the ε-term alone is at most its error, C₁ ≤ e_i/ε_i^a, up to [`PAIR_SLACK`] (the
/// errors are maxima over differing grids, not exactly additive). A fit above it was
/// lifted by pilots whose error grows faster than ε^a: at ε large beside the solution's
/// features, before the asymptotic range (eikonal_regularised_2d: slopes 4.2–5.9 at h =
/// 2⁻⁵, against a = 3.2). Extrapolated below the pilots that C₁ overstates the ε-term, and
/// the choice buys an ε smaller than needed.
pub fn eps_term_cap(data: &[(f64, f64, f64)], a: f64) -> f64 {
    (1.0 + PAIR_SLACK) * eps_bound(data, a)
}

/// The largest C₁ at which the whole model, with C₂ = `c2`, exceeds no pilot's error by more
/// than [`PAIR_SLACK`]: min_i ((1 + s)e_i − C₂h_i^b/ε_i^c)/ε_i^a. With C₂ at its floor the
/// model would otherwise predict up to 1.6 times the error of the pilot that bounds both
/// constants (C₁ at its cap, 1.1 of that error, plus C₂'s floor, 0.5 of it), an
/// overstatement the choice pays for with an ε smaller than needed. May be negative (C₂
/// alone exceeds some error); [`constrain`] keeps C₁ at its floor then.
pub fn model_cap(data: &[(f64, f64, f64)], a: f64, c2: f64, b: f64, c: f64) -> f64 {
    data.iter()
        .map(|&(h, e, err)| ((1.0 + PAIR_SLACK) * err - c2 * h.powf(b) / e.powf(c)) / e.powf(a))
        .fold(f64::INFINITY, f64::min)
}

/// min_i e_i/ε_i^a: the C₁ at which the ε-term alone equals the error of the pilot where it
/// is relatively largest.
fn eps_bound(data: &[(f64, f64, f64)], a: f64) -> f64 {
    data.iter()
        .map(|&(_, e, err)| err / e.powf(a))
        .fold(f64::INFINITY, f64::min)
}

/// The constants the choice is made with, from the pilots' fit `fit` to `data`:
///
/// * A term the pilots do not resolve (every error explained by the other) fits to nothing
///   and would look free. Each constant is kept at least at half the largest value the
///   pilots allow (where its term alone would equal the smallest error), so an unseen term
///   is assumed as large as the data permit, within a factor 2.
/// * But where pilots at the same ε see the h-term directly, in their errors
///   ([`h_term_cap`]) or in their \[ρ\] (`measured`, [`measured_cap`]), C₂ is at most what
///   they allow, and C₁ is refitted with it: with the exponents held, pilots whose ε-slope
///   differs from a (outside the asymptotic range) otherwise push the difference into C₂
///   (eikonal_2d at 1e-3: 4.4 against the pairs' 1.4).
/// * And C₁ is at most [`model_cap`]: with C₂ as the steps above left it, the whole model
///   exceeds no pilot's error by more than the slack (so neither does the ε-term alone,
///   [`eps_term_cap`]). C₂ is not refitted when this cap binds; the pilots that lifted C₁
///   lie outside the range where the model holds, and a refit would push their misfit into
///   C₂ instead (eikonal_regularised_2d at 1e-3: C₂ 0.35 → 0.74). The cap never takes C₁
///   below its floor, so the floors' guarantee (each term at least half what the pilots
///   allow) holds as before; what it removes is a model that overstates the pilots it was
///   fitted to.
pub fn constrain(
    mut fit: ErrorFit,
    data: &[(f64, f64, f64)],
    a: f64,
    b: f64,
    c: f64,
    measured: Option<f64>,
) -> ErrorFit {
    let bound1 = eps_bound(data, a);
    let bound2 = data
        .iter()
        .map(|&(h, e, err)| err * e.powf(c) / h.powf(b))
        .fold(f64::INFINITY, f64::min);
    fit.c1 = fit.c1.max(0.5 * bound1);
    fit.c2 = fit.c2.max(0.5 * bound2);
    // The tighter of the two caps on C₂: from the pairs' errors, and as the pairs' [ρ]
    // measured it.
    if let Some(cap) = [h_term_cap(data, b, c), measured]
        .into_iter()
        .flatten()
        .reduce(f64::min)
    {
        if cap < fit.c2 {
            if let Some(refit) = fit_c1(data, a, cap, b, c) {
                fit = ErrorFit {
                    c1: refit.c1.max(0.5 * bound1),
                    ..refit
                };
            }
        }
    }
    // Neither the ε-term nor the whole model exceeds a pilot's error (but C₁ stays at
    // least at its floor).
    let cap = model_cap(data, a, fit.c2, b, c).max(0.5 * bound1);
    // The ε-term alone then exceeds no pilot's error either (C₂ is non-negative).
    debug_assert!(cap <= eps_term_cap(data, a) * (1.0 + 1e-12));
    fit.c1 = fit.c1.min(cap);
    fit
}

/// Plan a run meeting `req.tol` (module docs).
pub fn plan(req: &PlanRequest) -> Result<Plan, PlanError> {
    let (h0, e0) = (req.disc.h, req.disc.eps);
    if req.disc.reproduce > 0 {
        // The file chose its reproducing stencil: plan along its eps/h.
        return super::plan_reproducing::plan_reproducing(req, req.disc.reproduce, e0 / h0);
    }
    let started = std::time::Instant::now();
    let plain = plan_plain(req);
    if matches!(plain, Err(PlanError::BadTolerance(_))) {
        return plain;
    }
    // The reproducing stencils that do well in this dimension (BENCHMARKS.md, issue 43), each
    // planned from its own cheap pilots; the least predicted time of the run wins.
    let mut plans: Vec<Plan> = Vec::new();
    let plain_error = match plain {
        Ok(p) => {
            plans.push(p);
            None
        }
        Err(e) => Some(e),
    };
    for &(p, ratio) in reproducing_candidates(req.problem.dim) {
        if let Ok(c) = super::plan_reproducing::plan_reproducing(req, p, ratio) {
            plans.push(c);
        }
    }
    let Some(i) = (0..plans.len()).min_by(|&a, &b| plans[a].predicted_seconds.total_cmp(&plans[b].predicted_seconds))
    else {
        return Err(plain_error.unwrap_or_else(|| PlanError::NoPilots("no kernel kind could be planned".into())));
    };
    let mut chosen = plans.remove(i);
    // Every pilot solved counts: the other kinds' first, the chosen plan's last.
    let mut pilots: Vec<Pilot> = plans.into_iter().flat_map(|p| p.pilots).collect();
    pilots.append(&mut chosen.pilots);
    chosen.pilots = pilots;
    chosen.pilot_seconds = started.elapsed().as_secs_f64();
    Ok(chosen)
}

/// The reproducing stencils `--tol` considers beside the plain kernel, as (P, eps/h): the
/// cheapest at equal error on the smooth HJ and transport tests (BENCHMARKS.md, issue 43).
pub fn reproducing_candidates(dim: usize) -> &'static [(usize, f64)] {
    match dim {
        1 => &[(6, 4.0)],
        2 => &[(5, 3.0), (6, 3.2)],
        _ => &[(4, 3.0)],
    }
}

/// The plan with the plain kernel (module docs).
fn plan_plain(req: &PlanRequest) -> Result<Plan, PlanError> {
    let tol = req.tol;
    if !(tol > 0.0 && tol.is_finite()) {
        return Err(PlanError::BadTolerance(tol));
    }
    let (h0, e0) = (req.disc.h, req.disc.eps);
    let a = super::fitted_a(req.order);
    let (b, c) = (PAPER_B, PAPER_C);
    let p = req.problem;
    // The coarsest level: 16 points on the shortest axis and eps/h ≥ 8 for its smallest ε
    // (the paper's smallest ratio; coarser pilots are far from the asymptotic range). A file
    // whose own eps/h is below that starts at its own h.
    let width = shortest_side(p);
    // A level fits the box with 16 points on its shortest side.
    let in_box = |s: i32| h0 * 2f64.powi(s) <= width / 16.0;
    let level_ok = |s: i32| {
        let h = h0 * 2f64.powi(s);
        let eps_min = e0 * 2f64.powf((s as f64 - 1.0) / 2.0);
        in_box(s) && eps_min / h >= 8.0
    };
    let mut s = 0;
    while s < 8 && level_ok(s + 1) {
        s += 1;
    }
    // Start a level coarser still (eps/h from 5.7 at its smallest ε), where the pilots are
    // cheap beside any run that needs the level above; the second level is then the finer
    // one unless the choice is cheaper than that.
    if in_box(s + 1) {
        s += 1;
    }
    let mut pilots: Vec<Pilot> = Vec::new();
    // Each pilot's final [ρ], in the order of `pilots`.
    let mut recons: Vec<Vec<f64>> = Vec::new();
    // Pilot levels solved: s → the range of its pilots in `pilots`.
    let mut levels: std::collections::BTreeMap<i32, std::ops::Range<usize>> = Default::default();
    let mut dt_over_eps = f64::NAN;
    let mut pilot_seconds = 0.0;
    let level_units = |s: i32, r: f64| -> f64 {
        [-1.0, 0.0, 1.0]
            .iter()
            .filter_map(|j| units(req, h0 * 2f64.powi(s), e0 * 2f64.powf((s as f64 + j) / 2.0), r))
            .sum()
    };
    let mut target = s as f64;
    let mut next = Some(s);
    while let Some(s) = next.take() {
        let h = h0 * 2f64.powi(s);
        let start = pilots.len();
        let t_level = std::time::Instant::now();
        // The largest ε first (the dearest in 2-D and 3-D), so that side by side the other
        // two share the second thread.
        let solved = super::small_solves(p, &[h], req.options, 3, |k, options| {
            let eps = e0 * 2f64.powf((s as f64 + 1.0 - k as f64) / 2.0);
            pilot(req, options, h, eps)
        });
        for (pl, r, rc) in solved.into_iter().rev().flatten() {
            recons.push(rc);
            pilots.push(pl);
            dt_over_eps = r;
        }
        pilot_seconds += t_level.elapsed().as_secs_f64();
        levels.insert(s, start..pilots.len());
        // Fit the two solved levels nearest the last choice (the finer one on a tie).
        let mut near: Vec<i32> = levels.keys().copied().collect();
        near.sort_by(|x, y| {
            let (dx, dy) = ((*x as f64 - target).abs(), (*y as f64 - target).abs());
            dx.total_cmp(&dy).then(x.cmp(y))
        });
        near.truncate(2);
        let fitted: Vec<usize> = near.iter().flat_map(|l| levels[l].clone()).collect();
        let data: Vec<(f64, f64, f64)> = fitted
            .iter()
            .map(|&i| (pilots[i].h, pilots[i].eps, pilots[i].error))
            .collect();
        let Some(fit) = fit_constants(&data, a, b, c, false) else {
            let finer = levels.keys().next().copied().unwrap_or(s) - 1;
            if levels.len() < MAX_LEVELS {
                next = Some(finer);
            }
            continue;
        };
        let measured = measured_cap(&measured_pairs(p, &pilots, &recons, &fitted, b, c));
        let fit = constrain(fit, &data, a, b, c, measured);
        let choice = cheapest(req, &fit, dt_over_eps).ok_or(PlanError::Unreachable {
            tol,
            c1: fit.c1,
            a,
            c2: fit.c2,
            b: fit.b,
            c,
        })?;
        target = (choice.0 / h0).log2();
        let (finest, coarsest) = (*levels.keys().next().unwrap_or(&s), *levels.keys().last().unwrap_or(&s));
        let coarser_fits = in_box(coarsest + 1);
        if levels.len() == 1 {
            // A second level, for the h-direction: the finer one when it is cheap beside the
            // choice, else the coarser one if the box takes it.
            let finer_cheap = level_units(finest - 1, dt_over_eps) <= PILOT_SHARE * choice.2;
            next = Some(if finer_cheap || !coarser_fits {
                finest - 1
            } else {
                coarsest + 1
            });
        } else if levels.len() < MAX_LEVELS {
            if target > coarsest as f64 + 0.5 && coarser_fits {
                // The choice is coarser than every pilot: pilots there are cheaper still, and
                // they replace an extrapolation into the range where the model is weakest.
                next = Some(coarsest + 1);
            } else if target < finest as f64 - 0.5
                && level_units(finest - 1, dt_over_eps) <= PILOT_SHARE * choice.2
                && (req.fits)(choice.0, choice.1)
            {
                next = Some(finest - 1);
            }
        }
        if next.is_some() {
            continue;
        }
        let rates: Vec<f64> = pilots[levels[&near[0]].clone()]
            .iter()
            .map(|p| p.loop_seconds / p.units)
            .collect();
        let rate = rates.iter().copied().fold(f64::NAN, f64::max);
        let fixed = match req.options.time_step {
            TimeStep::Fixed(dt) => Some(dt),
            TimeStep::EpsFraction(c) => Some(c * choice.1),
            _ => None,
        };
        return Ok(Plan {
            tol,
            h: choice.0,
            eps: choice.1,
            dt: fixed,
            predicted_error: choice.3,
            predicted_seconds: rate * choice.2,
            model: PlanModel {
                c1: fit.c1,
                a,
                c2: fit.c2,
                b: fit.b,
                c,
                rms_log_residual: fit.rms_log_residual,
                fitted_pilots: data.len(),
                measured_c2: measured,
            },
            reproduce: 0,
            pilot_seconds,
            pilots,
        });
    }
    Err(PlanError::NoPilots(format!("{} pilots gave an error", pilots.len())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accuracy::fit::fit_constants;

    const A: f64 = 3.2;

    /// Half the largest C₂ the data allow with the h-term alone (the planner's floor, by
    /// its definition in the module docs).
    fn half_floor2(data: &[(f64, f64, f64)]) -> f64 {
        0.5 * data
            .iter()
            .map(|&(h, e, err)| err * e.powf(PAPER_C) / h.powf(PAPER_B))
            .fold(f64::INFINITY, f64::min)
    }

    /// Half the largest C₁ the data allow with the ε-term alone (the planner's floor).
    fn half_floor1(data: &[(f64, f64, f64)]) -> f64 {
        0.5 * data
            .iter()
            .map(|&(_, e, err)| err / e.powf(A))
            .fold(f64::INFINITY, f64::min)
    }

    /// Pilots as the planner solves them: two levels of h, three ε each, two ε shared.
    fn lattice() -> Vec<(f64, f64)> {
        let eps = [0.125, 0.25 / 2f64.sqrt(), 0.25, 0.25 * 2f64.sqrt()];
        let (coarse, fine) = (2f64.powi(-5), 2f64.powi(-6));
        vec![
            (coarse, eps[1]),
            (coarse, eps[2]),
            (coarse, eps[3]),
            (fine, eps[0]),
            (fine, eps[1]),
            (fine, eps[2]),
        ]
    }

    /// The lattice's pilots with the errors of the model C₁ε^A + C₂h^b/ε^c itself.
    fn model_lattice(c1: f64, c2: f64) -> Vec<(f64, f64, f64)> {
        lattice()
            .into_iter()
            .map(|(h, e)| (h, e, c1 * e.powf(A) + c2 * h.powf(PAPER_B) / e.powf(PAPER_C)))
            .collect()
    }

    #[test]
    fn pairs_at_one_eps_that_see_no_h_term_lower_the_floor_on_c2() {
        // Errors of the ε-term alone: the same-ε pairs agree exactly, so the h-term is
        // invisible, and the floor alone would assume it as large as the smallest error.
        let data: Vec<(f64, f64, f64)> = lattice().into_iter().map(|(h, e)| (h, e, 10.0 * e.powf(A))).collect();
        let fit = fit_constants(&data, A, PAPER_B, PAPER_C, false).unwrap();
        let floor = half_floor2(&data);
        let cap = h_term_cap(&data, PAPER_B, PAPER_C).expect("two pairs share an ε");
        assert!(cap < 0.5 * floor, "cap {cap} against the floor {floor}");
        let got = constrain(fit, &data, A, PAPER_B, PAPER_C, None);
        assert!((got.c2 / cap - 1.0).abs() < 1e-9, "c2 {} against the cap {cap}", got.c2);
        // C₁ refitted with that C₂: the model's h-term at C₂ = cap now carries a little of
        // each error (at most the slack's share), so C₁ comes out a little below the true
        // 10, by less than that share.
        assert!(got.c1 < 10.0 && got.c1 > 10.0 * (1.0 - PAIR_SLACK), "c1 {}", got.c1);
        // What the cap means: at C₂ = cap, the h-term's change across the tighter pair is
        // the pair's difference (zero) plus the slack, PAIR_SLACK of its larger error.
        let h_term = ErrorFit {
            c1: 0.0,
            a: A,
            c2: cap,
            b: PAPER_B,
            c: PAPER_C,
            rms_log_residual: 0.0,
            residuals: vec![],
        };
        let changes: Vec<f64> = [(0usize, 4usize), (1, 5)]
            .iter()
            .map(|&(i, j)| {
                assert_eq!(data[i].1.to_bits(), data[j].1.to_bits(), "a same-ε pair");
                (h_term.eval(data[i].0, data[i].1) - h_term.eval(data[j].0, data[j].1)) / (PAIR_SLACK * data[i].2)
            })
            .collect();
        assert!(
            changes.iter().any(|c| (c - 1.0).abs() < 1e-9) && changes.iter().all(|&c| c <= 1.0 + 1e-9),
            "{changes:?}"
        );
    }

    #[test]
    fn pairs_that_see_the_h_term_never_cap_it_below_its_true_size() {
        // Errors of the full model with a large h-term: each pair's difference is that
        // term's change, so the pairs allow at least the true C₂; whatever the floor and the
        // cap do, C₂ stays between the true value and the floor's.
        let (c1, c2) = (10.0, 2.0);
        let data = model_lattice(c1, c2);
        let fit = fit_constants(&data, A, PAPER_B, PAPER_C, false).unwrap();
        assert!(
            (fit.c2 / c2 - 1.0).abs() < 1e-6 && (fit.c1 / c1 - 1.0).abs() < 1e-6,
            "{fit:?}"
        );
        let cap = h_term_cap(&data, PAPER_B, PAPER_C).unwrap();
        assert!(cap >= c2, "cap {cap}");
        let floor2 = half_floor2(&data);
        let got = constrain(fit.clone(), &data, A, PAPER_B, PAPER_C, None);
        assert!(
            got.c2 >= c2 && got.c2 <= floor2.max(c2) * (1.0 + 1e-12),
            "{} {floor2}",
            got.c2
        );
        // Data the model describes: the ε-term stays below every error, so its cap is idle
        // (C₁ is what the pair cap's refit made it, below the true 10).
        let cap1 = eps_term_cap(&data, A);
        assert!(
            cap1 > fit.c1 && got.c1 < cap1 && got.c1 <= c1,
            "cap {cap1}, C₁ {}",
            got.c1
        );
    }

    #[test]
    fn an_eps_term_steeper_than_the_model_is_held_below_every_pilots_error() {
        // Errors that grow like ε^5.5 (as pilots at ε large beside the solution's features
        // do) plus a small h-term: fitted with a = 3.2, C₁ is lifted by the large-ε pilots,
        // and the model's ε-term alone then exceeds the smallest-ε pilot's whole error.
        let data: Vec<(f64, f64, f64)> = lattice()
            .into_iter()
            .map(|(h, e)| (h, e, 40.0 * e.powf(5.5) + 0.05 * h.powf(PAPER_B) / e.powf(PAPER_C)))
            .collect();
        let fit = fit_constants(&data, A, PAPER_B, PAPER_C, false).unwrap();
        let over = data
            .iter()
            .map(|&(_, e, err)| fit.c1 * e.powf(A) / err)
            .fold(0.0, f64::max);
        assert!(over > 1.5, "the fit's ε-term reaches only {over} of an error");
        let got = constrain(fit.clone(), &data, A, PAPER_B, PAPER_C, None);
        // Held: the whole model at most the slack above any error, and exactly there at the
        // tightest pilot (C₁ is above its floor here, so the floor does not decide).
        let ratios: Vec<f64> = data.iter().map(|&(h, e, err)| got.eval(h, e) / err).collect();
        let top = ratios.iter().copied().fold(0.0, f64::max);
        assert!((top - (1.0 + PAIR_SLACK)).abs() < 1e-12, "{ratios:?}");
        let floor1 = half_floor1(&data);
        assert!(got.c1 > floor1, "C₁ {} at its floor {floor1}", got.c1);
        // The smallest-ε pilot is where it binds: the steeper the true term, the more the
        // model overstates it there.
        let tightest = ratios.iter().copied().position(|r| r == top).unwrap();
        assert_eq!(data[tightest].1, 0.125);
        // C₂ is left as the floors and the pairs made it, not refitted.
        let unchanged = constrain(ErrorFit { c1: 0.0, ..fit.clone() }, &data, A, PAPER_B, PAPER_C, None);
        assert_eq!(got.c2, unchanged.c2);
    }

    #[test]
    fn the_model_cap_never_takes_c1_below_its_floor() {
        // Errors of the h-term alone, no pair of pilots at one ε that could cap C₂: C₂ fits
        // the truth, so at C₂ the h-term already fills each error and the whole-model cap
        // leaves C₁ almost nothing — but the floor keeps the unseen ε-term at half what the
        // pilots allow, as the floors promise.
        let data: Vec<(f64, f64, f64)> = [(0.1f64, 0.5f64), (0.05, 0.4), (0.025, 0.3), (0.0125, 0.25)]
            .iter()
            .map(|&(h, e)| (h, e, 3.0 * h.powf(PAPER_B) / e.powf(PAPER_C)))
            .collect();
        assert!(h_term_cap(&data, PAPER_B, PAPER_C).is_none());
        let fit = fit_constants(&data, A, PAPER_B, PAPER_C, false).unwrap();
        let got = constrain(fit, &data, A, PAPER_B, PAPER_C, None);
        let floor1 = half_floor1(&data);
        assert!(model_cap(&data, A, got.c2, PAPER_B, PAPER_C) < floor1);
        assert_eq!(got.c1, floor1);
        assert!((got.c2 / 3.0 - 1.0).abs() < 1e-6, "C₂ {}", got.c2);
    }

    #[test]
    fn pairs_that_contradict_each_other_are_not_trusted() {
        // One pair agrees exactly (no h-term), the other differs threefold (a large one):
        // under the model no C₂ explains both, so no cap, only the floors (as burgers.kpde's
        // pilots at eps/h < 8 would otherwise have lowered C₂ fivefold).
        let mut data: Vec<(f64, f64, f64)> = lattice().into_iter().map(|(h, e)| (h, e, 10.0 * e.powf(A))).collect();
        data[1].2 *= 3.0; // the coarse pilot of the second same-ε pair
        assert!(h_term_cap(&data, PAPER_B, PAPER_C).is_none());
        let fit = fit_constants(&data, A, PAPER_B, PAPER_C, false).unwrap();
        let floor2 = half_floor2(&data);
        let got = constrain(fit.clone(), &data, A, PAPER_B, PAPER_C, None);
        assert_eq!(got.c2, fit.c2.max(floor2));
    }

    /// A pilot at (h, ε) (its error and times play no part in the pairs).
    fn at(h: f64, eps: f64) -> Pilot {
        Pilot {
            reproduce: 0,
            h,
            eps,
            error: 1.0,
            error_source: "exact",
            seconds: 0.0,
            loop_seconds: 0.0,
            units: 1.0,
        }
    }

    #[test]
    fn measured_pairs_are_the_largest_difference_of_same_eps_pilots_at_the_shared_points() {
        let text =
            "dim = 1\n[pde]\nf = \"rho_x\"\ninitial = \"sin(x)\"\n[domain]\nlower = [-1]\nupper = [1]\nt_end = 1\n\
                    [kernel]\nk = 2\norder = 4\n[discretisation]\nh = \"2^-5\"\neps = \"2^-1\"\n";
        let l = crate::problem::load::load_str(text, "pairs.kpde", &Default::default()).unwrap();
        let p = &l.problem;
        let (coarse, fine) = (2f64.powi(-4), 2f64.powi(-5));
        // Two pairs: at ε = 1/2 (eps/h = 8 on the coarse grid, in range) and ε = 1/4 (4: out
        // of range); a fifth pilot shares no ε.
        let pilots = vec![
            at(coarse, 0.5),
            at(fine, 0.5),
            at(coarse, 0.25),
            at(fine, 0.25),
            at(fine, 0.375),
        ];
        let sample = |h: f64, bump: f64| -> Vec<f64> {
            let g = p.grid(h).unwrap();
            (0..g.len())
                .map(|i| g.coord(0, i).sin() + if i == 3 { bump } else { 0.0 })
                .collect()
        };
        // The coarse pilot differs from the fine one at one shared point by 1e-3 (and the fine
        // one's own points between them do not count).
        let mut fine_values = sample(fine, 0.0);
        fine_values[1] += 5.0;
        let recons = vec![
            sample(coarse, 1e-3),
            fine_values.clone(),
            sample(coarse, 1e-3),
            fine_values.clone(),
            fine_values,
        ];
        let got = measured_pairs(p, &pilots, &recons, &[0, 1, 2, 3, 4], PAPER_B, PAPER_C);
        assert_eq!(got.len(), 1, "{got:?}");
        let want = 1e-3 * 0.5f64.powf(PAPER_C) / (coarse.powf(PAPER_B) - fine.powf(PAPER_B));
        assert_eq!(got[0].0, 0.5);
        assert!((got[0].1 / want - 1.0).abs() < 1e-9, "{} against {want}", got[0].1);
        // Only the fitted pilots pair.
        assert!(measured_pairs(p, &pilots, &recons, &[0, 2, 3], PAPER_B, PAPER_C).is_empty());
    }

    #[test]
    fn a_measured_h_term_caps_c2_only_where_it_does_not_grow_towards_small_eps() {
        // transport_rotation_2d at 1e-3 (its last two pilot levels): smaller at the smaller ε.
        assert_eq!(measured_cap(&[(0.125, 0.808), (0.0884, 0.676)]), Some(0.808));
        // burgers.kpde at 1e-5: larger at the smaller ε, where the choice extrapolates to.
        assert_eq!(measured_cap(&[(0.0221, 0.412), (0.0156, 0.794)]), None);
        // One pair shows no trend; a vanishing or non-finite difference is not a measurement.
        assert_eq!(measured_cap(&[(0.125, 0.808)]), None);
        assert_eq!(measured_cap(&[(0.125, 0.808), (0.0884, 0.0)]), None);
        assert_eq!(measured_cap(&[(0.125, f64::NAN), (0.0884, 0.5)]), None);
    }

    #[test]
    fn a_measured_h_term_below_the_error_pairs_cap_lowers_c2_and_c1_is_refitted() {
        // Errors of the ε-term plus a small h-term, C₂ = 0.05: the errors' pairs cap C₂ only
        // through their slack, far above 0.05; the measured constant (here the truth) caps it
        // there, and the refit of C₁ with it recovers C₁ closely.
        let (c1, c2) = (10.0, 0.05);
        let data = model_lattice(c1, c2);
        let fit = fit_constants(&data, A, PAPER_B, PAPER_C, false).unwrap();
        let unmeasured = constrain(fit.clone(), &data, A, PAPER_B, PAPER_C, None);
        assert!(unmeasured.c2 > 4.0 * c2, "C₂ {} without the measurement", unmeasured.c2);
        let got = constrain(fit.clone(), &data, A, PAPER_B, PAPER_C, Some(c2));
        // (C₂ passes through the refit as its logarithm, hence the rounding.)
        assert!((got.c2 / c2 - 1.0).abs() < 1e-12, "C₂ {}", got.c2);
        assert!((got.c1 / c1 - 1.0).abs() < 1e-6, "C₁ {}", got.c1);
        // A measurement above the C₂ the other bounds give leaves it alone.
        let above = constrain(fit, &data, A, PAPER_B, PAPER_C, Some(2.0 * unmeasured.c2));
        assert_eq!(above, unmeasured);
    }

    #[test]
    fn without_pairs_at_one_eps_only_the_floors_apply() {
        let data: Vec<(f64, f64, f64)> = [(0.1, 0.5, 1e-2), (0.05, 0.4, 4e-3), (0.025, 0.3, 1e-3)].to_vec();
        assert!(h_term_cap(&data, PAPER_B, PAPER_C).is_none());
    }
}
