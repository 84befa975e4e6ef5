//! `solve(&problem, &scheme, &options)`: grid, stencil, semi-discrete system, time stepping
//! and error metrics in one call.

use crate::grid::{Grid, GridError, MAX_DIM};
use crate::integrate::{Integrator, Tableau};
use crate::kernel::Kernel;
use crate::metrics::{ErrorReport, ErrorTracker, StepErrors};
use crate::problem::Problem;
use crate::rhs::{Fields, SemiDiscrete};
use rayon::prelude::*;
use std::time::Instant;

/// How the spatial discretisation is chosen: the kernel, the grid spacing h and ε.
#[derive(Clone, Debug)]
pub struct Scheme {
    /// The kernel ζ (unscaled).
    pub kernel: Kernel,
    /// Grid spacing h.
    pub h: f64,
    /// Kernel scale ε.
    pub eps: f64,
}

/// How the time step is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TimeStep {
    /// At most this dt; the step is shortened so that an integer number of steps ends at T.
    Fixed(f64),
    /// dt = c·ε (then shortened to land on T).
    EpsFraction(f64),
    /// dt = c × the stable step estimated from the initial state ([`crate::stability`]);
    /// needs [`Problem::derivatives`]. If f does not depend on ρ at all the estimate is
    /// infinite and dt = c·ε is used instead.
    Cfl(f64),
}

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
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            tableau: Tableau::rk4(),
            time_step: TimeStep::EpsFraction(0.05),
            threads: None,
            track_errors: true,
        }
    }
}

impl SolveError {
    /// True if the cause is the input (parameters, initial data, exact solution, grid size),
    /// false if the solve itself failed (blow-up, no stable step, threads).
    pub fn is_input_error(&self) -> bool {
        matches!(
            self,
            SolveError::Grid(_)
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
    /// Parameters of the scheme are unusable.
    #[error("{what} = {value} must be positive and finite")]
    Parameter {
        /// Which parameter.
        what: &'static str,
        /// Its value.
        value: f64,
    },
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
    #[error("solution became {value} at t = {t}, x = {x:?} (step {step}, dt = {dt})")]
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
    /// Time steps taken.
    pub steps: u64,
    /// The time step used.
    pub dt: f64,
    /// Right-hand-side evaluations.
    pub rhs_evaluations: u64,
    /// Final time reached.
    pub t_end: f64,
    /// Wall-clock seconds of the time loop (set-up excluded).
    pub wall_seconds: f64,
    /// Final coefficients ρ_i(T).
    pub state: Vec<f64>,
    /// Errors, when the problem has an exact solution and tracking was on.
    pub errors: Option<ErrorReport>,
    /// The stable-step estimate, when the step was chosen from it.
    pub stable: Option<crate::stability::StableStep>,
    /// Name of the convolution engine.
    pub engine: &'static str,
    /// Worker threads used.
    pub threads: usize,
}

/// Solve `problem` with `scheme` and `options`.
pub fn solve(problem: &Problem, scheme: &Scheme, options: &SolveOptions) -> Result<Solution, SolveError> {
    match options.threads {
        None => run(problem, scheme, options),
        Some(threads) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| SolveError::Threads {
                    threads,
                    message: e.to_string(),
                })?;
            pool.install(|| run(problem, scheme, options))
        }
    }
}

fn positive(what: &'static str, value: f64) -> Result<f64, SolveError> {
    if value > 0.0 && value.is_finite() {
        Ok(value)
    } else {
        Err(SolveError::Parameter { what, value })
    }
}

fn run(problem: &Problem, scheme: &Scheme, options: &SolveOptions) -> Result<Solution, SolveError> {
    if problem.dim != scheme.kernel.dim() {
        return Err(SolveError::Dimension {
            problem: problem.dim,
            kernel: scheme.kernel.dim(),
        });
    }
    let h = positive("h", scheme.h)?;
    let eps = positive("eps", scheme.eps)?;
    let t_end = positive("t_end", problem.t_end)?;
    if let TimeStep::Cfl(c) = options.time_step {
        positive("cfl", c)?;
        if problem.derivatives.is_none() {
            return Err(SolveError::NoDerivatives);
        }
    }
    let grid = Grid::new(&problem.lower, &problem.upper, h)?;
    let n = grid.len();
    let dim = grid.dim();
    let point = |i: usize| {
        let mut x = [0.0; MAX_DIM];
        grid.point(i, &mut x);
        x[..dim].to_vec()
    };

    // Initial coefficients ρ_i(0) = ρ₀(x_i), evaluated over blocks of points.
    let coords = grid.coordinates_axis_major();
    const CH: usize = 2048;
    let mut y0 = vec![0.0; n];
    y0.par_chunks_mut(CH).enumerate().for_each(|(c, chunk)| {
        let x = Fields::new(&coords, n, c * CH, chunk.len());
        problem.initial.eval_block(0.0, x, chunk);
    });
    if let Some(i) = y0.iter().position(|v| !v.is_finite()) {
        return Err(SolveError::NonFiniteInitial {
            x: point(i),
            value: y0[i],
        });
    }

    let track = options.track_errors && problem.exact.is_some();
    let mut semi = SemiDiscrete::new(grid.clone(), &scheme.kernel, eps, problem.flux.clone());
    if track {
        semi.require_values();
    }
    let mut exact_buf = vec![0.0; if track { n } else { 0 }];
    let mut tracker = ErrorTracker::new();
    let mut integ = Integrator::new(options.tableau.clone(), 0.0, y0);

    let start = Instant::now();
    integ.prime(&mut semi);
    let mut stable = None;
    let dt_max = match options.time_step {
        TimeStep::Fixed(dt) => positive("dt", dt)?,
        TimeStep::EpsFraction(c) => positive("dt/eps", c)? * eps,
        TimeStep::Cfl(c) => {
            let derivatives = problem.derivatives.as_ref().expect("checked above");
            let est = crate::stability::estimate(&semi, derivatives, 0.0, &options.tableau);
            let dt = if est.dt.is_infinite() { c * eps } else { c * est.dt };
            if dt <= 0.0 || !dt.is_finite() {
                return Err(SolveError::NoStableStep {
                    scheme: options.tableau.name,
                    reason: format!(
                        "its stability region contains no part of the imaginary axis (extent {}) and f \
                         transports (max |∂f/∂∇ρ| = {:?}); use rk4 or ssprk3, or give a fixed dt",
                        est.r_imag, est.max_d_grad
                    ),
                });
            }
            stable = Some(est);
            dt
        }
    };
    let steps = ((t_end / dt_max) - 1e-9).ceil().max(1.0) as u64;
    let dt = t_end / steps as f64;
    for step in 1..=steps {
        integ.step(&mut semi, dt);
        let t = if step == steps { t_end } else { integ.t() };
        let y = integ.state();
        if let Some(i) = y.iter().position(|v| !v.is_finite()) {
            return Err(SolveError::NonFinite {
                t,
                x: point(i),
                value: y[i],
                step,
                dt,
            });
        }
        if track {
            let exact = problem.exact.as_ref().expect("tracking implies an exact solution");
            let recon = semi.reconstruction();
            let errs = exact_buf
                .par_chunks_mut(CH)
                .enumerate()
                .map(|(c, chunk)| {
                    let off = c * CH;
                    exact.eval_block(t, Fields::new(&coords, n, off, chunk.len()), chunk);
                    StepErrors::of(
                        t,
                        off,
                        chunk,
                        &recon[off..off + chunk.len()],
                        &y[off..off + chunk.len()],
                    )
                })
                .reduce(
                    || StepErrors {
                        t,
                        ..Default::default()
                    },
                    StepErrors::merge,
                );
            if !errs.linf_recon.is_finite() {
                // The state is finite (checked above), so the exact solution is not: a NaN
                // error wins every comparison, so its index points at the culprit.
                let i = errs.linf_recon_index;
                if !exact_buf[i].is_finite() {
                    return Err(SolveError::NonFiniteExact {
                        t,
                        x: point(i),
                        value: exact_buf[i],
                    });
                }
            }
            tracker.record(errs);
        }
    }
    let wall_seconds = start.elapsed().as_secs_f64();
    let errors = if track {
        tracker.report(h.powi(dim as i32), point)
    } else {
        None
    };
    Ok(Solution {
        points: n,
        shape: grid.shape().to_vec(),
        half_width: semi.stencil().half_width(),
        taps: semi.stencil().taps(),
        steps,
        dt,
        rhs_evaluations: semi.evaluations(),
        // The last step is shortened to land on t_end; report that, not the rounded sum of steps.
        t_end,
        wall_seconds,
        state: integ.state().to_vec(),
        errors,
        stable,
        engine: semi.engine_name(),
        threads: rayon::current_num_threads(),
    })
}

/// The stable-step estimate at t = 0 without solving: builds the grid and the initial
/// coefficients, evaluates the right-hand side once and applies [`crate::stability`].
pub fn initial_stable_step(
    problem: &Problem,
    scheme: &Scheme,
    tableau: &Tableau,
) -> Result<crate::stability::StableStep, SolveError> {
    let derivatives = problem.derivatives.as_ref().ok_or(SolveError::NoDerivatives)?;
    let h = positive("h", scheme.h)?;
    let eps = positive("eps", scheme.eps)?;
    let grid = Grid::new(&problem.lower, &problem.upper, h)?;
    let n = grid.len();
    let coords = grid.coordinates_axis_major();
    let mut y0 = vec![0.0; n];
    problem.initial.eval_block(0.0, Fields::new(&coords, n, 0, n), &mut y0);
    if let Some(i) = y0.iter().position(|v| !v.is_finite()) {
        let mut x = vec![0.0; grid.dim()];
        grid.point(i, &mut x);
        return Err(SolveError::NonFiniteInitial { x, value: y0[i] });
    }
    let mut semi = SemiDiscrete::new(grid, &scheme.kernel, eps, problem.flux.clone());
    let mut out = vec![0.0; n];
    semi.rhs_into(0.0, &y0, &mut out);
    Ok(crate::stability::estimate(&semi, derivatives, 0.0, tableau))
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
