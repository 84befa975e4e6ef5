//! The one run path: a loaded problem file and typed [`Settings`] in, a [`Summary`] out.
//!
//! Every front end — the `kpde run` command, its MPI form under `mpirun`, and library users —
//! goes through [`Run`]: it applies the resource guard, lists the regime warnings, chooses
//! the engine with the calibration it is handed, sets the skip/hoist/fold switches, runs the
//! one time loop ([`crate::solve::solve_on`]) with the snapshot writer and the caller's
//! progress callback, writes a checkpoint when the caller's [`Cancel`] token is set, and
//! writes `state.bin` and `summary.json` into the output directory when there is one.
//!
//! Values, not hidden I/O: the memory limit, the thread count and the engine calibration
//! are handed in ([`Settings`]); the summary records them. The library installs no signal
//! handlers: a front end sets the [`Cancel`] token (the CLI from SIGINT/SIGTERM/SIGUSR1).

pub mod checkpoint;
#[cfg(feature = "mpi")]
pub mod distributed;
mod summary;

pub use summary::{fnv1a64, linf_error_text, Distribution, EngineCalibration, FoldSkipped, KernelSummary, Summary};

use crate::calibrate::Calibration;
use crate::files::VtkEncoding;
use crate::grid::GridError;
use crate::guards::GuardWarning;
use crate::problem::load::{load_file, load_str, LoadError, Loaded, Overrides};
use crate::rhs::Engine;
use crate::solve::{solve_observed, Observer, SolveError, SolveOptions};
use crate::stencil::Stencil;
use checkpoint::ResumeInfo;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// How a run is carried out, beyond what the problem file says. `Default` is what `kpde
/// run` does without options, except that it sets no memory limit.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Worker threads (None: rayon's default, one per core).
    pub threads: Option<usize>,
    /// Convolution engine.
    pub engine: Engine,
    /// The engine cost ratio for [`Engine::Auto`] (the CLI reads `kpde calibrate`'s cache).
    pub calibration: Calibration,
    /// Skip work on zero windows and blocks (`--no-skip` turns it off).
    pub skip_empty: bool,
    /// Hoist sub-expressions of the coordinates alone (`--no-hoist`).
    pub hoist: bool,
    /// Fold compiled programs block by block (`--no-fold`).
    pub fold: bool,
    /// Refuse a run whose estimated memory per process is above this many bytes.
    pub max_memory: Option<f64>,
    /// MPI: overlap the halo exchange with the interior (`--no-overlap` turns it off).
    pub overlap_exchange: bool,
    /// The coefficients at t = 0 instead of ρ₀ at the grid points (row-major, the grid's
    /// length; one process only).
    pub initial: Option<Arc<[f64]>>,
    /// Write a checkpoint when interrupted (the Python binding turns this off when it was
    /// asked to write no files).
    pub write_checkpoint: bool,
    /// Estimate the error of \[ρ\] at t_end from companion solves
    /// ([`crate::accuracy::estimate`]; `--no-estimate` turns it off).
    pub estimate: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            threads: None,
            engine: Engine::Auto,
            calibration: Calibration::built_in(),
            skip_empty: true,
            hoist: true,
            fold: true,
            max_memory: None,
            overlap_exchange: true,
            initial: None,
            write_checkpoint: true,
            estimate: true,
        }
    }
}

/// A flag the library polls between steps: once set, the run stops at the end of the
/// current step with a checkpoint. Clones share the flag.
#[derive(Clone, Debug, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    /// A token that is not set.
    pub fn new() -> Cancel {
        Cancel::default()
    }
    /// Ask the run to stop.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    /// True once [`cancel`](Self::cancel) was called.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
    /// The flag itself (for a signal handler that only stores to it).
    pub fn flag(&self) -> Arc<AtomicBool> {
        self.0.clone()
    }
}

/// Progress reports during a run (after every accepted step); the default does nothing.
pub trait Progress: Send {
    /// Time reached, step number, dt and the step's error (with an exact solution).
    fn step(&mut self, _t: f64, _step: u64, _dt: f64, _linf_error: Option<f64>) {}
    /// A guard fired (it is also recorded in the summary's `warnings`).
    fn warning(&mut self, _warning: &GuardWarning) {}
    /// Whether this reporter takes frames at all (asked once, before the first step; the
    /// reconstruction is then computed at every step, which changes no value).
    fn takes_frames(&self) -> bool {
        false
    }
    /// Whether a frame of the solution at `t` is wanted (t = 0 is asked; `last`: the final
    /// step). When true, [`frame`](Self::frame) follows for the same step.
    fn wants_frame(&self, _t: f64, _last: bool) -> bool {
        false
    }
    /// A frame: coefficients ρ_i, reconstruction \[ρ\]_i and, if known, the exact solution
    /// at the grid points, row-major on the run's grid.
    fn frame(&mut self, _t: f64, _step: u64, _state: &[f64], _recon: &[f64], _exact: Option<&[f64]>) {}
}

/// No progress reports.
pub struct Quiet;
impl Progress for Quiet {}

/// When a progress report is due: at the first step, at the step that reaches t_end, and at
/// most every [`Throttle::PERIOD`] between (the CLI's bar and Python's callback alike).
#[derive(Debug, Clone)]
pub struct Throttle {
    last: Option<std::time::Instant>,
    t_end: f64,
}

impl Throttle {
    /// The least time between two reports other than the first and the last.
    pub const PERIOD: std::time::Duration = std::time::Duration::from_millis(100);

    /// A throttle for a run to `t_end`.
    pub fn new(t_end: f64) -> Throttle {
        Throttle { last: None, t_end }
    }

    /// Whether a step that reached `t` is reported now (and, if so, it counts as reported).
    pub fn due(&mut self, t: f64) -> bool {
        self.due_at(t, std::time::Instant::now())
    }

    /// [`due`](Self::due) at the instant `now`.
    pub fn due_at(&mut self, t: f64, now: std::time::Instant) -> bool {
        let last_step = t >= self.t_end * (1.0 - 1e-12);
        if !last_step
            && self
                .last
                .is_some_and(|l| now.saturating_duration_since(l) < Self::PERIOD)
        {
            return false;
        }
        self.last = Some(now);
        true
    }
}

/// A progress bar on stderr for a terminal (a [`Progress`] for command-line front ends;
/// nothing is shown when stderr is not a terminal or `talk` is false).
pub struct ProgressBar(Option<indicatif::ProgressBar>, f64, bool, Throttle);

impl ProgressBar {
    /// A bar from t = 0 to `t_end`, or none.
    pub fn new(talk: bool, t_end: f64) -> ProgressBar {
        use std::io::IsTerminal;
        if !talk || !std::io::stderr().is_terminal() {
            return ProgressBar(None, t_end, talk, Throttle::new(t_end));
        }
        let bar = indicatif::ProgressBar::new(1000);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} t = {msg} [{elapsed_precise}, ETA {eta}]")
                .expect("a valid template"),
        );
        bar.set_message(format!("0 / {t_end}"));
        ProgressBar(Some(bar), t_end, talk, Throttle::new(t_end))
    }

    /// Print the guards' warnings on stderr (`warning: …`) or not, whatever `talk` said
    /// (a `--json` run shows no bar but still warns).
    pub fn warnings(mut self, on: bool) -> ProgressBar {
        self.2 = on;
        self
    }
}

impl Progress for ProgressBar {
    fn warning(&mut self, w: &GuardWarning) {
        if self.2 {
            match &self.0 {
                Some(b) => b.suspend(|| eprintln!("warning: {w}")),
                None => eprintln!("warning: {w}"),
            }
        }
    }
    fn step(&mut self, t: f64, step: u64, _dt: f64, linf_error: Option<f64>) {
        if let Some(b) = &self.0 {
            if !self.3.due(t) {
                return;
            }
            b.set_position(((t / self.1).min(1.0) * 1000.0) as u64);
            let err = linf_error.map(|e| format!(", error {e:.3e}")).unwrap_or_default();
            b.set_message(format!("{t:.4} / {}{err} (step {step})", self.1));
        }
    }
}

impl Drop for ProgressBar {
    fn drop(&mut self) {
        if let Some(b) = &self.0 {
            b.finish_and_clear();
        }
    }
}

/// Why a run did not produce a summary. [`exit_code`](Self::exit_code) gives the CLI's class.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The problem file or an override is unusable.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// A setting or a resource limit refuses the run before it starts.
    #[error("{file}: {what}")]
    Refused {
        /// The file (or option) at fault.
        file: String,
        /// What is wrong and what to do.
        what: String,
    },
    /// The checkpoint to resume from cannot be used.
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    /// The solver refused its input (parameters, initial data, exact solution).
    #[error("{file}: {source}")]
    Input {
        /// The problem file.
        file: String,
        /// The solver's reason.
        source: Box<SolveError>,
    },
    /// The solve failed (blow-up, non-finite values, no stable step).
    #[error("{file}: the solve failed: {source}")]
    Failed {
        /// The problem file.
        file: String,
        /// The solver's reason.
        source: Box<SolveError>,
        /// The failure report written (summary.json, last_finite.csv), or why it was not
        /// ([`RunError::FailureReport`]).
        report: Result<Vec<PathBuf>, Box<RunError>>,
    },
    /// Stopped by the [`Cancel`] token, with a checkpoint (or the reason there is none).
    #[error("interrupted at t = {t} after step {step}; {}", match checkpoint {
        Ok(dir) => format!(
            "checkpoint{} in {}/checkpoint; continue with: {resume}",
            ranks.map(|n| format!(" of {n} ranks")).unwrap_or_default(),
            dir.display()
        ),
        Err(e) => format!("the checkpoint could not be written: {e}"),
    })]
    Interrupted {
        /// Time reached.
        t: f64,
        /// Steps taken.
        step: u64,
        /// The output directory holding `checkpoint/`, or why it could not be written.
        checkpoint: Result<PathBuf, Box<RunError>>,
        /// The command that continues the run.
        resume: String,
        /// The processes of a distributed run.
        ranks: Option<usize>,
    },
    /// Writing the results failed.
    #[error("could not write {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The snapshot writer failed (the solve went on; its first error), on this process or,
    /// in a distributed run, on rank `rank`.
    #[error("{}writing snapshots failed: {message}", rank.map(|r| format!("rank {r}: ")).unwrap_or_default())]
    Snapshots {
        /// The rank of a distributed run.
        rank: Option<usize>,
        /// The writer's first error.
        message: String,
    },
    /// The failure report of a failed solve could not be written.
    #[error("could not write the failure report into {dir}: {source}")]
    FailureReport {
        /// The output directory.
        dir: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Another rank of a distributed run failed to write its results.
    #[error("another rank could not write its results")]
    OtherRank,
}

impl RunError {
    /// The CLI's exit code: 2 bad input, 3 a failed solve or write, 130 interrupted.
    pub fn exit_code(&self) -> u8 {
        match self {
            RunError::Load(_) | RunError::Refused { .. } | RunError::Checkpoint(_) | RunError::Input { .. } => 2,
            RunError::Interrupted { .. } => 130,
            RunError::Failed { .. }
            | RunError::Write { .. }
            | RunError::Snapshots { .. }
            | RunError::FailureReport { .. }
            | RunError::OtherRank => 3,
        }
    }
}

/// Bytes as a number with a unit that shows it (B, KiB, MiB, GiB, TiB).
pub fn format_bytes(bytes: f64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = bytes;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{v:.0} B")
    } else {
        format!("{v:.3} {}", units[u])
    }
}

/// The memory a run holds at its peak, per process, and what it is made of.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryEstimate {
    /// Bytes per process.
    pub bytes: f64,
    /// Grid points (whole grid).
    pub points: f64,
    /// Stencil half-width m.
    pub half_width: usize,
    /// Offsets (2m + 1)ⁿ of the stencil's box.
    pub offsets: f64,
    /// Runge–Kutta stages.
    pub stages: usize,
    /// Processes sharing the grid.
    pub ranks: usize,
}

/// The memory estimate of `loaded` on `ranks` processes, without allocating anything: the
/// state, the stages and stage buffer of the integrator, the initial copy, \[ρ\] and ∇\[ρ\],
/// the coordinates, the exact values when errors are tracked, the flux's precomputed and
/// timed fields, the direct engine's padded array, the FFT engine's arrays (the real and
/// two complex work arrays and n + 1 transformed kernels on the padded grid), counted
/// whichever engine runs, and with an output directory two snapshot files' bytes. With
/// several processes each holds about its share.
pub fn memory_estimate(loaded: &Loaded, ranks: usize) -> Result<MemoryEstimate, GridError> {
    memory_estimate_at(loaded, loaded.h, loaded.eps, ranks)
}

/// [`memory_estimate`] with `h` and `eps` in place of the file's.
pub fn memory_estimate_at(loaded: &Loaded, h: f64, eps: f64, ranks: usize) -> Result<MemoryEstimate, GridError> {
    let p = &loaded.problem;
    let dim = p.dim;
    let grid = p.grid(h)?;
    let m = Stencil::half_width_for(loaded.kernel.support() * eps, h);
    let stages = loaded.tableau.stages();
    let n: f64 = grid.shape().iter().map(|&s| s as f64).product();
    let padded: f64 = grid.shape().iter().map(|&s| (s + 2 * m) as f64).product();
    // The state, stages and stage buffer, the initial copy, [ρ], ∇[ρ], the coordinates, the
    // exact values; the flux's precomputed fields, and its timed fields in two slots with a
    // stamp per point each.
    let timed = p.flux.timed_fields();
    let flux_fields = p.flux.precomputed_fields() + if timed > 0 { 2 * (timed + 1) } else { 0 };
    let vectors = (1 + stages + 3 + 2 * dim + usize::from(p.exact.is_some()) + flux_fields) as f64;
    let direct = 8.0 * (vectors * n + padded);
    let fft = padded * 8.0 + padded * 16.0 * (dim as f64 + 3.0) / 2.0;
    // Snapshots: the largest file's bytes twice (one being written in the background while
    // the next is made). CSV (1-D, 2-D): the coordinates and four columns, ≈ 24 bytes a
    // number; .vti (2-D, 3-D): four arrays of 8 bytes, or ≈ 24 as text.
    let snapshot_bytes = loaded.output.as_ref().map_or(0.0, |o| {
        let csv = if dim <= 2 { (dim + 4) as f64 * 24.0 } else { 0.0 };
        let vti = if dim >= 2 {
            4.0 * if o.vtk == VtkEncoding::Ascii { 24.0 } else { 8.0 }
        } else {
            0.0
        };
        2.0 * csv.max(vti) * n
    });
    let ranks = ranks.max(1);
    Ok(MemoryEstimate {
        bytes: (direct + fft + snapshot_bytes) / ranks as f64,
        points: n,
        half_width: m,
        offsets: (2.0 * m as f64 + 1.0).powi(dim as i32),
        stages,
        ranks,
    })
}

/// The machine's physical memory in bytes (Linux /proc/meminfo), if known.
pub fn physical_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// The default memory limit per process: 80 % of the machine's memory shared by the
/// `ranks_on_host` processes of this job on the machine (16 GiB in all if unknown).
pub fn default_memory_limit(ranks_on_host: usize) -> f64 {
    physical_memory().map_or(16.0 * 1024f64.powi(3), |b| 0.8 * b) / ranks_on_host.max(1) as f64
}

/// Refuse, before anything large is allocated, a run beyond the limits: a stencil box of
/// more than 2·10⁸ offsets (its construction alone would take minutes), or an estimated
/// memory per process above `max_memory`. Returns the estimate.
pub fn resource_guard(loaded: &Loaded, max_memory: Option<f64>, ranks: usize) -> Result<MemoryEstimate, RunError> {
    let file = loaded.path.display().to_string();
    let refused = |what: String| RunError::Refused {
        file: file.clone(),
        what,
    };
    let est = memory_estimate(loaded, ranks).map_err(|e| refused(format!("discretisation.h: {e}")))?;
    let dim = loaded.problem.dim;
    if est.offsets > 2e8 {
        return Err(refused(format!(
            "the stencil would have (2m+1)^{dim} = {:.3e} offsets (m = {}); the limit is 2e8 — \
             reduce eps/h (or use a coarser h)",
            est.offsets, est.half_width
        )));
    }
    match max_memory {
        Some(limit) if !(limit > 0.0 && limit.is_finite()) => Err(refused(format!(
            "--max-memory {}: expected a positive number of GiB",
            limit / 1024f64.powi(3)
        ))),
        Some(limit) if est.bytes > limit => Err(refused(format!(
            "the run needs about {}{} ({:.3e} grid points, stencil m = {}, {} stages), more than the limit of {}; \
             use a coarser h, a smaller box, or --max-memory GIB",
            format_bytes(est.bytes),
            if ranks > 1 {
                format!(" per rank on {ranks} ranks")
            } else {
                String::new()
            },
            est.points,
            est.half_width,
            est.stages,
            format_bytes(limit)
        ))),
        _ => Ok(est),
    }
}

/// A run, checked and ready: the loaded problem file, the settings and, when continuing
/// an interrupted run, its checkpoint.
pub struct Run {
    /// The problem file with the overrides applied.
    pub loaded: Loaded,
    /// How to run it.
    pub settings: Settings,
    /// The overrides the file was loaded with (recorded in a checkpoint).
    pub overrides: Overrides,
    /// The checkpoint being continued.
    pub resume: Option<ResumeInfo>,
    /// The memory estimate the guard accepted.
    pub memory: MemoryEstimate,
    /// What `--tol` chose ([`Run::plan_tolerance`]).
    pub plan: Option<crate::accuracy::Plan>,
}

impl Run {
    /// Load `path` with `overrides` and check the run against `settings` on `ranks`
    /// processes.
    pub fn load(path: &Path, overrides: Overrides, settings: Settings, ranks: usize) -> Result<Run, RunError> {
        let loaded = load_file(path, &overrides)?;
        Run::new(loaded, overrides, settings, None, ranks)
    }

    /// Continue the run interrupted in the output directory `dir` (its problem text,
    /// overrides and switches come from the checkpoint; `settings` gives the memory limit).
    /// `rank` names the state file of a distributed run's process.
    pub fn resume(dir: &Path, settings: Settings, ranks: usize, rank: Option<usize>) -> Result<Run, RunError> {
        let info = ResumeInfo::read(dir, ranks, rank)?;
        let overrides = Overrides {
            out: Some(dir.to_path_buf()),
            ..info.overrides.clone()
        };
        let mut loaded = load_str(&info.text, &info.file, &overrides)?;
        loaded.path = PathBuf::from(&info.file);
        let settings = info.settings(settings)?;
        Run::new(loaded, overrides, settings, Some(info), ranks)
    }

    /// Check a loaded file: thread count, resources, the output directory.
    pub fn new(
        loaded: Loaded,
        overrides: Overrides,
        settings: Settings,
        resume: Option<ResumeInfo>,
        ranks: usize,
    ) -> Result<Run, RunError> {
        if settings.threads == Some(0) {
            return Err(RunError::Refused {
                file: "--threads 0".into(),
                what: "expected a positive number of worker threads".into(),
            });
        }
        if ranks > 1 && loaded.tol.is_some() {
            return Err(RunError::Refused {
                file: loaded.path.display().to_string(),
                what: "--tol / discretisation.tol: not available in distributed runs; plan on one process \
                       (kpde check FILE --tol T prints the choice) and give its h and eps"
                    .into(),
            });
        }
        let memory = resource_guard(&loaded, settings.max_memory, ranks)?;
        if let Some(out) = &loaded.output {
            crate::files::check_writable(&out.dir).map_err(|e| RunError::Refused {
                file: loaded.path.display().to_string(),
                what: format!("output directory '{}' is not writable: {e}", out.dir.display()),
            })?;
        }
        Ok(Run {
            loaded,
            settings,
            overrides,
            resume,
            memory,
            plan: None,
        })
    }

    /// With a tolerance (`--tol`, `[discretisation] tol`): solve the pilots, choose (h, ε)
    /// ([`crate::accuracy::plan`]) and make them this run's, under the memory guard. Without
    /// one, nothing. Refused (exit 2) when the choice needs more memory than the limit or no
    /// choice meets the tolerance.
    pub fn plan_tolerance(&mut self) -> Result<(), RunError> {
        let Some(tol) = self.loaded.tol else {
            return Ok(());
        };
        let file = self.loaded.path.display().to_string();
        if self.resume.is_some() {
            return Ok(());
        }
        let options = self.solve_options();
        let l = &self.loaded;
        let limit = self.settings.max_memory;
        // Pilots stop refining once the choice would not fit in memory (it is refused below).
        let fits = |h: f64, eps: f64| {
            memory_estimate_at(l, h, eps, 1).is_ok_and(|m| limit.is_none_or(|lim| m.bytes <= lim) && m.offsets <= 2e8)
        };
        let disc = l.discretisation();
        let plan =
            crate::accuracy::plan(&crate::accuracy::PlanRequest::of(l, &disc, &options, tol, &fits)).map_err(|e| {
                RunError::Refused {
                    file: file.clone(),
                    what: e.to_string(),
                }
            })?;
        self.loaded.h = plan.h;
        self.loaded.eps = plan.eps;
        self.loaded.kernel_settings.reproduce = plan.reproduce;
        self.memory = resource_guard(&self.loaded, self.settings.max_memory, 1).map_err(|e| match e {
            RunError::Refused { what, .. } => RunError::Refused {
                file: file.clone(),
                what: format!(
                    "--tol {tol:e} needs h = {:.6e}, eps = {:.6e} (predicted error {:.2e}); {what}",
                    plan.h, plan.eps, plan.predicted_error
                ),
            },
            e => e,
        })?;
        // A checkpoint of this run records the choice, not the tolerance: resuming continues
        // at these h and ε without planning again.
        self.overrides.h = Some(format!("{:e}", plan.h));
        self.overrides.eps = Some(format!("{:e}", plan.eps));
        self.overrides.set.push(format!("kernel.reproduce={}", plan.reproduce));
        self.overrides.tol = None;
        self.plan = Some(plan);
        Ok(())
    }

    /// Warnings about the regime of the discretisation (eps/h, a fixed step above the stable
    /// one); the front end shows them.
    pub fn warnings(&self) -> Vec<String> {
        let l = &self.loaded;
        let fixed = l.step.fixed();
        // The stable step is quoted only against a fixed dt; with cfl it sets the step.
        let stable = fixed.and_then(|_| {
            crate::solve::initial_stable_step(&l.problem, &l.discretisation(), &l.tableau)
                .ok()
                .map(|s| s.dt)
        });
        crate::stability::regime_warnings(l.h, l.eps, l.kernel_settings.reproduce, stable, fixed)
    }

    /// The solver's options for this run.
    pub fn solve_options(&self) -> SolveOptions {
        let l = &self.loaded;
        let s = &self.settings;
        SolveOptions {
            tableau: l.tableau.clone(),
            time_step: l.step,
            threads: s.threads,
            track_errors: true,
            max_growth: l.max_growth,
            engine: s.engine,
            direct_over_fft: s.calibration.direct_over_fft,
            skip_empty: s.skip_empty,
            hoist: s.hoist,
            fold: s.fold,
            resume: self.resume.as_ref().map(|r| Arc::new(r.solver.clone())),
            overlap_exchange: s.overlap_exchange,
            guards: l.guards,
            initial: s.initial.clone(),
            ..SolveOptions::default()
        }
    }

    /// The output directory: the file's `[output] dir` (or `--out`).
    pub fn output_dir(&self) -> Option<&Path> {
        self.loaded.output.as_ref().map(|o| o.dir.as_path())
    }

    /// Where an interrupted run leaves its checkpoint: its output directory, or `out/STEM`.
    pub fn checkpoint_dir(&self) -> PathBuf {
        self.output_dir().map(Path::to_path_buf).unwrap_or_else(|| {
            let stem = self
                .loaded
                .path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            PathBuf::from(format!("out/{stem}"))
        })
    }

    /// The summary of a finished solve, with the switches and the calibration.
    pub fn summary(&self, sol: crate::solve::Solution) -> Summary {
        let mut s = Summary::new(&self.loaded, sol, &self.settings.calibration, self.memory.bytes);
        s.skip_empty = self.settings.skip_empty;
        s.hoist = self.settings.hoist;
        s.fold = self.settings.fold;
        s.resumed = self.resume.is_some();
        if let Some(p) = &self.plan {
            s.total_seconds += p.pilot_seconds;
            s.tolerance = Some(p.clone());
        }
        s
    }

    /// The head of the failure report's summary.json.
    pub(crate) fn failure_head(&self, warnings: &[GuardWarning]) -> serde_json::Value {
        let l = &self.loaded;
        serde_json::json!({
            "warnings": warnings,
            "status": "failed",
            "kpde_version": env!("CARGO_PKG_VERSION"),
            "file": l.path.display().to_string(),
            "title": l.problem.title,
            "h": l.h,
            "eps": l.eps,
            "scheme": l.scheme_name,
        })
    }

    /// A solver error as the run's error: bad input, or a failure with its report written
    /// into the output directory.
    pub(crate) fn failure(&self, e: SolveError, warnings: &[GuardWarning]) -> RunError {
        let file = self.loaded.path.display().to_string();
        if e.is_input_error() {
            return RunError::Input {
                file,
                source: Box::new(e),
            };
        }
        let report = match self.output_dir() {
            Some(dir) => {
                let p = &self.loaded.problem;
                let grid = p.grid(self.loaded.h).ok();
                crate::output::write_failure(dir, self.failure_head(warnings), grid.as_ref(), &e).map_err(|source| {
                    Box::new(RunError::FailureReport {
                        dir: dir.to_path_buf(),
                        source,
                    })
                })
            }
            None => Ok(Vec::new()),
        };
        RunError::Failed {
            file,
            source: Box::new(e),
            report,
        }
    }

    /// Solve on this process, reporting to `progress`, stopping when `cancel` is set.
    pub fn execute(&self, progress: &mut dyn Progress, cancel: &Cancel) -> Result<Summary, RunError> {
        let l = &self.loaded;
        let grid = l.problem.grid(l.h).map_err(|e| RunError::Refused {
            file: l.path.display().to_string(),
            what: format!("discretisation.h: {e}"),
        })?;
        let writer = l.output.as_ref().map(|o| {
            crate::output::snapshots::SnapshotWriter::new(&o.dir, grid.clone(), o.every, true, &l.problem.title)
                .vtk_encoding(o.vtk)
        });
        let mut observer = RunObserver::new(writer, progress, cancel, self.resume.as_ref())?;
        observer.keep_final = self.settings.estimate;
        let options = self.solve_options();
        let result = solve_observed(&l.problem, &l.discretisation(), &options, &mut observer);
        let sol = match result {
            Ok(s) => s,
            Err(SolveError::Interrupted { t, step, checkpoint }) => {
                let snapshots = observer.writer.as_mut().map(|w| w.export_state());
                let dir = self.checkpoint_dir();
                let info = ResumeInfo::of(self, &checkpoint, snapshots);
                let written = if self.settings.write_checkpoint {
                    info.write(&dir, &checkpoint.state, None)
                        .map(|()| dir.clone())
                        .map_err(Box::new)
                } else {
                    Err(Box::new(RunError::Refused {
                        file: self.loaded.path.display().to_string(),
                        what: "no checkpoint written (the caller asked for no files)".into(),
                    }))
                };
                return Err(RunError::Interrupted {
                    t,
                    step,
                    checkpoint: written,
                    resume: format!("kpde run --resume {}", dir.display()),
                    ranks: None,
                });
            }
            Err(e) => return Err(self.failure(e, &observer.warnings)),
        };
        let work = crate::accuracy::work_of(&sol);
        let mut summary = self.summary(sol);
        if let Some(recon) = observer.final_recon.take() {
            summary.error_estimate = Some(crate::accuracy::estimate(&crate::accuracy::RunResult {
                problem: &l.problem,
                disc: &l.discretisation(),
                options: &options,
                order: l.kernel_settings.order,
                recon: &recon,
                wall_seconds: summary.wall_seconds,
                work,
            }));
            summary.total_seconds += summary.error_estimate.as_ref().map_or(0.0, |e| e.seconds);
        }
        if let Some(w) = observer.writer.as_mut() {
            w.finish();
            if let Some(e) = &w.error {
                return Err(RunError::Snapshots {
                    rank: None,
                    message: e.clone(),
                });
            }
            summary.files = Some(
                w.files
                    .iter()
                    .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect(),
            );
        }
        if let Some(dir) = self.output_dir() {
            // The final coefficients, little-endian f64 (for exact comparisons and restarts).
            write(&dir.join("state.bin"), &state_bytes(&summary.solution.state))?;
            if self.resume.is_some() {
                let _ = std::fs::remove_dir_all(dir.join("checkpoint"));
            }
            write_summary(dir, &summary)?;
        }
        Ok(summary)
    }
}

/// Little-endian f64 bytes.
pub fn state_bytes(state: &[f64]) -> Vec<u8> {
    state.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Write `bytes` atomically, as a [`RunError::Write`] on failure.
pub(crate) fn write(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    crate::files::write_atomic(path, bytes).map_err(|source| RunError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// `summary.json` in `dir`.
pub(crate) fn write_summary(dir: &Path, summary: &Summary) -> Result<(), RunError> {
    let text = serde_json::to_string_pretty(summary).expect("a summary serialises") + "\n";
    write(&dir.join("summary.json"), text.as_bytes())
}

/// The observer of a run: snapshots, the caller's progress, the cancellation token.
pub(crate) struct RunObserver<'a> {
    pub(crate) writer: Option<crate::output::snapshots::SnapshotWriter>,
    progress: &'a mut dyn Progress,
    cancel: &'a Cancel,
    /// The guards' warnings so far (a resumed run starts with the interrupted run's).
    pub(crate) warnings: Vec<GuardWarning>,
    /// Keep \[ρ\] of the final step (for the error estimate).
    pub(crate) keep_final: bool,
    /// It, once the run has finished.
    pub(crate) final_recon: Option<Vec<f64>>,
    /// Whether the snapshot writer asked for the snapshot being delivered.
    writer_wants: std::cell::Cell<bool>,
    /// Whether the progress reporter asked for it as a frame.
    frame_wants: std::cell::Cell<bool>,
    /// Whether the progress reporter takes frames.
    takes_frames: bool,
}

impl<'a> RunObserver<'a> {
    pub(crate) fn new(
        mut writer: Option<crate::output::snapshots::SnapshotWriter>,
        progress: &'a mut dyn Progress,
        cancel: &'a Cancel,
        resume: Option<&ResumeInfo>,
    ) -> Result<Self, RunError> {
        if let (Some(w), Some(Some(state))) = (writer.as_mut(), resume.map(|r| &r.snapshots)) {
            w.restore_state(state).map_err(checkpoint::CheckpointError::Snapshots)?;
        }
        Ok(RunObserver {
            writer,
            cancel,
            warnings: resume.map(|r| r.solver.guards.warnings.clone()).unwrap_or_default(),
            keep_final: false,
            final_recon: None,
            writer_wants: std::cell::Cell::new(false),
            frame_wants: std::cell::Cell::new(false),
            takes_frames: progress.takes_frames(),
            progress,
        })
    }
}

impl Observer for RunObserver<'_> {
    fn step(&mut self, t: f64, step: u64, dt: f64, linf_error: Option<f64>) {
        if let Some(w) = self.writer.as_mut() {
            w.step(t, step, dt, linf_error);
        }
        self.progress.step(t, step, dt, linf_error);
    }
    fn wants_snapshot(&self, t: f64, last: bool) -> bool {
        let writer = self.writer.as_ref().is_some_and(|w| w.wants_snapshot(t, last));
        self.writer_wants.set(writer);
        let frame = self.takes_frames && self.progress.wants_frame(t, last);
        self.frame_wants.set(frame);
        writer || frame || (self.keep_final && last)
    }
    fn needs_reconstruction(&self) -> bool {
        self.writer.is_some() || self.keep_final || self.takes_frames
    }
    fn should_stop(&self) -> bool {
        self.cancel.is_cancelled()
    }
    fn warning(&mut self, w: &GuardWarning) {
        self.warnings.push(w.clone());
        self.progress.warning(w);
    }
    fn snapshot(&mut self, t: f64, step: u64, state: &[f64], recon: &[f64], exact: Option<&[f64]>) {
        if let Some(w) = self.writer.as_mut().filter(|_| self.writer_wants.get()) {
            w.snapshot(t, step, state, recon, exact);
        }
        if self.frame_wants.get() {
            self.progress.frame(t, step, state, recon, exact);
        }
        if self.keep_final {
            // The last snapshot delivered is the final step's.
            self.final_recon = Some(recon.to_vec());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Throttle;
    use std::time::{Duration, Instant};

    #[test]
    fn the_throttle_reports_the_first_and_last_steps_and_at_most_every_period_between() {
        let start = Instant::now();
        let at = |ms: u64| start + Duration::from_millis(ms);
        let mut th = Throttle::new(1.0);
        // A run of 30 steps of 1 ms each: the first and the last are reported, nothing between.
        let due: Vec<bool> = (1..=30).map(|k| th.due_at(k as f64 / 30.0, at(k))).collect();
        assert!(due[0] && due[29], "{due:?}");
        assert_eq!(due.iter().filter(|&&d| d).count(), 2, "{due:?}");
        // A run of 1000 steps of 1 ms: a report when 100 ms have passed since the last.
        let mut th = Throttle::new(1.0);
        let reported: Vec<u64> = (1..=1000u64).filter(|&k| th.due_at(k as f64 / 1000.0, at(k))).collect();
        assert_eq!(reported.first(), Some(&1));
        assert_eq!(reported.last(), Some(&1000));
        for w in reported.windows(2) {
            assert!(w[1] - w[0] >= 100 || w[1] == 1000, "{reported:?}");
        }
        // 1, 101, ..., 901 and the last.
        assert_eq!(reported.len(), 11, "{reported:?}");
    }
}
