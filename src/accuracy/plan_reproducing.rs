//! `--tol` with a reproducing stencil: one error term, C·h^q at the kernel's eps/h.
//!
//! A reproducing stencil of degree P has no quadrature term, and at a fixed eps/h = r its
//! error falls like h^q with q = 2⌊P/2⌋ ([`super::model_reproducing_order`], measured in
//! tests/reproducing.rs). So the plan holds r, solves pilots at h₀·2^s for two coarse levels
//! s, fits C with q held and picks the largest h (on a periodic axis, with a whole number of
//! points, a multiple of 8) whose predicted error C·h^q meets the tolerance.
//!
//! A pilot's error is its exact error where the problem has an exact solution. Without one,
//! successive levels' differences at their shared grid points measure it: the error
//! functions scale by 2^q between the levels, so max|[ρ]_coarse − [ρ]_fine| ≈ C (h_c^q − h_f^q),
//! and three levels are solved so that two differences give the observed order. That order
//! (from the last two errors, or differences) is checked against q: a finer level is added
//! (while it costs at most [`PILOT_SHARE`] of the choice) until it agrees with the model
//! within one order, and the fit uses the finest levels; a candidate that never agrees (a
//! kink, a solution leaving its box) gives no plan rather than a wrong one.
//!
//! In the plan's [`PlanModel`] the model is written in the plain kernel's form with c₂ = 0:
//! C h^q = (C / r^q)·ε^q, so c₁ = C / r^q and a = q.

use super::plan::{fit_grid, shortest_side, units, Pilot, Plan, PlanError, PlanModel, PlanRequest};
use super::plan::{MAX_LEVELS, PILOT_SHARE};
use super::{max_difference, model_reproducing_order, solve_at};
use crate::integrate::TimeStep;
use crate::rhs::Discretisation;
use crate::solve::SolveOptions;
use crate::stencil::Stencil;

/// A solved pilot with what the fit needs.
struct Solved {
    pilot: Pilot,
    recon: Vec<f64>,
    grid: crate::grid::Grid,
    dt_over_eps: f64,
}

/// Whether the reproducing stencil of `req`'s kernel at (h, r·h) can be built and used on the
/// problem's grid (a periodic axis must hold it).
fn usable(req: &PlanRequest, p: usize, h: f64, ratio: f64) -> bool {
    let Ok(grid) = req.problem.grid(h) else {
        return false;
    };
    let Ok(st) = Stencil::build(&req.disc.kernel, h, ratio * h, p) else {
        return false;
    };
    let m = st.half_width();
    (0..grid.dim()).all(|d| !grid.periodic(d) || 2 * m < grid.shape()[d])
}

fn solve_pilot(req: &PlanRequest, options: &SolveOptions, p: usize, h: f64, ratio: f64) -> Option<Solved> {
    let exact = req.problem.exact.is_some();
    let disc = Discretisation {
        kernel: req.disc.kernel.clone(),
        h,
        eps: ratio * h,
        reproduce: p,
    };
    let t0 = std::time::Instant::now();
    let (sol, recon) = solve_at(req.problem, &disc, options, h, ratio * h, exact).ok()?;
    let error = if exact {
        sol.errors.as_ref()?.linf_error_final
    } else {
        f64::NAN
    };
    let dt_over_eps = sol.dt / (ratio * h);
    let u = units(req, h, ratio * h, dt_over_eps)?;
    Some(Solved {
        pilot: Pilot {
            reproduce: p,
            h,
            eps: ratio * h,
            error,
            error_source: if exact { "exact" } else { "estimated" },
            seconds: t0.elapsed().as_secs_f64(),
            loop_seconds: sol.wall_seconds,
            units: u,
        },
        recon,
        grid: req.problem.grid(h).ok()?,
        dt_over_eps,
    })
}

/// The plan for `req` with the reproducing stencil of degree `p` at eps/h = `ratio`.
pub fn plan_reproducing(req: &PlanRequest, p: usize, ratio: f64) -> Result<Plan, PlanError> {
    let tol = req.tol;
    if !(tol > 0.0 && tol.is_finite()) {
        return Err(PlanError::BadTolerance(tol));
    }
    let q = model_reproducing_order(p);
    let h0 = req.disc.h;
    let prob = req.problem;
    let width = shortest_side(prob);
    // The coarsest level: at least 16 points on the shortest side and a usable stencil.
    let level_ok = |s: i32| {
        let h = h0 * 2f64.powi(s);
        h <= width / 16.0 && usable(req, p, h, ratio)
    };
    let mut s = 0;
    while s < 10 && level_ok(s + 1) {
        s += 1;
    }
    let mut solved: Vec<Solved> = Vec::new();
    let mut pilot_seconds = 0.0;
    let exact = prob.exact.is_some();
    let mut next = if exact { vec![s, s - 1] } else { vec![s, s - 1, s - 2] };
    loop {
        for lvl in next.drain(..) {
            let h = h0 * 2f64.powi(lvl);
            if !usable(req, p, h, ratio) {
                continue;
            }
            let t = std::time::Instant::now();
            if let Some(sv) = solve_pilot(req, req.options, p, h, ratio) {
                solved.push(sv);
            }
            pilot_seconds += t.elapsed().as_secs_f64();
        }
        let n = solved.len();
        let needed = if exact { 2 } else { 3 };
        if n < needed {
            return Err(PlanError::NoPilots(format!(
                "{n} reproducing pilots (P = {p}, eps/h = {ratio}) could be solved, {needed} are needed"
            )));
        }
        let (c, f) = (&solved[n - 2], &solved[n - 1]);
        let (hc, hf) = (c.pilot.h, f.pilot.h);
        // C from the finest pilot's exact error, or from the finest two levels' difference;
        // the observed order from the last two errors, or from the last two differences.
        let diff = |a: &Solved, b: &Solved| max_difference(&b.grid, &b.recon, &a.grid, &a.recon);
        // Without an exact solution: the differences of the last three levels (d2 the finest).
        let (observed, d2) = if exact {
            ((c.pilot.error / f.pilot.error).ln() / (hc / hf).ln(), f64::NAN)
        } else {
            match (diff(&solved[n - 3], c), diff(c, f)) {
                (Some(d1), Some(d2)) => ((d1 / d2).ln() / (hc / hf).ln(), d2),
                _ => {
                    return Err(PlanError::NoPilots(format!(
                        "the reproducing pilots at h = {hc} and {hf} do not share grid points"
                    )))
                }
            }
        };
        // The order the fit uses: the model's, or the observed one where that is lower (the
        // pilots are not yet in the asymptotic range, and the model's order would promise too
        // much from them).
        let qf = if observed.is_finite() {
            observed.clamp(0.5 * q, q)
        } else {
            q
        };
        let big_c = if exact {
            f.pilot.error / hf.powf(qf)
        } else {
            d2 / (hc.powf(qf) - hf.powf(qf))
        };
        if !(big_c.is_finite() && big_c > 0.0) {
            return Err(PlanError::NoPilots(format!(
                "the reproducing pilots at h = {hc} and {hf} gave no usable error ({big_c:e})"
            )));
        }
        // The largest h whose model error meets the tolerance, on a whole periodic grid.
        let mut h = (tol / big_c).powf(1.0 / qf).min(width / 8.0);
        h = fit_grid(prob, h).unwrap_or(h);
        while !usable(req, p, h, ratio) && h > width * 2f64.powi(-20) {
            h = fit_grid(prob, h / 2.0).unwrap_or(h / 2.0);
        }
        if !usable(req, p, h, ratio) {
            return Err(PlanError::Unreachable {
                tol,
                c1: big_c / ratio.powf(qf),
                a: qf,
                c2: 0.0,
                b: 0.0,
                c: 0.0,
            });
        }
        let (dt_over_eps, f_loop, f_units) = (f.dt_over_eps, f.pilot.loop_seconds, f.pilot.units);
        let choice_units = units(req, h, ratio * h, dt_over_eps).unwrap_or(f64::INFINITY);
        // A finer level when the two disagree with the model by more than an order and it is
        // cheap beside the choice.
        let finest = (hf / h0).log2().round() as i32;
        let finer_units = units(
            req,
            h0 * 2f64.powi(finest - 1),
            ratio * h0 * 2f64.powi(finest - 1),
            dt_over_eps,
        );
        if (observed - q).abs() > 1.0 || !observed.is_finite() {
            if solved.len() < MAX_LEVELS
                && finer_units.is_some_and(|u| u <= PILOT_SHARE * choice_units)
                && (req.fits)(h, ratio * h)
            {
                next.push(finest - 1);
                continue;
            }
            // Slower than the model but converging: plan with the observed order. Not even
            // half of it (a kink, a solution leaving the box, too coarse a grid): no plan from
            // these pilots rather than a wrong one.
            if observed.is_nan() || observed < 0.5 * q {
                return Err(PlanError::NoPilots(format!(
                    "the reproducing pilots (P = {p}, eps/h = {ratio}) converge at order {observed:.2} between h = \
                     {hc:.4e} and {hf:.4e}, not at the model's {q}"
                )));
            }
        }
        if !exact {
            // The pilots' own errors, by the model fitted to their differences.
            for sv in solved.iter_mut() {
                sv.pilot.error = big_c * sv.pilot.h.powf(qf);
            }
        }
        let rate = f_loop / f_units;
        let fixed = match req.options.time_step {
            TimeStep::Fixed(dt) => Some(dt),
            TimeStep::EpsFraction(cf) => Some(cf * ratio * h),
            _ => None,
        };
        return Ok(Plan {
            tol,
            h,
            eps: ratio * h,
            dt: fixed,
            predicted_error: big_c * h.powf(qf),
            predicted_seconds: rate * choice_units,
            model: PlanModel {
                c1: big_c / ratio.powf(qf),
                a: qf,
                c2: 0.0,
                b: 0.0,
                c: 0.0,
                rms_log_residual: (observed - q).abs() * (hc / hf).ln(),
                fitted_pilots: 2,
                measured_c2: None,
            },
            reproduce: p,
            pilots: solved.into_iter().map(|s| s.pilot).collect(),
            pilot_seconds,
        });
    }
}
