//! The command line's arguments (clap) and their help texts.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

pub const EXAMPLES: &str = "\
Examples:
  kpde run problems/burgers.kpde                         solve with the file's settings
  kpde run problems/burgers.kpde --h 2^-12 --eps 2^-7 --json
                                                         override h and ε, print one JSON object
  kpde check problems/burgers.kpde                       show what the solver will do

Exit codes: 0 success, 2 bad input (file, expression, option), 3 the solve failed.";

pub const RUN_EXAMPLES: &str = "\
Examples:
  kpde run problems/burgers.kpde
  kpde run problems/burgers_b.kpde --h 2^-12 --eps 2^-8 --json
  kpde run problems/burgers.kpde --dt 2^-14 --scheme ssprk3 --out out/ssp
  kpde run problems/burgers.kpde --set kernel.order=6 --set params.delta=0.4

Values of --h, --eps, --t-end, --dt and --cfl are numbers or constant expressions
(2^-13, pi/8, or names from the file's [params]). A command-line value replaces the
file's; --dt replaces a dt or cfl from [time], and likewise --cfl. Any other value of the
file can be replaced with --set KEY=VALUE (dotted TOML key, TOML value).";

pub const CHECK_EXAMPLES: &str = "\
Example:
  kpde check problems/burgers.kpde --h 2^-10

Prints the dimension, the grid, the stencil, which convolutions f needs, f after
simplification, ∂f/∂ρ and ∂f/∂(∇ρ), the stable time step and the memory the run takes.";

#[derive(Parser)]
#[command(name = "kpde", version, about = "Kernel-based solver for ∂t ρ + f(t, x, ρ, ∇ρ) = 0", after_help = EXAMPLES)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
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
    /// The playground: a page in the browser that edits, runs and animates problems live.
    #[cfg(feature = "serve")]
    #[command(after_help = SERVE_EXAMPLES)]
    Serve(ServeArgs),
    /// Measure this machine's direct/FFT cost ratio for the automatic engine choice and store it
    /// in kpde's cache ($KPDE_CACHE_DIR, else $XDG_CACHE_HOME/kpde, else ~/.cache/kpde).
    #[command(
        after_help = "Example:\n  kpde calibrate            (about a second; `kpde check FILE` then shows the ratio in use)"
    )]
    Calibrate(CalibrateArgs),
}

#[derive(Args)]
pub struct CalibrateArgs {
    /// Measure and print, but do not write the file.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(Args)]
pub struct KernelArgs {
    /// Space dimension n.
    #[arg(long, default_value_t = 1)]
    pub dim: usize,
    /// Smoothness parameter k of φ_{n,k}.
    #[arg(long, default_value_t = 2)]
    pub k: usize,
    /// Order (even).
    #[arg(long, default_value_t = 4)]
    pub order: usize,
    /// Scales a_j (comma-separated; default 1, 4/5, 3/5, …).
    #[arg(long)]
    pub scales: Option<String>,
    /// Plot η and η' into this PNG (or SVG, by the extension).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Also show the grid stencil at this eps/h (ε = 1): its weights and discrete moments.
    #[arg(long)]
    pub eps_over_h: Option<f64>,
    /// With --eps-over-h: the reproducing stencil of this P beside the plain one.
    #[arg(long, requires = "eps_over_h")]
    pub reproduce: Option<usize>,
}

#[derive(Args)]
pub struct PlotArgs {
    /// The output directory of a run.
    pub dir: PathBuf,
    /// Also write snapshots.gif (2-D).
    #[arg(long)]
    pub gif: bool,
}

pub const SERVE_EXAMPLES: &str = "\
Examples:
  kpde serve                       the files in problems/ at http://127.0.0.1:8765/
  kpde serve my.kpde --port 0 --open
                                   one file, any free port, opened in the browser

The first line on stdout is `kpde serve: http://HOST:PORT/`. Ctrl-C or SIGTERM cancels the
running solves and exits 0. The page works offline; its API is described in the README.";

#[cfg(feature = "serve")]
#[derive(Args)]
pub struct ServeArgs {
    /// Problem files, or folders whose .kpde files are served (default: problems/ if present).
    pub paths: Vec<PathBuf>,
    /// Port (0: any free port).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Address to listen on. Anything but a loopback address lets anyone on that network
    /// start runs on this machine (a warning says so).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Open the page in the browser (xdg-open, open).
    #[arg(long)]
    pub open: bool,
    /// At most this many solves at once; more are answered 429 (default: the number of cores).
    #[arg(long)]
    pub max_runs: Option<usize>,
    /// Refuse runs on grids of more points than this (default 2^22).
    #[arg(long, default_value_t = 1 << 22)]
    pub max_points: usize,
    /// Refuse runs estimated to need more memory than this (GiB; default 80 % of the
    /// machine's, shared by --max-runs solves).
    #[arg(long, value_name = "GIB")]
    pub max_memory: Option<f64>,
}

#[derive(Args)]
pub struct NewArgs {
    /// Name of the problem (the file is NAME.kpde unless NAME ends in .kpde).
    pub name: String,
    /// Space dimension (1, 2 or 3).
    #[arg(long, default_value_t = 1)]
    pub dim: usize,
    /// Overwrite an existing file.
    #[arg(long)]
    pub force: bool,
}

pub const BENCH_EXAMPLES: &str = "\
Examples:
  kpde bench problems/burgers.kpde
  kpde bench problems/burgers.kpde --h 2^-10,2^-12,2^-14 --eps 2^-6,2^-7,2^-8 --engine direct

--h and --eps are paired in order (the i-th h with the i-th eps). Without them: the file's
(h, eps) and two coarser levels, (4h, 2 eps) and (2h, sqrt(2) eps). Each run prints and
writes (bench.csv, bench.png in --out, default out/bench-<file>) the error, wall time,
points, steps, taps and multiply-adds per second (the direct sum's count: (n + 1) per
(k, -k) pair and point; for the FFT engine the same count is the direct-equivalent rate).";

#[derive(Args)]
pub struct BenchArgs {
    /// The problem file (with `exact`).
    pub file: PathBuf,
    /// Values of h, comma-separated (paired with --eps).
    #[arg(long, allow_hyphen_values = true)]
    pub h: Option<String>,
    /// Values of ε, comma-separated.
    #[arg(long, allow_hyphen_values = true)]
    pub eps: Option<String>,
    /// Convolution engine: direct, fft or auto.
    #[arg(long, default_value = "auto")]
    pub engine: String,
    /// Worker threads.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also run what `kpde run --tol TOL` chooses and mark it (at its time with the pilots).
    #[arg(long, value_name = "TOL", allow_hyphen_values = true)]
    pub tol: Option<f64>,
    /// `[kernel] reproduce` of each (h, ε) pair, comma-separated (one value: every pair; 0: the
    /// plain kernel); the plot draws one line per value.
    #[arg(long, value_name = "P")]
    pub reproduce: Option<String>,
}

pub const SWEEP_EXAMPLES: &str = "\
Examples:
  kpde sweep problems/burgers.kpde --h 2^-9:2^-12 --eps 2^-6:2^-9
  kpde sweep problems/burgers.kpde --paper-table --h 2^-9:2^-14      the paper's Table 3, rows h >= 2^-14
  kpde sweep problems/burgers_b.kpde --paper-table                   all 46 entries of Table 4 (hours)

A range A:B is every power of two from A to B; a list is comma-separated; eps <= h is skipped.
--paper-table runs the paper's entries for the file's series (A: order-4 kernel from phi_{1,2};
B: phi_{1,1}) at dt = 0.05 eps, beside the paper's values. Tables, fit and heat map go to --out
(default out/sweep-<file name>) with each finished entry (entries/), reused by the same sweep.";

#[derive(Args)]
pub struct SweepArgs {
    /// The problem file (it must give `exact`).
    pub file: PathBuf,
    /// Values of h: A:B (powers of two from A to B) or a comma-separated list.
    #[arg(long, allow_hyphen_values = true, value_name = "RANGE")]
    pub h: Option<String>,
    /// Values of ε, like --h.
    #[arg(long, allow_hyphen_values = true, value_name = "RANGE")]
    pub eps: Option<String>,
    /// Refine along h = ε/R instead of over a table: one run per ε of --eps, and the observed order.
    #[arg(long, value_name = "R", conflicts_with_all = ["h", "paper_table"])]
    pub ratio: Option<f64>,
    /// Omit pairs with ε ≤ h from the table instead of listing them as skipped.
    #[arg(long)]
    pub only_eps_above_h: bool,
    /// Run the entries of the paper's table for this file's series (restricted by --h/--eps if given).
    #[arg(long)]
    pub paper_table: bool,
    /// With --paper-table: solve nothing, fit the paper's printed values (the fit's check).
    #[arg(long, requires = "paper_table")]
    pub fit_paper_values: bool,
    /// Print each entry beside the paper's value (`paper`).
    #[arg(long, value_name = "WHAT")]
    pub compare: Option<String>,
    /// Fixed dt = C·ε (default: the paper's 0.05 with --paper-table, else the file's time step).
    #[arg(long, value_name = "C")]
    pub dt_over_eps: Option<f64>,
    /// Output directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Entries run side by side (when each is small).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Replace a value of the file (as for run).
    #[arg(long, value_name = "KEY=VALUE", allow_hyphen_values = true)]
    pub set: Vec<String>,
    /// No progress lines on stderr.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Args)]
pub struct CommonArgs {
    /// The problem file (.kpde, TOML).
    pub file: Option<PathBuf>,
    /// Grid spacing h (replaces [discretisation] h).
    #[arg(long, allow_hyphen_values = true, value_name = "H")]
    pub h: Option<String>,
    /// Kernel scale ε (replaces [discretisation] eps).
    #[arg(long, allow_hyphen_values = true, value_name = "E")]
    pub eps: Option<String>,
    /// Final time (replaces [domain] t_end).
    #[arg(long = "t-end", allow_hyphen_values = true, value_name = "T")]
    pub t_end: Option<String>,
    /// A fixed time step (replaces [time] dt or cfl).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "cfl", value_name = "DT")]
    pub dt: Option<String>,
    /// Fraction of the computed stable step (replaces [time] dt or cfl).
    #[arg(long, allow_hyphen_values = true, value_name = "C")]
    pub cfl: Option<String>,
    /// Runge–Kutta method: rk4, ssprk3, euler.
    #[arg(long, value_name = "S")]
    pub scheme: Option<String>,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Convolution engine: direct, fft or auto (the cost model's choice; default).
    #[arg(long, value_name = "E", default_value = "auto")]
    pub engine: String,
    /// Convolve also where the state is zero (turns off the empty-window skip).
    #[arg(long)]
    pub no_skip: bool,
    /// Evaluate f's parts of the coordinates alone at every stage, not once per point (same results).
    #[arg(long)]
    pub no_hoist: bool,
    /// Evaluate f and the exact solution in full on every block of points instead of skipping
    /// what is constant over the block's input ranges (results are the same, bitwise).
    #[arg(long)]
    pub no_fold: bool,
    /// Refuse runs estimated to need more memory than this (GiB; default 80 % of the machine's).
    #[arg(long, value_name = "GIB")]
    pub max_memory: Option<f64>,
    /// Stop (exit 3) instead of warning when a validity guard fires: the solution reaching a
    /// zero edge of the box, or ceasing to be smooth ([checks] edge and smoothness = "stop").
    #[arg(long)]
    pub strict: bool,
    /// Choose h and eps for this L∞ error of [ρ] at t_end (replaces [discretisation] tol): pilot
    /// solves around the file's h and eps fit the error model, the cheapest choice meeting it runs.
    #[arg(long, value_name = "TOL", allow_hyphen_values = true)]
    pub tol: Option<String>,
    /// Do not estimate the error from companion solves (error_estimate is then null).
    #[arg(long)]
    pub no_estimate: bool,
    /// Replace any value of the file: --set kernel.order=6, --set params.delta=0.25,
    /// --set 'pde.f="rho_x"' (repeatable; applied after the file, before the options above).
    #[arg(long, value_name = "KEY=VALUE", allow_hyphen_values = true)]
    pub set: Vec<String>,
}

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Output directory (replaces [output] dir); summary.json is written there.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print exactly one JSON object on stdout (messages go to stderr).
    #[arg(long)]
    pub json: bool,
    /// No messages on stderr except errors.
    #[arg(long)]
    pub quiet: bool,
    /// Continue an interrupted run from the checkpoint in its output directory (no FILE).
    #[arg(long, value_name = "OUT_DIR", conflicts_with = "file")]
    pub resume: Option<PathBuf>,
    /// Under mpirun: compute each rank's whole extended box after the halo exchange instead of
    /// overlapping the exchange with the interior (for comparisons; same results).
    #[arg(long)]
    pub no_overlap: bool,
}
