//! [`Summary`]: every figure of a run's `summary.json`, as one typed value.

use crate::calibrate::Calibration;
use crate::integrate::TimeStep;
use crate::problem::load::Loaded;
use crate::solve::Solution;
use serde::{Serialize, Serializer};

/// A finite number, or null (JSON has no NaN or infinity).
fn finite<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_f64(*v)
    } else {
        s.serialize_none()
    }
}

fn finite_opt<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(x) => finite(x, s),
        None => s.serialize_none(),
    }
}

/// The kernel as resolved.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct KernelSummary {
    /// Base family.
    pub base: String,
    /// Smoothness parameter k.
    pub k: usize,
    /// Order.
    pub order: usize,
    /// Scales a_j.
    pub scales: Vec<f64>,
    /// P of the reproducing correction (0: the plain sampled kernel).
    pub reproduce: usize,
    /// What the correction did, for a reproducing kernel.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub correction: Option<crate::stencil::Correction>,
}

/// The engine cost ratio used for the automatic engine choice and where it came from.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EngineCalibration {
    /// A direct multiply-add's cost over an FFT operation's.
    pub ratio: f64,
    /// "built-in" or the path of the cache file.
    pub source: String,
}

/// The share of the compiled programs' instructions that folding skipped.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FoldSkipped {
    /// Of f's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f: Option<f64>,
    /// Of the exact solution's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exact: Option<f64>,
}

/// A distributed run's own figures.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Distribution {
    /// Processes.
    pub ranks: usize,
    /// Their arrangement over the axes.
    pub decomposition: Vec<usize>,
    /// Worker threads of each process.
    pub threads_per_rank: usize,
    /// The interior was computed while the halo was exchanged.
    pub overlap_exchange: bool,
    /// Seconds the halo messages were in flight (the largest over the ranks).
    pub exchange_seconds: f64,
    /// Of that, seconds not hidden by overlapped work (the largest over the ranks).
    pub exchange_exposed_seconds: f64,
}

/// Every figure of a finished run: what `summary.json` holds and `--json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// "ok".
    pub status: &'static str,
    /// The crate version.
    pub kpde_version: &'static str,
    /// The problem file as given.
    pub file: String,
    /// Its title.
    pub title: String,
    /// Space dimension.
    pub dim: usize,
    /// Grid points.
    pub points: usize,
    /// Points per axis.
    pub shape: Vec<usize>,
    /// Grid spacing.
    pub h: f64,
    /// Kernel scale.
    pub eps: f64,
    /// Stencil half-width m.
    pub half_width: usize,
    /// Stencil taps.
    pub taps: usize,
    /// max_i |ρ₀(x_i) − \[ρ₀\]_i| / max|ρ₀| at t = 0 ([`crate::guards::INITIAL_LIMIT`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_reconstruction_error: Option<f64>,
    /// The kernel.
    pub kernel: KernelSummary,
    /// The Runge–Kutta method.
    pub scheme: String,
    /// Accepted steps.
    pub steps: u64,
    /// The largest step.
    pub dt: f64,
    /// The smallest step.
    #[serde(serialize_with = "finite")]
    pub dt_min: f64,
    /// A fixed dt asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dt_requested: Option<f64>,
    /// dt = c·ε.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dt_over_eps: Option<f64>,
    /// The fraction of the stable step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cfl: Option<f64>,
    /// Adaptive stepping's relative tolerance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rtol: Option<f64>,
    /// Adaptive stepping's absolute tolerance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub atol: Option<f64>,
    /// Rejected trial steps.
    pub rejected_steps: u64,
    /// Right-hand-side evaluations.
    pub rhs_evaluations: u64,
    /// Final time.
    pub t_end: f64,
    /// Seconds of the time loop.
    pub wall_seconds: f64,
    /// Of those, the seconds spent in the validity guards' checks.
    pub guard_seconds: f64,
    /// Worker threads.
    pub threads: usize,
    /// The convolution engine that ran.
    pub engine: &'static str,
    /// The cost ratio of the automatic engine choice.
    pub engine_calibration: EngineCalibration,
    /// The first stable-step estimate.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub stable_dt: Option<f64>,
    /// Points where a derivative of f was not finite (bounded by difference quotients).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stable_dt_lipschitz_points: Option<usize>,
    /// The smallest stable step estimated.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub stable_dt_min: Option<f64>,
    /// max over steps and points of |ρ − \[ρ\]| (the paper's error).
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub linf_error: Option<f64>,
    /// When it was largest.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub linf_error_t: Option<f64>,
    /// Where.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub linf_error_x: Option<Vec<f64>>,
    /// max over steps and points of |ρ − ρ_i|.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub linf_coef_error: Option<f64>,
    /// L∞ error of \[ρ\] at t_end.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub linf_error_final: Option<f64>,
    /// Discrete L² error of \[ρ\] at t_end.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub l2_error_final: Option<f64>,
    /// L∞ error of the coefficients at t_end.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub linf_coef_error_final: Option<f64>,
    /// Discrete L² error of the coefficients at t_end.
    #[serde(skip_serializing_if = "Option::is_none", serialize_with = "finite_opt")]
    pub l2_coef_error_final: Option<f64>,
    /// FNV-1a 64 hash of the problem file's text.
    pub problem_fnv1a64: String,
    /// The empty-window skip was on.
    pub skip_empty: bool,
    /// Hoisting was on.
    pub hoist: bool,
    /// Folding was on.
    pub fold: bool,
    /// What folding skipped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fold_skipped: Option<FoldSkipped>,
    /// The run's memory estimate (bytes per process), the figure the guard compared.
    pub memory_estimate_bytes: f64,
    /// What lies beyond each axis's ends ("zero" or "periodic").
    pub boundary: Vec<&'static str>,
    /// What the validity guards reported (an empty list when nothing fired).
    pub warnings: Vec<crate::guards::GuardWarning>,
    /// Files written into the output directory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub files: Option<Vec<String>>,
    /// Continued from a checkpoint.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub resumed: bool,
    /// A distributed run's figures.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub distribution: Option<Distribution>,
    /// The estimate of linf_error_final from companion solves (null when turned off).
    pub error_estimate: Option<crate::accuracy::ErrorEstimate>,
    /// What `--tol` chose, and from which pilots.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<crate::accuracy::Plan>,
    /// Seconds of everything: pilots (with `--tol`), the time loop, the estimate.
    pub total_seconds: f64,
    /// The solver's result (not serialised; the state is in `state.bin`).
    #[serde(skip)]
    pub solution: Solution,
}

impl Summary {
    /// The summary of `sol`, a solve of `loaded`.
    pub fn new(loaded: &Loaded, sol: Solution, calibration: &Calibration, memory_estimate_bytes: f64) -> Summary {
        let (mut dt_requested, mut dt_over_eps, mut cfl, mut rtol, mut atol) = (None, None, None, None, None);
        match loaded.step {
            TimeStep::Fixed(dt) => dt_requested = Some(dt),
            TimeStep::EpsFraction(c) => dt_over_eps = Some(c),
            TimeStep::Cfl(c) => cfl = Some(c),
            TimeStep::Adaptive {
                cfl: c,
                rtol: r,
                atol: a,
            } => (cfl, rtol, atol) = (Some(c), Some(r), Some(a)),
        }
        let fold_share = |c: Option<(u64, u64)>| c.filter(|c| c.1 > 0).map(|(ex, all)| 1.0 - ex as f64 / all as f64);
        let f = fold_share(loaded.problem.flux.fold_counts());
        let exact = fold_share(loaded.problem.exact.as_ref().and_then(|e| e.fold_counts()));
        let e = sol.errors.as_ref();
        let ks = &loaded.kernel_settings;
        Summary {
            status: "ok",
            kpde_version: env!("CARGO_PKG_VERSION"),
            file: loaded.path.display().to_string(),
            title: loaded.problem.title.clone(),
            dim: loaded.problem.dim,
            points: sol.points,
            shape: sol.shape.clone(),
            h: loaded.h,
            eps: loaded.eps,
            half_width: sol.half_width,
            taps: sol.taps,
            initial_reconstruction_error: sol.initial_reconstruction,
            kernel: KernelSummary {
                base: ks.base.clone(),
                k: ks.k,
                order: ks.order,
                scales: ks.scales.clone(),
                reproduce: ks.reproduce,
                correction: sol.correction.clone(),
            },
            scheme: loaded.scheme_name.clone(),
            steps: sol.steps,
            dt: sol.dt,
            dt_min: sol.dt_min,
            dt_requested,
            dt_over_eps,
            cfl,
            rtol,
            atol,
            rejected_steps: sol.rejected_steps,
            rhs_evaluations: sol.rhs_evaluations,
            t_end: sol.t_end,
            wall_seconds: sol.wall_seconds,
            guard_seconds: sol.guard_seconds,
            threads: sol.threads,
            engine: sol.engine,
            engine_calibration: EngineCalibration {
                ratio: calibration.direct_over_fft,
                source: calibration.source_label(),
            },
            stable_dt: sol.stable.as_ref().map(|s| s.dt),
            stable_dt_lipschitz_points: sol.stable.as_ref().map(|s| s.non_finite).filter(|&n| n > 0),
            stable_dt_min: sol.stable_dt_min,
            linf_error: e.map(|e| e.linf_error),
            linf_error_t: e.map(|e| e.linf_error_t),
            linf_error_x: e.map(|e| e.linf_error_x.clone()),
            linf_coef_error: e.map(|e| e.linf_coef_error),
            linf_error_final: e.map(|e| e.linf_error_final),
            l2_error_final: e.map(|e| e.l2_error_final),
            linf_coef_error_final: e.map(|e| e.linf_coef_error_final),
            l2_coef_error_final: e.map(|e| e.l2_coef_error_final),
            problem_fnv1a64: format!("{:016x}", fnv1a64(loaded.text.as_bytes())),
            skip_empty: true,
            hoist: true,
            fold: true,
            fold_skipped: (f.is_some() || exact.is_some()).then_some(FoldSkipped { f, exact }),
            memory_estimate_bytes,
            boundary: loaded.problem.boundary.iter().map(|b| b.name()).collect(),
            warnings: sol.warnings.clone(),
            files: None,
            resumed: false,
            distribution: None,
            error_estimate: None,
            tolerance: None,
            total_seconds: sol.wall_seconds,
            solution: sol,
        }
    }

    /// As one JSON object (what `--json` prints).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a summary serialises")
    }

    /// What `kpde run` prints: the JSON object on one line, or the text.
    pub fn render(&self, json: bool) -> String {
        if json {
            format!("{}\n", self.to_json())
        } else {
            self.to_string()
        }
    }
}

/// linf_error as the text summary writes it (six digits after the point, `3.869761e-5`).
pub fn linf_error_text(v: f64) -> String {
    format!("{v:.6e}")
}

/// 64-bit FNV-1a hash (stable across versions and platforms), for provenance.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    })
}

impl std::fmt::Display for Summary {
    /// The text `kpde run` prints.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let sol = &self.solution;
        writeln!(f, "{}", self.title)?;
        writeln!(
            f,
            "  grid     {} points {:?}, h = {}, eps = {}, stencil m = {} ({} taps){}",
            self.points,
            self.shape,
            self.h,
            self.eps,
            self.half_width,
            self.taps,
            match self.kernel.reproduce {
                0 => String::new(),
                p => format!(", reproducing P = {p}"),
            }
        )?;
        let dt_text = if sol.dt_min < sol.dt * (1.0 - 1e-9) {
            format!("dt from {:.6e} to {:.6e}", sol.dt_min, sol.dt)
        } else {
            format!("dt = {:.6e}", sol.dt)
        };
        let (name, steps, t_end) = (&self.scheme, self.steps, self.t_end);
        match (&sol.stable, self.cfl, self.rtol.zip(self.atol)) {
            (Some(st), Some(cfl), Some((rtol, atol))) => writeln!(
                f,
                "  time     {name} adaptive (rtol {rtol:e}, atol {atol:e}, capped by cfl {cfl} × stable step {:.6e}): \
                 {steps} steps, {} rejected, {dt_text}, to t = {t_end}",
                st.dt, self.rejected_steps
            )?,
            (Some(st), Some(c), None) => writeln!(
                f,
                "  time     {name}: {steps} steps, {dt_text}, to t = {t_end} (cfl {c} × stable step, {:.6e} at t = 0, \
                 smallest {:.6e})",
                st.dt,
                sol.stable_dt_min.unwrap_or(st.dt)
            )?,
            _ => writeln!(f, "  time     {name}: {steps} steps, {dt_text}, to t = {t_end}")?,
        }
        match &sol.errors {
            Some(e) => {
                writeln!(
                    f,
                    "  error    linf_error {} (max over steps of |ρ − [ρ]|, worst at t = {:.4}, x = {:?})",
                    linf_error_text(e.linf_error),
                    e.linf_error_t,
                    e.linf_error_x
                )?;
                writeln!(
                    f,
                    "           linf_coef_error {:.6e}, at t_end: linf {:.6e}, l2 {:.6e}",
                    e.linf_coef_error, e.linf_error_final, e.l2_error_final
                )?;
            }
            None => writeln!(f, "  error    (no exact solution given)")?,
        }
        match &self.error_estimate {
            Some(e) => writeln!(f, "  estimate {e}")?,
            None => writeln!(f, "  estimate (turned off)")?,
        }
        if let Some(p) = &self.tolerance {
            writeln!(
                f,
                "  --tol    {:e}: chose h = {:.6e}, eps = {:.6e} (predicted error {:.2e}, {:.3} s) from {} pilots in {:.3} s",
                p.tol,
                p.h,
                p.eps,
                p.predicted_error,
                p.predicted_seconds,
                p.pilots.len(),
                p.pilot_seconds
            )?;
        }
        writeln!(
            f,
            "  cost     {:.3} s wall, {} right-hand sides, {} threads, engine {} (cost ratio {:.3}, {})",
            self.wall_seconds,
            self.rhs_evaluations,
            self.threads,
            self.engine,
            self.engine_calibration.ratio,
            self.engine_calibration.source
        )?;
        if let Some(fs) = &self.fold_skipped {
            let parts: Vec<String> = [("f", fs.f), ("exact", fs.exact)]
                .iter()
                .filter_map(|(k, v)| v.map(|v| format!("{:.0} % of {k}'s", 100.0 * v)))
                .collect();
            // With native code, programs without library calls are not analysed at all.
            let none = [fs.f, fs.exact].iter().all(|v| v.is_none_or(|v| v == 0.0));
            writeln!(
                f,
                "  folding  skipped {} instructions (constant over their blocks; --no-fold: none{})",
                parts.join(", "),
                if none {
                    "; native code runs call-free programs whole"
                } else {
                    ""
                }
            )?;
        }
        if let Some(d) = &self.distribution {
            writeln!(f, "  ranks    {} ({:?} blocks)", d.ranks, d.decomposition)?;
        }
        if self.boundary.contains(&"periodic") {
            writeln!(f, "  boundary {}", self.boundary.join(", "))?;
        }
        for w in &self.warnings {
            let kind = w.kind.name();
            writeln!(
                f,
                "  WARNING  {kind} guard at t = {:.6}: see summary.json \"warnings\"",
                w.t
            )?;
        }
        Ok(())
    }
}
