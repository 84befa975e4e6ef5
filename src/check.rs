//! `kpde check`: what the solver will do with a problem file, without solving — as a typed
//! [`CheckReport`] whose `Display` is the command's text.

use crate::calibrate::{Calibration, Source};
use crate::expr::names::{coord_name, grad_name, slot_name};
use crate::expr::Slot;
use crate::integrate::TimeStep;
use crate::rhs::Engine;
use crate::run::{format_bytes, RunError};
use crate::solve::initial_stable_step;
use crate::stability::StableStep;
use std::fmt;

/// What `kpde check` reports.
#[derive(Clone, Debug)]
pub struct CheckReport {
    /// The report's lines as `kpde check` prints them (label, text).
    pub lines: Vec<(String, String)>,
    /// Grid points per axis.
    pub shape: Vec<usize>,
    /// Stencil half-width m and taps.
    pub half_width: usize,
    /// Taps with non-zero weight.
    pub taps: usize,
    /// The engine the automatic choice (or the setting) gives.
    pub engine: &'static str,
    /// The stable step at t = 0, when it can be estimated.
    pub stable_dt: Option<f64>,
    /// The step the run starts with, and the number of steps (at least, when adaptive).
    pub dt: Option<f64>,
    /// Steps to t_end.
    pub steps: Option<u64>,
    /// The memory estimate per process (the figure the run's guard compares), bytes.
    pub memory_bytes: f64,
    /// Regime warnings.
    pub warnings: Vec<String>,
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (label, text) in &self.lines {
            writeln!(f, "{label:<13} {text}")?;
        }
        for w in &self.warnings {
            writeln!(f, "{:<13} {w}", "warning")?;
        }
        Ok(())
    }
}

/// Check `run`'s problem without solving: its engine setting (named as the user gave it in
/// `engine_name`) resolved with its calibration, the stable step, the memory estimate.
pub fn check(run: &crate::run::Run, engine_name: &str) -> Result<CheckReport, RunError> {
    let l = &run.loaded;
    let p = &l.problem;
    let dim = p.dim;
    let file = l.path.display().to_string();
    // The estimate the run's guard accepted (Run::new), the figure a run compares.
    let memory = &run.memory;
    let mut lines: Vec<(String, String)> = Vec::new();
    let mut put = |label: &str, text: String| lines.push((label.to_string(), text));
    put("problem", format!("{} ({file})", p.title));
    if let Some(plan) = &run.plan {
        let kind = match plan.reproduce {
            0 => "the plain kernel".to_string(),
            p => format!("the reproducing stencil P = {p}"),
        };
        put(
            "--tol",
            format!(
                "{:e}: chose {kind}, h = {:.6e}, eps = {:.6e} (predicted error {:.2e}, about {:.3} s), from {} pilots \
                 in {:.3} s; model {:.3e}·eps^{} + {:.3e}·h^{}/eps^{}",
                plan.tol,
                plan.h,
                plan.eps,
                plan.predicted_error,
                plan.predicted_seconds,
                plan.pilots.len(),
                plan.pilot_seconds,
                plan.model.c1,
                plan.model.a,
                plan.model.c2,
                plan.model.b,
                plan.model.c
            ),
        );
    }
    put("dimension", format!("{dim}"));
    put(
        "domain",
        format!("lower {:?}, upper {:?}, t_end = {}", p.lower, p.upper, p.t_end),
    );
    let grid = p.grid(l.h).map_err(|e| RunError::Refused {
        file: file.clone(),
        what: format!("discretisation.h: {e}"),
    })?;
    let shape = grid.shape().to_vec();
    let per_axis: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    put(
        "grid",
        format!("{} points ({} per axis), h = {}", grid.len(), per_axis.join(" × "), l.h),
    );
    let boundary: Vec<String> = (0..dim)
        .map(|d| match p.boundary[d] {
            crate::grid::Boundary::Zero => format!("zero (points i·h in [{}, {}])", p.lower[d], p.upper[d]),
            crate::grid::Boundary::Periodic => {
                format!(
                    "periodic (N = {} points i·h in [{}, {}))",
                    shape[d], p.lower[d], p.upper[d]
                )
            }
        })
        .collect();
    put("boundary", boundary.join("; "));
    let g = l.guards;
    put(
        "checks",
        format!(
            "edge {:?}, smoothness {:?}, every {} steps and at t_end (src/guards.rs)",
            g.edge, g.smoothness, g.every
        )
        .to_lowercase(),
    );
    let ks = &l.kernel_settings;
    put(
        "kernel",
        format!(
            "{} φ_{{{dim},{}}}, order {}, scales {:?}, support radius = eps = {}",
            ks.base, ks.k, ks.order, ks.scales, l.eps
        ),
    );
    let stencil = l
        .discretisation()
        .stencil()
        .expect("the loader built this stencil already");
    // The kernel's finest scale a_min·ε in grid spacings: below about one the sampled
    // combination's innermost term falls between the grid points.
    let finest = l.kernel.smallest_support() * l.eps / l.h;
    put(
        "stencil",
        format!(
            "m = {} (eps/h = {:.3}), {} taps with non-zero weight; the kernel's smallest scale has a support of \
             {finest:.2} h",
            stencil.half_width(),
            l.eps / l.h,
            stencil.taps()
        ),
    );
    if let Some(c) = stencil.correction() {
        put("reproduce", c.to_string());
    }
    // Continuation lines of a let-style expression line up under the text.
    let indent = " ".repeat(14);
    put("f", l.flux.expr.shared_display(&indent));
    put(
        "compiled f",
        format!(
            "{} vector instructions per block of {} points, {} registers",
            l.flux.instructions,
            crate::expr::BLOCK,
            l.flux.registers
        ),
    );
    if let Some((fields, left)) = l.flux.hoisted {
        put(
            "hoisted",
            format!(
                "{fields} sub-expression(s) of the coordinates alone, computed once per grid point \
                 ({left} instructions per block remain; --no-hoist: every stage)"
            ),
        );
    }
    if let Some((fields, left)) = l.flux.timed {
        put(
            "cached per t",
            format!(
                "{fields} sub-expression(s) of t and the coordinates alone, computed once per distinct t \
                 ({left} instructions per block remain; --no-hoist: every stage)"
            ),
        );
    }
    let native: Vec<String> = l
        .flux
        .native
        .iter()
        .map(|(what, b)| {
            let how = match b {
                Some(crate::expr::Backend::Avx512) => "AVX-512, 8 points at a time",
                Some(crate::expr::Backend::Avx2) => "AVX2, 4 points at a time",
                Some(crate::expr::Backend::Cranelift) => "Cranelift, 2 points at a time",
                None => "interpreted",
            };
            format!("{what}: {how}")
        })
        .collect();
    put("native code", native.join("; "));
    let reads: Vec<String> = l.flux.slots.iter().map(|s| slot_name(*s, dim)).collect();
    put(
        "f reads",
        if reads.is_empty() {
            "nothing (a constant)".into()
        } else {
            reads.join(", ")
        },
    );
    let yes = |b: bool| if b { "yes" } else { "no" };
    // [ρ] that f does not read is still computed where the run reads it (src/solve.rs): on
    // the evaluation at each step's start, for the errors, the guards and the snapshots.
    let observed = p.exact.is_some()
        || l.output.is_some()
        || l.guards.edge != crate::guards::GuardAction::Off
        || l.guards.smoothness != crate::guards::GuardAction::Off;
    let rho = if l.flux.slots.contains(&Slot::Rho) {
        "yes".to_string()
    } else if observed {
        "no (only at each step's start, for the error, guards or snapshots)".to_string()
    } else {
        "no".to_string()
    };
    let mut conv = vec![format!("[rho] {rho}")];
    for d in 0..dim {
        conv.push(format!(
            "d{}[rho] {}",
            coord_name(d, dim),
            yes(l.flux.slots.contains(&Slot::Grad(d)))
        ));
    }
    let needed = l
        .flux
        .slots
        .iter()
        .filter(|s| matches!(s, Slot::Rho | Slot::Grad(_)))
        .count();
    put(
        "convolutions",
        format!("{}  ({needed} of {} needed)", conv.join(", "), dim + 1),
    );
    let cal: &Calibration = &run.settings.calibration;
    let picked = run
        .settings
        .engine
        .resolve(&grid, &stencil, &p.flux.needs(), cal.direct_over_fft);
    let origin = match &cal.source {
        Source::BuiltIn => "built in; `kpde calibrate` measures this machine".to_string(),
        Source::File(p) => format!("calibrated, {}", p.display()),
        Source::Ignored(p, why) => format!("built in: {} ignored ({why})", p.display()),
        Source::Checkpoint => "from the checkpoint".to_string(),
    };
    let engine = if picked == Engine::Fft { "fft" } else { "direct" };
    put(
        "engine",
        format!(
            "{engine_name} → {engine} (direct/FFT cost ratio {:.3}, {origin})",
            cal.direct_over_fft
        ),
    );
    put("df/drho", l.flux.d_rho.shared_display(&indent));
    for d in 0..dim {
        put(
            &format!("df/d{}", grad_name(d, dim)),
            l.flux.d_grad[d].shared_display(&indent),
        );
    }
    put("initial", l.initial_expr.shared_display(&indent));
    put(
        "exact",
        match &l.exact_expr {
            Some(e) => e.shared_display(&indent),
            None => "(not given: no error report)".into(),
        },
    );
    let mut initial_warning = None;
    match crate::solve::initial_reconstruction(p, &l.discretisation()) {
        Ok((s0, x)) => {
            let limit = crate::guards::INITIAL_LIMIT;
            put(
                "initial data",
                format!(
                    "reconstructed with relative error max|rho0 - [rho0]|/max|rho0| = {s0:.3e} (worst at x = {x:?}; the \
                     run warns above {limit:.0e})"
                ),
            );
            if s0 > limit && l.guards.smoothness != crate::guards::GuardAction::Off {
                initial_warning = Some(format!(
                    "the initial data is reconstructed with a relative error of {s0:.2e} at x = {x:?}, above {limit:.0e}: \
                     the run will warn at t = 0 (see the guards in the README)"
                ));
            }
        }
        Err(e) => put("initial data", format!("not available: {e}")),
    }
    let estimate = initial_stable_step(p, &l.discretisation(), &l.tableau);
    let (mut dt_out, mut steps_out) = (None, None);
    match &estimate {
        Ok(st) => {
            // As the solver decides (src/solve.rs): no re-estimates when they would all
            // return this one.
            let frozen = p
                .derivatives
                .as_ref()
                .is_some_and(|d| crate::stability::frozen(&**d, st));
            put("stable step", stable_text(st, l.eps, &l.scheme_name));
            if st.non_finite > 0 {
                put(
                    "",
                    format!(
                        "({} grid points where a derivative of f is not finite: bounded by difference quotients of f)",
                        st.non_finite
                    ),
                );
            }
            let base = |c: f64| if st.dt.is_infinite() { c * l.eps } else { c * st.dt };
            let (dt, text) = match l.step {
                TimeStep::Fixed(dt) => (
                    dt,
                    format!("dt = {dt:.6e} (fixed; {:.2} × the stable step)", dt / st.dt),
                ),
                TimeStep::EpsFraction(c) => (c * l.eps, format!("dt = {:.6e} ({c} × eps)", c * l.eps)),
                TimeStep::Cfl(c) => (
                    base(c),
                    format!(
                        "dt = {:.6e} (cfl {c} × stable step; {})",
                        base(c),
                        if frozen {
                            "not re-estimated: the derivatives of f depend on x only"
                        } else {
                            "re-estimated every 10 steps"
                        }
                    ),
                ),
                TimeStep::Adaptive { cfl, rtol, atol } => (
                    base(cfl),
                    format!(
                        "adaptive, rtol {rtol:e}, atol {atol:e}; each step at most {:.6e} (cfl {cfl} × stable step)",
                        base(cfl)
                    ),
                ),
            };
            put("time step", text);
            let steps = ((p.t_end / dt) - 1e-9).ceil().max(1.0) as u64;
            put(
                "",
                format!(
                    "{}{steps} steps of {} ({} right-hand sides)",
                    if matches!(l.step, TimeStep::Adaptive { .. }) {
                        "at least "
                    } else {
                        ""
                    },
                    l.scheme_name,
                    steps * l.tableau.stages() as u64
                ),
            );
            (dt_out, steps_out) = (Some(dt), Some(steps));
        }
        Err(e) if e.is_input_error() => {
            return Err(RunError::Input {
                file,
                source: Box::new(e.clone()),
            })
        }
        Err(e) => put("stable step", format!("not available: {e}")),
    }
    put(
        "memory",
        format!(
            "≈ {} (the run's guard compares this with the limit{})",
            format_bytes(memory.bytes),
            run.settings
                .max_memory
                .map(|m| format!(" of {}", format_bytes(m)))
                .unwrap_or_default()
        ),
    );
    let stable_dt = estimate.as_ref().ok().map(|s| s.dt);
    let mut warnings =
        crate::stability::regime_warnings(l.h, l.eps, l.kernel_settings.reproduce, stable_dt, l.step.fixed());
    warnings.extend(initial_warning);
    Ok(CheckReport {
        lines,
        shape,
        half_width: stencil.half_width(),
        taps: stencil.taps(),
        engine,
        stable_dt,
        dt: dt_out,
        steps: steps_out,
        memory_bytes: memory.bytes,
        warnings,
    })
}

fn stable_text(st: &StableStep, eps: f64, scheme: &str) -> String {
    let sig: Vec<String> = st.sigma_grad.iter().map(|s| format!("{:.4}/eps", s * eps)).collect();
    let dg: Vec<String> = st.max_d_grad.iter().map(|v| format!("{v:.4e}")).collect();
    format!(
        "{:.6e} = {:.4}·eps at t = 0 ({scheme}: R_im = {:.4}, R_re = {:.4}; \
         max|df/d(grad rho)| = [{}], gradient symbol max = [{}]; max|df/drho| = {:.4e}, value symbol max = {:.4})",
        st.dt,
        st.dt / eps,
        st.r_imag,
        st.r_real,
        dg.join(", "),
        sig.join(", "),
        st.max_d_rho,
        st.sigma_values
    )
}
