//! The `kpde` command line: arguments → validated run configuration → library call.
//!
//! Exit codes: 0 success, 2 bad input (file, expression, option), 3 the solve failed.

use clap::{Args, Parser, Subcommand};
use kpde::expr::names::slot_name;
use kpde::expr::Slot;
use kpde::integrate::Tolerance;
use kpde::problem::load::{load_file, Loaded, Overrides, StepChoice};
use kpde::rhs::Engine;
use kpde::solve::{initial_stable_step, memory_estimate, solve, solve_observed, Observer, SolveOptions};
use kpde::stencil::Stencil;
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  kpde run problems/burgers.kpde                         solve with the file's settings
  kpde run problems/burgers.kpde --h 2^-12 --eps 2^-7 --json
                                                         override h and ε, print one JSON object
  kpde check problems/burgers.kpde                       show what the solver will do

Exit codes: 0 success, 2 bad input (file, expression, option), 3 the solve failed.";

const RUN_EXAMPLES: &str = "\
Examples:
  kpde run problems/burgers.kpde
  kpde run problems/burgers_b.kpde --h 2^-12 --eps 2^-8 --json
  kpde run problems/burgers.kpde --dt 2^-14 --scheme ssprk3 --out out/ssp
  kpde run problems/burgers.kpde --set kernel.order=6 --set params.delta=0.4

Values of --h, --eps, --t-end, --dt and --cfl are numbers or constant expressions
(2^-13, pi/8, or names from the file's [params]). A command-line value replaces the
file's; --dt replaces a dt or cfl from [time], and likewise --cfl. Any other value of the
file can be replaced with --set KEY=VALUE (dotted TOML key, TOML value).";

const CHECK_EXAMPLES: &str = "\
Example:
  kpde check problems/burgers.kpde --h 2^-10

Prints the dimension, the grid, the stencil, which convolutions f needs, f after
simplification, ∂f/∂ρ and ∂f/∂(∇ρ), the stable time step and the memory the run takes.";

#[derive(Parser)]
#[command(name = "kpde", version, about = "Kernel-based solver for ∂t ρ + f(t, x, ρ, ∇ρ) = 0", after_help = EXAMPLES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve a problem file.
    #[command(after_help = RUN_EXAMPLES)]
    Run(RunArgs),
    /// Validate a problem file and print what the solver will do, without solving.
    #[command(after_help = CHECK_EXAMPLES)]
    Check(CommonArgs),
    /// Run a problem over a table of (h, ε) and fit the paper's error model.
    #[command(after_help = SWEEP_EXAMPLES)]
    Sweep(SweepArgs),
    /// Work-precision study: error against wall time over a list of (h, ε).
    #[command(after_help = BENCH_EXAMPLES)]
    Bench(BenchArgs),
    /// Show a kernel: formula, coefficients, weights, support, smoothness, moments, plot.
    #[command(
        after_help = "Example:\n  kpde kernels --dim 1 --k 2 --order 4 --plot k.png   (the paper's Figure 1 kernel)"
    )]
    Kernels(KernelArgs),
    /// Re-draw the pictures of a run from its saved snapshots (CSV) and errors.csv.
    #[command(
        after_help = "Example:\n  kpde plot out/transport_rotation_2d --gif   (also an animated GIF of the 2-D snapshots)"
    )]
    Plot(PlotArgs),
    /// Write a commented template problem file that runs as written.
    #[command(after_help = "Example:\n  kpde new my_problem --dim 2 && kpde run my_problem.kpde")]
    New(NewArgs),
    /// Measure this machine's direct/FFT cost ratio for the automatic engine choice and
    /// store it in kpde's cache directory ($KPDE_CACHE_DIR, else $XDG_CACHE_HOME/kpde, else
    /// ~/.cache/kpde); later runs read it.
    #[command(
        after_help = "Example:\n  kpde calibrate            (about a second; `kpde check FILE` then shows the ratio in use)"
    )]
    Calibrate(CalibrateArgs),
}

#[derive(Args)]
struct CalibrateArgs {
    /// Measure and print, but do not write the file.
    #[arg(long)]
    dry_run: bool,
}

fn calibrate(args: CalibrateArgs) -> ExitCode {
    let before = kpde::calibrate::load();
    let (ms, ratio) = kpde::calibrate::measure();
    for m in &ms {
        println!(
            "m = {:<4} {} points: direct {:.3} ms, fft {:.3} ms per evaluation -> ratio {:.3}",
            m.m,
            m.points,
            1e3 * m.direct_seconds,
            1e3 * m.fft_seconds,
            m.ratio
        );
    }
    println!(
        "direct/FFT cost ratio {ratio:.3} (in use before: {:.3}, built in: {:.3}; fastest of 9 calls each, \
         so run it on an otherwise idle machine)",
        before.direct_over_fft,
        kpde::calibrate::BUILT_IN
    );
    if args.dry_run {
        return ExitCode::SUCCESS;
    }
    match kpde::calibrate::save(ratio, &ms) {
        Ok(p) => {
            println!("wrote {}", p.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

#[derive(Args)]
struct KernelArgs {
    /// Space dimension n.
    #[arg(long, default_value_t = 1)]
    dim: usize,
    /// Smoothness parameter k of φ_{n,k}.
    #[arg(long, default_value_t = 2)]
    k: usize,
    /// Order (even).
    #[arg(long, default_value_t = 4)]
    order: usize,
    /// Scales a_j (comma-separated; default 1, 4/5, 3/5, …).
    #[arg(long)]
    scales: Option<String>,
    /// Plot η and η' into this PNG (or SVG, by the extension).
    #[arg(long)]
    plot: Option<PathBuf>,
}

#[derive(Args)]
struct PlotArgs {
    /// The output directory of a run.
    dir: PathBuf,
    /// Also write snapshots.gif (2-D).
    #[arg(long)]
    gif: bool,
}

#[derive(Args)]
struct NewArgs {
    /// Name of the problem (the file is NAME.kpde unless NAME ends in .kpde).
    name: String,
    /// Space dimension (1, 2 or 3).
    #[arg(long, default_value_t = 1)]
    dim: usize,
    /// Overwrite an existing file.
    #[arg(long)]
    force: bool,
}

const BENCH_EXAMPLES: &str = "\
Examples:
  kpde bench problems/burgers.kpde
  kpde bench problems/burgers.kpde --h 2^-10,2^-12,2^-14 --eps 2^-6,2^-7,2^-8 --engine direct

--h and --eps are paired in order (the i-th h with the i-th eps). Without them: the file's
(h, eps) and two coarser levels, (4h, 2 eps) and (2h, sqrt(2) eps). Each run prints and
writes (bench.csv, bench.png in --out, default out/bench-<file>) the error, wall time,
points, steps, taps and multiply-adds per second (the direct sum's count: (n + 1) per
(k, -k) pair and point; for the FFT engine the same count is the direct-equivalent rate).";

#[derive(Args)]
struct BenchArgs {
    /// The problem file (with `exact`).
    file: PathBuf,
    /// Values of h, comma-separated (paired with --eps).
    #[arg(long, allow_hyphen_values = true)]
    h: Option<String>,
    /// Values of ε, comma-separated.
    #[arg(long, allow_hyphen_values = true)]
    eps: Option<String>,
    /// Convolution engine: direct, fft or auto.
    #[arg(long, default_value = "auto")]
    engine: String,
    /// Worker threads.
    #[arg(long)]
    threads: Option<usize>,
    /// Output directory.
    #[arg(long)]
    out: Option<PathBuf>,
}

const SWEEP_EXAMPLES: &str = "\
Examples:
  kpde sweep problems/burgers.kpde --h 2^-9:2^-12 --eps 2^-6:2^-9
  kpde sweep problems/burgers.kpde --paper-table --h 2^-9:2^-14      the paper's Table 3, rows h >= 2^-14
  kpde sweep problems/burgers_b.kpde --paper-table                   all 46 entries of Table 4 (hours)

A range A:B is every power of two from A to B; a list is comma-separated. Pairs with
eps <= h are skipped. --paper-table runs the entries the paper printed for the file's
series (A: order-4 kernel from phi_{1,2}; B: phi_{1,1}), with the paper's dt = 0.05 eps,
and compares each entry with the paper's value. The table (CSV, Markdown), the fit and a
heat map of log10(error) go to --out (default out/sweep-<file name>).";

#[derive(Args)]
struct SweepArgs {
    /// The problem file (it must give `exact`).
    file: PathBuf,
    /// Values of h: A:B (powers of two from A to B) or a comma-separated list.
    #[arg(long, allow_hyphen_values = true, value_name = "RANGE")]
    h: Option<String>,
    /// Values of ε, like --h.
    #[arg(long, allow_hyphen_values = true, value_name = "RANGE")]
    eps: Option<String>,
    /// Refine along h = ε/R instead of over a table: one run per ε of --eps, and the observed
    /// order of the error in ε between successive levels.
    #[arg(long, value_name = "R", conflicts_with_all = ["h", "paper_table"])]
    ratio: Option<f64>,
    /// Omit pairs with ε ≤ h from the table instead of listing them as skipped.
    #[arg(long)]
    only_eps_above_h: bool,
    /// Run the entries of the paper's table for this file's series (restricted by --h/--eps if given).
    #[arg(long)]
    paper_table: bool,
    /// With --paper-table: solve nothing, fit the paper's printed values (the fit's check).
    #[arg(long, requires = "paper_table")]
    fit_paper_values: bool,
    /// Print each entry beside the paper's value (`paper`).
    #[arg(long, value_name = "WHAT")]
    compare: Option<String>,
    /// Fixed dt = C·ε (default: the paper's 0.05 with --paper-table, else the file's time step).
    #[arg(long, value_name = "C")]
    dt_over_eps: Option<f64>,
    /// Output directory.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Entries run side by side (when each is small).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Replace a value of the file (as for run).
    #[arg(long, value_name = "KEY=VALUE", allow_hyphen_values = true)]
    set: Vec<String>,
    /// No progress lines on stderr.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
struct CommonArgs {
    /// The problem file (.kpde, TOML).
    file: Option<PathBuf>,
    /// Grid spacing h (replaces [discretisation] h).
    #[arg(long, allow_hyphen_values = true, value_name = "H")]
    h: Option<String>,
    /// Kernel scale ε (replaces [discretisation] eps).
    #[arg(long, allow_hyphen_values = true, value_name = "E")]
    eps: Option<String>,
    /// Final time (replaces [domain] t_end).
    #[arg(long = "t-end", allow_hyphen_values = true, value_name = "T")]
    t_end: Option<String>,
    /// A fixed time step (replaces [time] dt or cfl).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "cfl", value_name = "DT")]
    dt: Option<String>,
    /// Fraction of the computed stable step (replaces [time] dt or cfl).
    #[arg(long, allow_hyphen_values = true, value_name = "C")]
    cfl: Option<String>,
    /// Runge–Kutta method: rk4, ssprk3, euler.
    #[arg(long, value_name = "S")]
    scheme: Option<String>,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Convolution engine: direct, fft or auto (the cost model's choice; default).
    #[arg(long, value_name = "E", default_value = "auto")]
    engine: String,
    /// Convolve also where the state is zero (turns off the empty-window skip).
    #[arg(long)]
    no_skip: bool,
    /// Evaluate the parts of f that depend on the coordinates alone at every stage instead
    /// of once per grid point at start-up (results are the same, bitwise).
    #[arg(long)]
    no_hoist: bool,
    /// Evaluate f and the exact solution in full on every block of points, instead of
    /// first carrying each block's input ranges through them and skipping what is constant
    /// there (results are the same, bitwise).
    #[arg(long)]
    no_fold: bool,
    /// Refuse runs estimated to need more memory than this (GiB; default 80 % of the
    /// machine's memory).
    #[arg(long, value_name = "GIB")]
    max_memory: Option<f64>,
    /// Replace any value of the file: --set kernel.order=6, --set params.delta=0.25,
    /// --set 'pde.f="rho_x"' (repeatable; applied after the file, before the options above).
    #[arg(long, value_name = "KEY=VALUE", allow_hyphen_values = true)]
    set: Vec<String>,
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Output directory (replaces [output] dir); summary.json is written there.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout (messages go to stderr).
    #[arg(long)]
    json: bool,
    /// No messages on stderr except errors.
    #[arg(long)]
    quiet: bool,
    /// Continue an interrupted run from the checkpoint in its output directory (no FILE).
    #[arg(long, value_name = "OUT_DIR", conflicts_with = "file")]
    resume: Option<PathBuf>,
    /// Under mpirun: compute every rank's whole extended box after the halo exchange,
    /// instead of only its own points with the interior computed during the exchange (for
    /// comparisons; results are the same).
    #[arg(long)]
    no_overlap: bool,
}

/// Set by SIGINT/SIGTERM/SIGUSR1; the run stops at the end of the current step.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, std::sync::atomic::Ordering::SeqCst);
}

fn install_signal_handlers() {
    #[cfg(unix)]
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        let h = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGINT, h);
        libc::signal(libc::SIGTERM, h);
        // OpenMPI's mpirun forwards SIGUSR1 to every rank (SIGINT it turns into SIGTERM
        // followed by SIGKILL), so this is the signal to checkpoint a distributed run.
        libc::signal(libc::SIGUSR1, h);
    }
}

fn file_arg(c: &CommonArgs, cmd: &str) -> Result<PathBuf, ExitCode> {
    c.file
        .clone()
        .ok_or_else(|| bad_input(format!("kpde {cmd}: give a problem file (see 'kpde {cmd} --help')")))
}

fn overrides(c: &CommonArgs, out: Option<PathBuf>) -> Overrides {
    Overrides {
        h: c.h.clone(),
        eps: c.eps.clone(),
        t_end: c.t_end.clone(),
        dt: c.dt.clone(),
        cfl: c.cfl.clone(),
        scheme: c.scheme.clone(),
        out,
        set: c.set.clone(),
    }
}

fn bad_input(message: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(2)
}

fn options(l: &Loaded, threads: Option<usize>, engine: Engine) -> SolveOptions {
    let tolerance = match l.step {
        StepChoice::Adaptive { rtol, atol, .. } => Tolerance { rtol, atol },
        _ => SolveOptions::default().tolerance,
    };
    SolveOptions {
        tableau: l.tableau.clone(),
        time_step: l.step.time_step(),
        threads,
        track_errors: true,
        max_growth: l.max_growth,
        tolerance,
        engine,
        ..SolveOptions::default()
    }
}

fn engine(name: &str) -> Result<Engine, ExitCode> {
    Engine::by_name(name).ok_or_else(|| bad_input(format!("--engine {name}: expected direct, fft or auto")))
}

#[cfg(feature = "mpi")]
mod mpi_run;

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`kpde sweep … | head`) like other command-line tools,
    // instead of panicking in println!.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if !e.use_stderr() => {
            // --help, --version
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // One paragraph: clap's message (and its tip), then where to find the usage.
            let rendered = e.render().to_string();
            let first = rendered.split("\n\n").next().unwrap_or("").trim().replace('\n', " ");
            let first = first.strip_prefix("error: ").unwrap_or(&first).to_string();
            return bad_input(format!("{first}; see 'kpde --help' or 'kpde run --help'"));
        }
    };
    match cli.command {
        #[cfg(feature = "mpi")]
        Command::Run(args) if mpi_run::launched() => mpi_run::run(args),
        Command::Run(args) => run(args),
        Command::Check(args) => check(args),
        Command::Sweep(args) => sweep(args),
        Command::Bench(args) => bench(args),
        Command::Kernels(args) => kernels(args),
        Command::New(args) => new_problem(args),
        Command::Plot(args) => plot(args),
        Command::Calibrate(args) => calibrate(args),
    }
}

fn threads_ok(t: Option<usize>) -> Result<(), ExitCode> {
    if t == Some(0) {
        return Err(bad_input("--threads 0: expected a positive number of worker threads"));
    }
    Ok(())
}

/// Physical memory in bytes (Linux /proc/meminfo), if known.
fn physical_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Refuse, before anything large is allocated, a run whose stencil or memory is beyond the
/// limits: offsets (2m+1)ⁿ above 2·10⁸ (the stencil's own construction would take minutes),
/// or the estimated memory above `--max-memory` GiB (default 80 % of the machine's).
fn resource_guard(l: &Loaded, max_memory: Option<f64>) -> Result<(), ExitCode> {
    let dim = l.problem.dim;
    let m = (l.eps / l.h).ceil();
    let offsets = (2.0 * m + 1.0).powi(dim as i32);
    if offsets > 2e8 {
        return Err(bad_input(format!(
            "{}: the stencil would have (2m+1)^{dim} = {offsets:.3e} offsets (m = eps/h = {m}); the limit is 2e8 — \
             reduce eps/h (or use a coarser h)",
            l.path.display()
        )));
    }
    let shape: Vec<usize> = (0..dim)
        .map(|d| (((l.problem.upper[d] - l.problem.lower[d]) / l.h).floor() as usize).saturating_add(1))
        .collect();
    let points: f64 = shape.iter().map(|&s| s as f64).product();
    let stages = l.tableau.stages();
    let mut bytes = memory_estimate(&shape, m as usize, stages, l.problem.exact.is_some()) as f64;
    // The FFT engine's arrays: the real and two complex work arrays and n + 1 transformed
    // kernels on the padded grid (counted whichever engine runs).
    let padded: f64 = shape.iter().map(|&s| s as f64 + 2.0 * m).product();
    bytes += padded * 8.0 + padded * 16.0 * (dim as f64 + 3.0) / 2.0;
    let limit = match max_memory {
        Some(g) if g > 0.0 => g * 1024f64.powi(3),
        Some(g) => {
            return Err(bad_input(format!(
                "--max-memory {g}: expected a positive number of GiB"
            )))
        }
        None => physical_memory().map_or(16.0 * 1024f64.powi(3), |b| 0.8 * b as f64),
    };
    if bytes > limit {
        return Err(bad_input(format!(
            "{}: the run needs about {:.1} GiB ({points:.3e} grid points, stencil m = {m}, {stages} stages), more than \
             the limit of {:.1} GiB; use a coarser h, a smaller box, or --max-memory GIB",
            l.path.display(),
            bytes / 1024f64.powi(3),
            limit / 1024f64.powi(3)
        )));
    }
    Ok(())
}

/// What `--resume` needs besides the solver's checkpoint.
#[derive(serde::Serialize, serde::Deserialize)]
struct ResumeInfo {
    file: String,
    text: String,
    h: Option<String>,
    eps: Option<String>,
    t_end: Option<String>,
    dt: Option<String>,
    cfl: Option<String>,
    scheme: Option<String>,
    set: Vec<String>,
    engine: String,
    no_skip: bool,
    #[serde(default)]
    no_hoist: bool,
    #[serde(default)]
    no_fold: bool,
    threads: Option<usize>,
    solver: kpde::solve::Checkpoint,
    snapshots: Option<serde_json::Value>,
    /// Distributed runs: the number of ranks and their arrangement (the state is then in
    /// one file per rank, `state_rankRRRR.bin`).
    #[serde(default)]
    ranks: Option<usize>,
    #[serde(default)]
    decomposition: Option<Vec<usize>>,
    #[serde(default)]
    no_overlap: bool,
}

impl ResumeInfo {
    /// What a resumed run needs to repeat `args` on `loaded` from `checkpoint`.
    fn of(
        loaded: &kpde::problem::load::Loaded,
        args: &RunArgs,
        checkpoint: &kpde::solve::Checkpoint,
        snapshots: Option<serde_json::Value>,
    ) -> ResumeInfo {
        ResumeInfo {
            file: loaded.path.display().to_string(),
            text: loaded.text.clone(),
            h: args.common.h.clone(),
            eps: args.common.eps.clone(),
            t_end: args.common.t_end.clone(),
            dt: args.common.dt.clone(),
            cfl: args.common.cfl.clone(),
            scheme: args.common.scheme.clone(),
            set: args.common.set.clone(),
            engine: args.common.engine.clone(),
            no_skip: args.common.no_skip,
            no_hoist: args.common.no_hoist,
            no_fold: args.common.no_fold,
            threads: args.common.threads,
            solver: checkpoint.clone(),
            snapshots,
            ranks: None,
            decomposition: None,
            no_overlap: args.no_overlap,
        }
    }
}

/// The problem of a run: the checkpoint's copy of the file when resuming, else the file
/// named on the command line, with the command line's overrides; load errors go to `report`.
fn load_for_run(
    args: &RunArgs,
    resume: Option<&ResumeInfo>,
    report: &dyn Fn(String) -> ExitCode,
) -> Result<Loaded, ExitCode> {
    let over = overrides(&args.common, args.out.clone());
    let loaded = match resume {
        Some(info) => kpde::problem::load::load_str(&info.text, &info.file, &over),
        None => load_file(&file_arg(&args.common, "run")?, &over),
    };
    let mut loaded = loaded.map_err(|e| report(e.to_string()))?;
    if let Some(info) = resume {
        loaded.path = PathBuf::from(&info.file);
    }
    Ok(loaded)
}

/// Where an interrupted run leaves its checkpoint: its output directory, or `out/STEM`.
fn checkpoint_dir(loaded: &Loaded) -> PathBuf {
    loaded.output.as_ref().map(|o| o.dir.clone()).unwrap_or_else(|| {
        let stem = loaded
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        PathBuf::from(format!("out/{stem}"))
    })
}

/// Read `DIR/checkpoint/checkpoint.json`.
fn read_resume_info(dir: &std::path::Path) -> Result<ResumeInfo, String> {
    std::fs::read_to_string(dir.join("checkpoint").join("checkpoint.json"))
        .map_err(|e| e.to_string())
        .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
        .map_err(|e| {
            format!(
                "--resume {}: no usable checkpoint ({e}); expected {}/checkpoint/checkpoint.json from an interrupted run",
                dir.display(),
                dir.display()
            )
        })
}

/// Little-endian f64 values of a checkpoint's state file.
fn read_state(path: &std::path::Path, dir: &std::path::Path) -> Result<Vec<f64>, String> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match std::fs::read(path) {
        Ok(b) if b.len() % 8 == 0 => Ok(b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect()),
        Ok(_) => Err(format!("--resume {}: {name} is truncated", dir.display())),
        Err(e) => Err(format!("--resume {}: {name}: {e}", dir.display())),
    }
}

/// Repeat the interrupted run's options.
fn apply_resume(args: &mut RunArgs, info: &ResumeInfo, dir: &std::path::Path) {
    args.common.h = info.h.clone();
    args.common.eps = info.eps.clone();
    args.common.t_end = info.t_end.clone();
    args.common.dt = info.dt.clone();
    args.common.cfl = info.cfl.clone();
    args.common.scheme = info.scheme.clone();
    args.common.set = info.set.clone();
    args.common.engine = info.engine.clone();
    args.common.no_skip = info.no_skip;
    args.common.no_hoist = info.no_hoist;
    args.common.no_fold = info.no_fold;
    args.common.threads = info.threads;
    args.no_overlap = info.no_overlap;
    args.out = Some(dir.to_path_buf());
}

fn run(mut args: RunArgs) -> ExitCode {
    if let Err(code) = threads_ok(args.common.threads) {
        return code;
    }
    install_signal_handlers();
    // --resume: the problem, the options and the state come from the checkpoint.
    let mut resume_info: Option<ResumeInfo> = None;
    if let Some(dir) = args.resume.clone() {
        let mut info = match read_resume_info(&dir) {
            Ok(i) => i,
            Err(e) => return bad_input(e),
        };
        if let Some(ranks) = info.ranks {
            return bad_input(format!(
                "--resume {}: the checkpoint was written by a distributed run on {ranks} ranks \
                 (decomposition {:?}); resume it with the same number: mpirun -np {ranks} kpde run --resume {}",
                dir.display(),
                info.decomposition.clone().unwrap_or_default(),
                dir.display()
            ));
        }
        info.solver.state = match read_state(&dir.join("checkpoint").join("state.bin"), &dir) {
            Ok(s) => s,
            Err(e) => return bad_input(e),
        };
        apply_resume(&mut args, &info, &dir);
        resume_info = Some(info);
    }
    let loaded = match load_for_run(&args, resume_info.as_ref(), &|e| bad_input(e)) {
        Ok(l) => l,
        Err(code) => return code,
    };
    if let Err(code) = resource_guard(&loaded, args.common.max_memory) {
        return code;
    }
    if let Some(out) = &loaded.output {
        if let Err(e) = kpde::output::check_writable(&out.dir) {
            return bad_input(format!(
                "{}: output directory '{}' is not writable: {e}",
                loaded.path.display(),
                out.dir.display()
            ));
        }
    }
    let talk = !args.quiet && !args.json;
    if !args.quiet {
        let fixed = match loaded.step {
            StepChoice::Dt(dt) => Some(dt),
            _ => None,
        };
        // The stable step is quoted only against a fixed dt; with cfl it sets the step.
        let stable = match fixed {
            Some(_) => initial_stable_step(&loaded.problem, &loaded.scheme(), &loaded.tableau)
                .ok()
                .map(|s| s.dt),
            None => None,
        };
        for w in kpde::stability::regime_warnings(loaded.h, loaded.eps, stable, fixed) {
            eprintln!("warning: {}: {w}", loaded.path.display());
        }
    }
    if talk {
        eprintln!(
            "kpde: solving {} (h = {}, eps = {}, t_end = {}) ...",
            loaded.problem.title, loaded.h, loaded.eps, loaded.problem.t_end
        );
    }
    let scheme = loaded.scheme();
    let engine = match engine(&args.common.engine) {
        Ok(e) => e,
        Err(c) => return c,
    };
    let mut options = options(&loaded, args.common.threads, engine);
    options.skip_empty = !args.common.no_skip;
    options.hoist = !args.common.no_hoist;
    options.fold = !args.common.no_fold;
    if let Some(info) = &resume_info {
        options.resume = Some(std::sync::Arc::new(info.solver.clone()));
    }
    let grid = match kpde::grid::Grid::new(&loaded.problem.lower, &loaded.problem.upper, loaded.h) {
        Ok(g) => g,
        Err(e) => return bad_input(format!("{}: discretisation.h: {e}", loaded.path.display())),
    };
    let mut observer = RunObserver {
        writer: loaded.output.as_ref().map(|o| {
            kpde::output::snapshots::SnapshotWriter::new(&o.dir, grid.clone(), o.every, true, &loaded.problem.title)
        }),
        bar: progress_bar(talk, loaded.problem.t_end),
        t_end: loaded.problem.t_end,
    };
    if let (Some(w), Some(info)) = (observer.writer.as_mut(), &resume_info) {
        if let Some(state) = &info.snapshots {
            if let Err(e) = w.restore_state(state) {
                return bad_input(format!("--resume: {e}"));
            }
        }
    }
    let result = solve_observed(&loaded.problem, &scheme, &options, &mut observer);
    if let Some(b) = &observer.bar {
        b.finish_and_clear();
    }
    let sol = match result {
        Ok(s) => s,
        Err(e) if e.is_input_error() => return bad_input(format!("{}: {e}", loaded.path.display())),
        Err(kpde::solve::SolveError::Interrupted { t, step, checkpoint }) => {
            let dir = checkpoint_dir(&loaded);
            let info = ResumeInfo::of(
                &loaded,
                &args,
                &checkpoint,
                observer.writer.as_ref().map(|w| w.export_state()),
            );
            let cp = dir.join("checkpoint");
            let state: Vec<u8> = checkpoint.state.iter().flat_map(|v| v.to_le_bytes()).collect();
            let written = std::fs::create_dir_all(&cp)
                .and_then(|_| kpde::output::write_atomic(&cp.join("state.bin"), &state))
                .and_then(|_| {
                    let text = serde_json::to_string_pretty(&info).expect("serialises") + "\n";
                    kpde::output::write_atomic(&cp.join("checkpoint.json"), text.as_bytes())
                });
            match written {
                Ok(()) => eprintln!(
                    "kpde: interrupted at t = {t} after step {step}; checkpoint in {}; continue with: kpde run --resume {}",
                    cp.display(),
                    dir.display()
                ),
                Err(e) => eprintln!("error: interrupted at t = {t}, but the checkpoint could not be written: {e}"),
            }
            return ExitCode::from(130);
        }
        Err(e) => {
            eprintln!("error: {}: the solve failed: {e}", loaded.path.display());
            if let Some(out) = &loaded.output {
                match kpde::output::write_failure(&loaded, &out.dir, &e) {
                    Ok(files) if talk => {
                        for f in files {
                            eprintln!("kpde: wrote {}", f.display());
                        }
                    }
                    Ok(_) => {}
                    Err(w) => eprintln!(
                        "error: could not write the failure report into {}: {w}",
                        out.dir.display()
                    ),
                }
            }
            return ExitCode::from(3);
        }
    };
    let mut summary = kpde::output::summary(&loaded, &sol);
    if let Some(w) = observer.writer.as_mut() {
        w.finish();
        if let Some(e) = &w.error {
            eprintln!("error: writing snapshots failed: {e}");
            return ExitCode::from(3);
        }
        let files: Vec<String> = w
            .files
            .iter()
            .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
            .collect();
        summary["files"] = serde_json::json!(files);
    }
    summary["problem_fnv1a64"] = serde_json::json!(format!("{:016x}", kpde::output::fnv1a64(loaded.text.as_bytes())));
    summary["skip_empty"] = serde_json::json!(options.skip_empty);
    summary["hoist"] = serde_json::json!(options.hoist);
    summary["fold"] = serde_json::json!(options.fold);
    if let Some(s) = fold_skipped(&loaded.problem) {
        summary["fold_skipped"] = s;
    }
    if let Some(out) = &loaded.output {
        // The final coefficients, little-endian f64 (for exact comparisons and restarts).
        let state: Vec<u8> = sol.state.iter().flat_map(|v| v.to_le_bytes()).collect();
        if let Err(e) = kpde::output::write_atomic(&out.dir.join("state.bin"), &state) {
            eprintln!("error: could not write state.bin: {e}");
            return ExitCode::from(3);
        }
        if resume_info.is_some() {
            let _ = std::fs::remove_dir_all(out.dir.join("checkpoint"));
            summary["resumed"] = serde_json::json!(true);
        }
        let path = out.dir.join("summary.json");
        let text = serde_json::to_string_pretty(&summary).expect("a JSON value serialises") + "\n";
        if let Err(e) = kpde::output::write_atomic(&path, text.as_bytes()) {
            eprintln!("error: could not write {}: {e}", path.display());
            return ExitCode::from(3);
        }
        if talk {
            eprintln!("kpde: wrote {}", path.display());
        }
    }
    if args.json {
        println!("{summary}");
    } else {
        print_run(&loaded, &sol);
    }
    ExitCode::SUCCESS
}

/// The fractions of the compiled f's and exact solution's instructions that folding
/// skipped over the run (`{"f": 0.48, "exact": 0.5}`), for those evaluated with it.
fn fold_skipped(p: &kpde::problem::Problem) -> Option<serde_json::Value> {
    let mut m = serde_json::Map::new();
    let mut put = |name: &str, c: Option<(u64, u64)>| {
        if let Some((ex, all)) = c.filter(|c| c.1 > 0) {
            m.insert(name.into(), serde_json::json!(1.0 - ex as f64 / all as f64));
        }
    };
    put("f", p.flux.fold_counts());
    put("exact", p.exact.as_ref().and_then(|e| e.fold_counts()));
    (!m.is_empty()).then_some(serde_json::Value::Object(m))
}

fn print_run(l: &Loaded, s: &kpde::solve::Solution) {
    println!("{}", l.problem.title);
    println!(
        "  grid     {} points {:?}, h = {}, eps = {}, stencil m = {} ({} taps)",
        s.points, s.shape, l.h, l.eps, s.half_width, s.taps
    );
    let dt_text = if s.dt_min < s.dt * (1.0 - 1e-9) {
        format!("dt from {:.6e} to {:.6e}", s.dt_min, s.dt)
    } else {
        format!("dt = {:.6e}", s.dt)
    };
    match (&s.stable, l.step) {
        (Some(st), StepChoice::Adaptive { cfl, rtol, atol }) => println!(
            "  time     {} adaptive (rtol {rtol:e}, atol {atol:e}, capped by cfl {cfl} × stable step {:.6e}): \
             {} steps, {} rejected, {dt_text}, to t = {}",
            l.scheme_name, st.dt, s.steps, s.rejected_steps, s.t_end
        ),
        (Some(st), StepChoice::Cfl(c)) => println!(
            "  time     {}: {} steps, {dt_text}, to t = {} (cfl {c} × stable step, {:.6e} at t = 0, smallest {:.6e})",
            l.scheme_name,
            s.steps,
            s.t_end,
            st.dt,
            s.stable_dt_min.unwrap_or(st.dt)
        ),
        _ => println!(
            "  time     {}: {} steps, {dt_text}, to t = {}",
            l.scheme_name, s.steps, s.t_end
        ),
    }
    if let Some(e) = &s.errors {
        println!(
            "  error    linf_error {:.6e} (max over steps of |ρ − [ρ]|, worst at t = {:.4}, x = {:?})",
            e.linf_error, e.linf_error_t, e.linf_error_x
        );
        println!(
            "           linf_coef_error {:.6e}, at t_end: linf {:.6e}, l2 {:.6e}",
            e.linf_coef_error, e.linf_error_final, e.l2_error_final
        );
    } else {
        println!("  error    (no exact solution given)");
    }
    println!(
        "  cost     {:.3} s wall, {} right-hand sides, {} threads, engine {}",
        s.wall_seconds, s.rhs_evaluations, s.threads, s.engine
    );
    if let Some(m) = fold_skipped(&l.problem) {
        let parts: Vec<String> = ["f", "exact"]
            .iter()
            .filter_map(|k| {
                m.get(k)
                    .and_then(|v| v.as_f64())
                    .map(|v| format!("{:.0} % of {k}'s", 100.0 * v))
            })
            .collect();
        println!(
            "  folding  skipped {} instructions (constant over their blocks; --no-fold: none)",
            parts.join(", ")
        );
    }
}

fn check(args: CommonArgs) -> ExitCode {
    if let Err(code) = threads_ok(args.threads) {
        return code;
    }
    let file = match file_arg(&args, "check") {
        Ok(f) => f,
        Err(c) => return c,
    };
    let l = match load_file(&file, &overrides(&args, None)) {
        Ok(l) => l,
        Err(e) => return bad_input(e),
    };
    if let Err(code) = resource_guard(&l, args.max_memory) {
        return code;
    }
    if let Err(code) = engine(&args.engine) {
        return code;
    }
    let p = &l.problem;
    let dim = p.dim;
    println!("problem       {} ({})", p.title, l.path.display());
    println!("dimension     {dim}");
    println!(
        "domain        lower {:?}, upper {:?}, t_end = {}",
        p.lower, p.upper, p.t_end
    );
    let grid = match kpde::grid::Grid::new(&p.lower, &p.upper, l.h) {
        Ok(g) => g,
        Err(e) => return bad_input(format!("{}: discretisation.h: {e}", l.path.display())),
    };
    println!(
        "grid          {} points ({} per axis), h = {}",
        grid.len(),
        grid.shape()
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(" × "),
        l.h
    );
    let ks = &l.kernel_settings;
    println!(
        "kernel        {} φ_{{{dim},{}}}, order {}, scales {:?}, support radius = eps = {}",
        ks.base, ks.k, ks.order, ks.scales, l.eps
    );
    let stencil = Stencil::new(&l.kernel, l.h, l.eps);
    println!(
        "stencil       m = {} (eps/h = {:.3}), {} taps with non-zero weight",
        stencil.half_width(),
        l.eps / l.h,
        stencil.taps()
    );
    println!("f             {}", l.flux.expr);
    println!(
        "compiled f    {} vector instructions per block of {} points, {} registers",
        l.flux.instructions,
        kpde::expr::CHUNK,
        l.flux.registers
    );
    if let Some((fields, left)) = l.flux.hoisted {
        println!(
            "hoisted       {fields} sub-expression(s) of the coordinates alone, computed once per grid point \
             ({left} instructions per block remain; --no-hoist: every stage)"
        );
    }
    let reads: Vec<String> = l.flux.slots.iter().map(|s| slot_name(*s, dim)).collect();
    println!(
        "f reads       {}",
        if reads.is_empty() {
            "nothing (a constant)".into()
        } else {
            reads.join(", ")
        }
    );
    let mut conv = vec![format!(
        "[rho] {}",
        if l.flux.slots.contains(&Slot::Rho) { "yes" } else { "no" }
    )];
    for d in 0..dim {
        conv.push(format!(
            "d{}[rho] {}",
            kpde::expr::names::coord_name(d, dim),
            if l.flux.slots.contains(&Slot::Grad(d)) {
                "yes"
            } else {
                "no"
            }
        ));
    }
    let needed = l
        .flux
        .slots
        .iter()
        .filter(|s| matches!(s, Slot::Rho | Slot::Grad(_)))
        .count();
    println!("convolutions  {}  ({needed} of {} needed)", conv.join(", "), dim + 1);
    let chosen = match engine(&args.engine) {
        Ok(e) => e,
        Err(code) => return code,
    };
    let cal = kpde::calibrate::current();
    let needs = l.problem.flux.needs();
    let picked = chosen.resolve(&grid, &stencil, &needs);
    let origin = match &cal.source {
        kpde::calibrate::Source::BuiltIn => "built in; `kpde calibrate` measures this machine".to_string(),
        kpde::calibrate::Source::File(p) => format!("calibrated, {}", p.display()),
        kpde::calibrate::Source::Ignored(p, why) => format!("built in: {} ignored ({why})", p.display()),
    };
    println!(
        "engine        {} → {} (direct/FFT cost ratio {:.3}, {origin})",
        args.engine,
        if picked == Engine::Fft { "fft" } else { "direct" },
        cal.direct_over_fft
    );
    println!("df/drho       {}", l.flux.d_rho);
    for d in 0..dim {
        println!("df/d{:<9} {}", kpde::expr::names::grad_name(d, dim), l.flux.d_grad[d]);
    }
    println!("initial       {}", l.initial_expr);
    match &l.exact_expr {
        Some(e) => println!("exact         {e}"),
        None => println!("exact         (not given: no error report)"),
    }
    let scheme = l.scheme();
    let estimate = initial_stable_step(p, &scheme, &l.tableau);
    match &estimate {
        Ok(st) => {
            let sig: Vec<String> = st.sigma_grad.iter().map(|s| format!("{:.4}/eps", s * l.eps)).collect();
            let dg: Vec<String> = st.max_d_grad.iter().map(|v| format!("{v:.4e}")).collect();
            println!(
                "stable step   {:.6e} = {:.4}·eps at t = 0 ({}: R_im = {:.4}, R_re = {:.4}; \
                 max|df/d(grad rho)| = [{}], gradient symbol max = [{}]; max|df/drho| = {:.4e}, value symbol max = {:.4})",
                st.dt,
                st.dt / l.eps,
                l.scheme_name,
                st.r_imag,
                st.r_real,
                dg.join(", "),
                sig.join(", "),
                st.max_d_rho,
                st.sigma_values
            );
            if st.non_finite > 0 {
                println!(
                    "              ({} grid points where a derivative of f is not finite: bounded by difference quotients of f)",
                    st.non_finite
                );
            }
            let dt = match l.step {
                StepChoice::Dt(dt) => {
                    println!(
                        "time step     dt = {dt:.6e} (fixed; {:.2} × the stable step)",
                        dt / st.dt
                    );
                    dt
                }
                StepChoice::Cfl(c) => {
                    let dt = if st.dt.is_infinite() { c * l.eps } else { c * st.dt };
                    println!("time step     dt = {dt:.6e} (cfl {c} × stable step; re-estimated every 10 steps)");
                    dt
                }
                StepChoice::Adaptive { cfl, rtol, atol } => {
                    let dt = if st.dt.is_infinite() { cfl * l.eps } else { cfl * st.dt };
                    println!(
                        "time step     adaptive, rtol {rtol:e}, atol {atol:e}; each step at most {dt:.6e} (cfl {cfl} × stable step)"
                    );
                    dt
                }
            };
            let steps = ((p.t_end / dt) - 1e-9).ceil().max(1.0) as u64;
            println!(
                "              {}{steps} steps of {} ({} right-hand sides)",
                if matches!(l.step, StepChoice::Adaptive { .. }) {
                    "at least "
                } else {
                    ""
                },
                l.scheme_name,
                steps * l.tableau.stages() as u64
            );
        }
        Err(e) if e.is_input_error() => return bad_input(format!("{}: {e}", l.path.display())),
        Err(e) => {
            println!("stable step   not available: {e}");
        }
    }
    let bytes = memory_estimate(
        grid.shape(),
        stencil.half_width(),
        l.tableau.stages(),
        p.exact.is_some(),
    );
    let mib = bytes as f64 / (1024.0 * 1024.0);
    if mib < 1.0 {
        println!("memory        ≈ {:.0} KiB", bytes as f64 / 1024.0);
    } else {
        println!("memory        ≈ {mib:.1} MiB");
    }
    let stable = estimate.as_ref().ok().map(|s| s.dt);
    let fixed = match l.step {
        StepChoice::Dt(dt) => Some(dt),
        _ => None,
    };
    for w in kpde::stability::regime_warnings(l.h, l.eps, stable, fixed) {
        println!("warning       {w}");
    }
    ExitCode::SUCCESS
}

fn sweep(args: SweepArgs) -> ExitCode {
    use kpde::sweep::{csv_table, fit_error_model, markdown_table, paper_entries, parse_range, run_entries};
    let file = args.file.display().to_string();
    let base = Overrides {
        set: args.set.clone(),
        ..Default::default()
    };
    let loaded = match load_file(&args.file, &base) {
        Ok(l) => l,
        Err(e) => return bad_input(e),
    };
    if loaded.problem.exact.is_none() {
        return bad_input(format!(
            "{file}: pde.exact: a sweep measures errors; the file gives no exact solution"
        ));
    }
    let text = loaded.text.clone();
    let series = {
        let ks = &loaded.kernel_settings;
        match (ks.k, ks.order, loaded.problem.dim) {
            (2, 4, 1) => Some('A'),
            (1, 2, 1) => Some('B'),
            _ => None,
        }
    };
    let compare = match args.compare.as_deref() {
        None => args.paper_table,
        Some("paper") => true,
        Some(other) => return bad_input(format!("--compare {other}: expected 'paper'")),
    };
    if compare && series.is_none() {
        return bad_input(format!(
            "{file}: --compare/--paper-table: the kernel is neither series A's (k = 2, order 4) nor B's (k = 1, order 2) in 1-D"
        ));
    }
    let constant = |s: &str| -> Result<f64, String> {
        kpde::expr::Definitions::new(1)
            .constant(s)
            .map_err(|e| e.kind.to_string())
    };
    let range = |flag: &str, v: &Option<String>| -> Result<Option<Vec<f64>>, ExitCode> {
        match v {
            None => Ok(None),
            Some(t) => parse_range(t, &constant)
                .map(Some)
                .map_err(|e| bad_input(format!("{flag} {t}: {e}"))),
        }
    };
    let hs = match range("--h", &args.h) {
        Ok(v) => v,
        Err(c) => return c,
    };
    let es = match range("--eps", &args.eps) {
        Ok(v) => v,
        Err(c) => return c,
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    let mut pairs = Vec::new();
    let mut skipped = Vec::new();
    if args.paper_table {
        let s = series.expect("checked above");
        for e in paper_entries().into_iter().filter(|e| e.series == s) {
            let (h, eps) = (2f64.powi(e.nu_h), 2f64.powi(e.nu_eps));
            let keep_h = hs.as_ref().is_none_or(|v| v.iter().any(|x| close(*x, h)));
            let keep_e = es.as_ref().is_none_or(|v| v.iter().any(|x| close(*x, eps)));
            if keep_h && keep_e {
                pairs.push((h, eps));
            }
        }
    } else if let Some(ratio) = args.ratio {
        let Some(es) = &es else {
            return bad_input("sweep --ratio: give the levels of eps with --eps (e.g. --eps 2^-2:2^-4)");
        };
        if ratio.is_nan() || ratio <= 1.0 {
            return bad_input(format!("--ratio {ratio}: expected eps/h above 1"));
        }
        for &eps in es {
            pairs.push((eps / ratio, eps));
        }
    } else {
        let (Some(hs), Some(es)) = (&hs, &es) else {
            return bad_input(
                "sweep: give --h and --eps ranges (e.g. --h 2^-9:2^-12 --eps 2^-6:2^-9), or --paper-table",
            );
        };
        for &h in hs {
            for &eps in es {
                if eps > h {
                    pairs.push((h, eps));
                } else {
                    skipped.push((h, eps));
                }
            }
        }
    }
    if pairs.is_empty() {
        return bad_input("sweep: no (h, eps) pair with eps > h to run");
    }
    let out_dir = match output_dir(&args.out, &args.file, "sweep") {
        Ok(d) => d,
        Err(c) => return c,
    };
    let dt_over_eps = args.dt_over_eps.or(if args.paper_table { Some(0.05) } else { None });
    let jobs = args.jobs.unwrap_or_else(rayon::current_num_threads).max(1);
    if !args.quiet {
        eprintln!(
            "kpde sweep: {} entries of {}{}, {} at a time when small",
            pairs.len(),
            loaded.problem.title,
            match dt_over_eps {
                Some(c) => format!(", dt = {c}·eps"),
                None => String::new(),
            },
            jobs
        );
        if !skipped.is_empty() && !args.only_eps_above_h {
            eprintln!("kpde sweep: skipped {} pairs with eps <= h", skipped.len());
        }
    }
    let quiet = args.quiet;
    let start = std::time::Instant::now();
    let results = if args.fit_paper_values {
        let s = series.expect("checked above");
        pairs
            .iter()
            .map(|&(h, eps)| kpde::sweep::EntryResult {
                h,
                eps,
                outcome: kpde::sweep::paper_value(
                    s,
                    kpde::sweep::power_of_two(h).expect("paper entries are powers of two"),
                    kpde::sweep::power_of_two(eps).expect("paper entries are powers of two"),
                )
                .map(|e| kpde::sweep::EntryValues {
                    linf_error: e,
                    linf_coef_error: f64::NAN,
                    linf_error_final: f64::NAN,
                    points: 0,
                    steps: 0,
                    dt: 0.0,
                    wall_seconds: 0.0,
                })
                .ok_or_else(|| "not in the paper's table".to_string()),
            })
            .collect()
    } else {
        run_entries(&text, &file, &base, &pairs, dt_over_eps, jobs, &|r| {
            if !quiet {
                match &r.outcome {
                    Ok(v) => eprintln!(
                        "  h = {:e}, eps = {:e}: linf_error {:.4e} ({} points, {} steps, {:.1} s)",
                        r.h, r.eps, v.linf_error, v.points, v.steps, v.wall_seconds
                    ),
                    Err(e) => eprintln!("  h = {:e}, eps = {:e}: failed: {e}", r.h, r.eps),
                }
            }
        })
    };
    let wall = start.elapsed().as_secs_f64();
    let paper = if compare { series } else { None };
    let md = if args.ratio.is_some() {
        convergence_table(&results)
    } else {
        markdown_table(&results, paper)
    };
    println!("{md}");
    let data: Vec<(f64, f64, f64)> = results
        .iter()
        .filter_map(|r| r.outcome.as_ref().ok().map(|v| (r.h, r.eps, v.linf_error)))
        .collect();
    let fit = fit_error_model(&data);
    let mut fit_text = String::new();
    match &fit {
        Some(f) => {
            fit_text = format!(
                "fit (least squares of ln error, unweighted, {} entries): error ≈ {:.3}·eps^{:.3} + {:.3}·h^{:.3}/eps^{:.3}; rms of ln(error/fit) = {:.3}",
                data.len(),
                f.c1,
                f.a,
                f.c2,
                f.b,
                f.c,
                f.rms_log_residual
            );
            println!("{fit_text}");
            if series == Some('A') && compare {
                println!("paper (series A):  error ≈ 68.7·eps^3.2 + 1.8·h^3.8/eps^4.4");
            }
            let mut res = String::from("\nresiduals ln(error/fit):\n| h \\ ε |");
            let mut es: Vec<f64> = data.iter().map(|d| d.1).collect();
            es.sort_by(|a, b| b.partial_cmp(a).expect("finite"));
            es.dedup();
            let mut hs: Vec<f64> = data.iter().map(|d| d.0).collect();
            hs.sort_by(|a, b| b.partial_cmp(a).expect("finite"));
            hs.dedup();
            let label = |v: f64| {
                kpde::sweep::power_of_two(v)
                    .map(|k| format!("2^{k}"))
                    .unwrap_or(format!("{v}"))
            };
            for e in &es {
                res.push_str(&format!(" {} |", label(*e)));
            }
            res.push_str(&format!("\n{}|\n", "|---".repeat(es.len() + 1)));
            for h in &hs {
                res.push_str(&format!("| {} |", label(*h)));
                for e in &es {
                    match data.iter().position(|d| d.0 == *h && d.1 == *e) {
                        Some(i) => res.push_str(&format!(" {:+.2} |", f.residuals[i])),
                        None => res.push_str(" |"),
                    }
                }
                res.push('\n');
            }
            println!("{res}");
            fit_text.push_str(&res);
        }
        None => println!("fit: not enough entries (need 5)"),
    }
    println!("{} entries in {wall:.1} s", results.len());
    let write = |name: &str, bytes: &[u8]| -> Result<(), ExitCode> {
        let path = out_dir.join(name);
        kpde::output::write_atomic(&path, bytes).map_err(|e| {
            eprintln!("error: could not write {}: {e}", path.display());
            ExitCode::from(3)
        })
    };
    let fit_json = serde_json::json!({
        "file": file,
        "entries": data.len(),
        "wall_seconds": wall,
        "method": "Levenberg-Marquardt on ln(error) - ln(C1 eps^a + C2 h^b / eps^c), unweighted",
        "fit": fit.as_ref().map(|f| serde_json::json!({
            "c1": f.c1, "a": f.a, "c2": f.c2, "b": f.b, "c": f.c,
            "rms_log_residual": f.rms_log_residual,
            "residuals": data.iter().zip(&f.residuals).map(|(d, r)| serde_json::json!({"h": d.0, "eps": d.1, "error": d.2, "ln_ratio": r})).collect::<Vec<_>>(),
        })),
    });
    for (name, bytes) in [
        ("table.csv", csv_table(&results, paper).into_bytes()),
        ("table.md", format!("{md}\n{fit_text}\n").into_bytes()),
        (
            "fit.json",
            (serde_json::to_string_pretty(&fit_json).expect("serialises") + "\n").into_bytes(),
        ),
    ] {
        if let Err(c) = write(name, &bytes) {
            return c;
        }
    }
    if let Err(e) = kpde::output::heatmap_png(&out_dir.join("heatmap.png"), &results, &loaded.problem.title) {
        eprintln!("warning: heat map not written: {e}");
    } else if !quiet {
        eprintln!(
            "kpde sweep: wrote {}/{{table.csv, table.md, fit.json, heatmap.png}}",
            out_dir.display()
        );
    }
    if results.iter().any(|r| r.outcome.is_err()) {
        return ExitCode::from(3);
    }
    ExitCode::SUCCESS
}

/// Levels h = ε/R: error and observed order in ε between successive levels.
fn convergence_table(results: &[kpde::sweep::EntryResult]) -> String {
    let mut out = String::from(
        "| ε | h | points | steps | linf_error | observed order | linf_error_final | order (final) |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut prev: Option<(f64, f64, f64)> = None;
    for r in results {
        match &r.outcome {
            Ok(v) => {
                let order = |now: f64, before: f64, eps_before: f64| (before / now).ln() / (eps_before / r.eps).ln();
                let (o1, o2) = match prev {
                    Some((pe, pl, pf)) => (
                        format!("{:.2}", order(v.linf_error, pl, pe)),
                        format!("{:.2}", order(v.linf_error_final, pf, pe)),
                    ),
                    None => (String::new(), String::new()),
                };
                out.push_str(&format!(
                    "| {:e} | {:e} | {} | {} | {:.4e} | {o1} | {:.4e} | {o2} |\n",
                    r.eps, r.h, v.points, v.steps, v.linf_error, v.linf_error_final
                ));
                prev = Some((r.eps, v.linf_error, v.linf_error_final));
            }
            Err(e) => {
                out.push_str(&format!("| {:e} | {:e} | | | failed: {e} | | | |\n", r.eps, r.h));
                prev = None;
            }
        }
    }
    out
}

fn bench(args: BenchArgs) -> ExitCode {
    let file = args.file.display().to_string();
    let base = match load_file(&args.file, &Overrides::default()) {
        Ok(l) => l,
        Err(e) => return bad_input(e),
    };
    if base.problem.exact.is_none() {
        return bad_input(format!(
            "{file}: pde.exact: a work-precision study needs the exact solution"
        ));
    }
    let engine = match engine(&args.engine) {
        Ok(e) => e,
        Err(c) => return c,
    };
    let constant = |s: &str| -> Result<f64, String> {
        kpde::expr::Definitions::new(1)
            .constant(s)
            .map_err(|e| e.kind.to_string())
    };
    let list = |flag: &str, v: &str| -> Result<Vec<f64>, ExitCode> {
        kpde::sweep::parse_range(v, &constant).map_err(|e| bad_input(format!("{flag} {v}: {e}")))
    };
    let pairs: Vec<(f64, f64)> = match (&args.h, &args.eps) {
        (Some(h), Some(e)) => {
            let (hs, es) = match (list("--h", h), list("--eps", e)) {
                (Ok(a), Ok(b)) => (a, b),
                (Err(c), _) | (_, Err(c)) => return c,
            };
            if hs.len() != es.len() {
                return bad_input(format!(
                    "--h has {} values and --eps {}; they are paired, so give as many of each",
                    hs.len(),
                    es.len()
                ));
            }
            hs.into_iter().zip(es).collect()
        }
        (None, None) => vec![
            (4.0 * base.h, 2.0 * base.eps),
            (2.0 * base.h, std::f64::consts::SQRT_2 * base.eps),
            (base.h, base.eps),
        ],
        _ => return bad_input("kpde bench: give both --h and --eps, or neither"),
    };
    let out_dir = match output_dir(&args.out, &args.file, "bench") {
        Ok(d) => d,
        Err(c) => return c,
    };
    let mut csv = String::from(
        "h,eps,points,taps,steps,rhs_evaluations,engine,threads,wall_seconds,linf_error,multiply_adds,multiply_adds_per_second\n",
    );
    let mut plot = Vec::new();
    println!("| h | ε | points | taps | steps | engine | wall (s) | linf_error | multiply-adds/s |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for (h, eps) in pairs {
        let ov = Overrides {
            h: Some(format!("{h:e}")),
            eps: Some(format!("{eps:e}")),
            ..Default::default()
        };
        let l = match load_file(&args.file, &ov) {
            Ok(l) => l,
            Err(e) => return bad_input(e),
        };
        let mut o = options(&l, args.threads, engine);
        o.track_errors = true;
        let scheme = l.scheme();
        let sol = match solve(&l.problem, &scheme, &o) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("error: {file}: h = {h:e}, eps = {eps:e}: the solve failed: {e}");
                return ExitCode::from(3);
            }
        };
        let err = sol.errors.as_ref().map_or(f64::NAN, |e| e.linf_error);
        let pairs_n = (sol.taps - 1) / 2;
        let ma = sol.rhs_evaluations as f64 * sol.points as f64 * pairs_n as f64 * (l.problem.dim + 1) as f64;
        let rate = ma / sol.wall_seconds;
        println!(
            "| {h:e} | {eps:e} | {} | {} | {} | {} | {:.3} | {err:.4e} | {rate:.3e} |",
            sol.points, sol.taps, sol.steps, sol.engine, sol.wall_seconds
        );
        csv.push_str(&format!(
            "{h:e},{eps:e},{},{},{},{},{},{},{:.4},{err:e},{ma:e},{rate:e}\n",
            sol.points, sol.taps, sol.steps, sol.rhs_evaluations, sol.engine, sol.threads, sol.wall_seconds
        ));
        let label = match (kpde::sweep::power_of_two(h), kpde::sweep::power_of_two(eps)) {
            (Some(a), Some(b)) => format!("h=2^{a}, eps=2^{b}"),
            _ => format!("h={h:.3e}, eps={eps:.3e}"),
        };
        plot.push((sol.wall_seconds, err, label));
    }
    if let Err(e) = kpde::output::write_atomic(&out_dir.join("bench.csv"), csv.as_bytes()) {
        eprintln!("error: could not write bench.csv: {e}");
        return ExitCode::from(3);
    }
    for name in ["bench.png", "bench.svg"] {
        match kpde::output::work_precision_png(&out_dir.join(name), &plot, &base.problem.title) {
            Ok(()) => eprintln!("kpde bench: wrote {}", out_dir.join(name).display()),
            Err(e) => eprintln!("warning: {name} not written: {e}"),
        }
    }
    ExitCode::SUCCESS
}

/// Progress on stderr (only when it is a terminal) and snapshots.
struct RunObserver {
    writer: Option<kpde::output::snapshots::SnapshotWriter>,
    bar: Option<indicatif::ProgressBar>,
    t_end: f64,
}

fn progress_bar(talk: bool, t_end: f64) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if !talk || !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = indicatif::ProgressBar::new(1000);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} t = {msg} [{elapsed_precise}, ETA {eta}]")
            .expect("a valid template"),
    );
    bar.set_message(format!("0 / {t_end}"));
    Some(bar)
}

impl Observer for RunObserver {
    fn step(&mut self, t: f64, step: u64, dt: f64, linf_error: Option<f64>) {
        if let Some(w) = self.writer.as_mut() {
            w.step(t, step, dt, linf_error);
        }
        if let Some(b) = &self.bar {
            if step % 10 == 0 {
                let t_end = self.t_end;
                b.set_position(((t / t_end).min(1.0) * 1000.0) as u64);
                let err = linf_error.map(|e| format!(", error {e:.3e}")).unwrap_or_default();
                b.set_message(format!("{t:.4} / {t_end}{err} (step {step})"));
            }
        }
    }
    fn wants_snapshot(&self, t: f64, last: bool) -> bool {
        self.writer.as_ref().is_some_and(|w| w.wants_snapshot(t, last))
    }
    fn needs_reconstruction(&self) -> bool {
        self.writer.is_some()
    }
    fn should_stop(&self) -> bool {
        STOP.load(std::sync::atomic::Ordering::SeqCst)
    }
    fn snapshot(&mut self, t: f64, step: u64, state: &[f64], recon: &[f64], exact: Option<&[f64]>) {
        if let Some(w) = self.writer.as_mut() {
            w.snapshot(t, step, state, recon, exact);
        }
    }
}

fn kernels(args: KernelArgs) -> ExitCode {
    use kpde::kernel::Kernel;
    if !(1..=kpde::grid::MAX_DIM).contains(&args.dim) {
        return bad_input(format!("--dim {}: expected 1 to {}", args.dim, kpde::grid::MAX_DIM));
    }
    let kernel = match &args.scales {
        Some(s) => {
            let scales: Result<Vec<f64>, _> = s.split(',').map(|v| v.trim().parse::<f64>()).collect();
            match scales {
                Ok(v) => Kernel::wendland_with_scales(args.dim, args.k, args.order, &v),
                Err(e) => return bad_input(format!("--scales {s}: {e}; expected numbers separated by commas")),
            }
        }
        None => Kernel::wendland(args.dim, args.k, args.order),
    };
    let kernel = match kernel {
        Ok(k) => k,
        Err(e) => return bad_input(format!("kpde kernels: {e}")),
    };
    let w = kpde::kernel::Wendland::new(args.dim, args.k);
    let n = args.dim;
    println!(
        "base          φ_{{{n},{}}}(r) = c·(1 − r)₊^{}·p(r), c = {:.12}",
        args.k,
        w.exponent(),
        w.constant()
    );
    let coeffs: Vec<String> = w
        .polynomial()
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{c}·r^{i}"))
        .collect();
    println!("p(r)          {}", coeffs.join(" + "));
    println!("kernel        {}", kernel.describe());
    println!(
        "order         {} (scales {:?}, weights {:?})",
        kernel.order(),
        kernel.scales(),
        kernel.weights()
    );
    println!("support       |x| < {}", kernel.support());
    match kernel.smoothness() {
        Some(s) => println!("smoothness    C^{s}"),
        None => println!("smoothness    (unknown)"),
    }
    // Moments by composite Simpson on the radius (η is a piecewise polynomial; 40 000
    // intervals put the quadrature error far below the printed digits).
    let r_max = kernel.support();
    let m = 40_000;
    let hq = r_max / m as f64;
    let radial = |power: i32| -> f64 {
        let f = |r: f64| r.powi(power + n as i32 - 1) * kernel.eta(r);
        let mut s = f(0.0) + f(r_max);
        for i in 1..m {
            s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * hq);
        }
        s * hq / 3.0
    };
    // Surface of the unit sphere in Rⁿ: 2π^{n/2}/Γ(n/2).
    let gamma_half = |k: usize| -> f64 {
        // Γ(k/2)
        if k % 2 == 0 {
            (1..k / 2).map(|i| i as f64).product()
        } else {
            let mut g = std::f64::consts::PI.sqrt();
            let mut x = 0.5;
            while x < k as f64 / 2.0 - 0.25 {
                g *= x;
                x += 1.0;
            }
            g
        }
    };
    let sphere = 2.0 * std::f64::consts::PI.powf(n as f64 / 2.0) / gamma_half(n);
    if n == 1 {
        let moments: Vec<String> = (0..=kernel.order())
            .map(|j| {
                let v = if j % 2 == 1 { 0.0 } else { 2.0 * radial(j as i32) };
                format!("{v:.3e}")
            })
            .collect();
        println!(
            "moments       ∫ x^j ζ(x) dx, j = 0 … {}: {}   (odd ones vanish by symmetry)",
            kernel.order(),
            moments.join(", ")
        );
    } else {
        let moments: Vec<String> = (0..=kernel.order() / 2)
            .map(|j| format!("{:.3e}", sphere * radial(2 * j as i32)))
            .collect();
        println!(
            "moments       ∫ |x|^(2j) ζ(x) dx, j = 0 … {}: {}   (monomials of odd degree vanish by symmetry)",
            kernel.order() / 2,
            moments.join(", ")
        );
    }
    if let Some(p) = &args.plot {
        match kpde::output::kernel_png(p, &kernel) {
            Ok(()) => eprintln!("kpde kernels: wrote {}", p.display()),
            Err(e) => {
                eprintln!("error: could not write {}: {e}", p.display());
                return ExitCode::from(3);
            }
        }
    }
    ExitCode::SUCCESS
}

fn new_problem(args: NewArgs) -> ExitCode {
    if !(1..=3).contains(&args.dim) {
        return bad_input(format!(
            "kpde new --dim {}: the template is for 1, 2 or 3 dimensions",
            args.dim
        ));
    }
    let path = if args.name.ends_with(".kpde") {
        PathBuf::from(&args.name)
    } else {
        PathBuf::from(format!("{}.kpde", args.name))
    };
    if path.exists() && !args.force {
        return bad_input(format!("{} exists; use --force to overwrite it", path.display()));
    }
    let text = kpde::problem::template(args.dim, &args.name);
    match kpde::output::write_atomic(&path, text.as_bytes()) {
        Ok(()) => {
            println!("wrote {} — run it with: kpde run {}", path.display(), path.display());
            ExitCode::SUCCESS
        }
        Err(e) => bad_input(format!("cannot write {}: {e}", path.display())),
    }
}

/// A snapshot read back: its grid, \[ρ\] and (if present) the exact solution.
type Snapshot = (kpde::grid::Grid, Vec<f64>, Option<Vec<f64>>);

/// A snapshot CSV read back: the grid it lives on and its columns.
fn read_snapshot(path: &std::path::Path) -> Result<Snapshot, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty file")?.split(',').collect();
    let dim = header.iter().position(|h| *h == "rho_i").ok_or("no rho_i column")?;
    let rec = dim + 1;
    let exact = header.iter().position(|h| *h == "exact");
    let mut coords: Vec<Vec<f64>> = vec![Vec::new(); dim];
    let (mut r, mut e) = (Vec::new(), Vec::new());
    for (ln, l) in lines.enumerate() {
        let v: Vec<f64> = l
            .split(',')
            .map(|x| x.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|err| format!("line {}: {err}", ln + 2))?;
        for d in 0..dim {
            coords[d].push(v[d]);
        }
        r.push(v[rec]);
        if let Some(k) = exact {
            e.push(v[k]);
        }
    }
    let mut lower = Vec::new();
    let mut upper = Vec::new();
    let mut h = f64::INFINITY;
    for c in &coords {
        let mut u = c.clone();
        u.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        u.dedup();
        lower.push(u[0]);
        upper.push(*u.last().expect("values"));
        if u.len() > 1 {
            h = h.min(u[1] - u[0]);
        }
    }
    let grid = kpde::grid::Grid::new(&lower, &upper, h).map_err(|e| e.to_string())?;
    if grid.len() != r.len() {
        return Err(format!("{} rows do not form a grid of {} points", r.len(), grid.len()));
    }
    Ok((grid, r, exact.map(|_| e)))
}

fn plot(args: PlotArgs) -> ExitCode {
    let dir = &args.dir;
    let mut names: Vec<String> = match std::fs::read_dir(dir) {
        Ok(d) => d
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .filter(|n| n.starts_with("snapshot_") && n.ends_with(".csv"))
            .collect(),
        Err(e) => {
            return bad_input(format!(
                "{}: {e}; expected the output directory of a run",
                dir.display()
            ))
        }
    };
    names.sort();
    if names.is_empty() {
        return bad_input(format!(
            "{}: no snapshot_NNNN.csv files (1-D and 2-D runs write them)",
            dir.display()
        ));
    }
    let title = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["title"].as_str().map(String::from))
        .unwrap_or_else(|| dir.display().to_string());
    let times: Vec<f64> = std::fs::read_to_string(dir.join("snapshots.pvd"))
        .map(|p| {
            p.split("timestep=\"")
                .skip(1)
                .filter_map(|s| s.split('"').next()?.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    let mut frames = Vec::new();
    let mut grid2 = None;
    for (k, name) in names.iter().enumerate() {
        let path = dir.join(name);
        let (grid, rec, exact) = match read_snapshot(&path) {
            Ok(x) => x,
            Err(e) => return bad_input(format!("{}: {e}", path.display())),
        };
        let t = times.get(k).copied();
        let label = match t {
            Some(t) => format!("{title}, t = {t:.4}"),
            None => format!("{title}, {name}"),
        };
        let png = path.with_extension("png");
        let r = match grid.dim() {
            1 => kpde::output::curve_png(&png, &grid, &rec, exact.as_deref(), &label),
            _ => kpde::output::field_png(&png, &grid, &rec, &label),
        };
        if let Err(e) = r {
            eprintln!("error: {}: {e}", png.display());
            return ExitCode::from(3);
        }
        println!("wrote {}", png.display());
        if grid.dim() == 2 {
            frames.push((t.unwrap_or(k as f64), rec));
            grid2 = Some(grid);
        }
    }
    if let Ok(text) = std::fs::read_to_string(dir.join("errors.csv")) {
        let hist: Vec<(f64, f64)> = text
            .lines()
            .skip(1)
            .filter_map(|l| {
                let mut it = l.split(',');
                Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
            })
            .collect();
        if hist.len() > 1 {
            match kpde::output::error_history_png(&dir.join("error.png"), &hist, &title) {
                Ok(()) => println!("wrote {}", dir.join("error.png").display()),
                Err(e) => eprintln!("warning: error.png: {e}"),
            }
        }
    }
    if args.gif {
        match grid2 {
            Some(g) => match kpde::output::field_gif(&dir.join("snapshots.gif"), &g, &frames, &title) {
                Ok(()) => println!("wrote {}", dir.join("snapshots.gif").display()),
                Err(e) => {
                    eprintln!("error: snapshots.gif: {e}");
                    return ExitCode::from(3);
                }
            },
            None => return bad_input("--gif: the snapshots are not 2-D"),
        }
    }
    ExitCode::SUCCESS
}

/// The output directory of `kpde sweep`/`bench`: `--out`, or `out/<kind>-<file stem>`;
/// checked for writability.
fn output_dir(out: &Option<PathBuf>, file: &std::path::Path, kind: &str) -> Result<PathBuf, ExitCode> {
    let dir = out.clone().unwrap_or_else(|| {
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        PathBuf::from(format!("out/{kind}-{stem}"))
    });
    kpde::output::check_writable(&dir)
        .map_err(|e| bad_input(format!("output directory '{}' is not writable: {e}", dir.display())))?;
    Ok(dir)
}
