//! The `kpde` command line: parse the arguments, call the library, print.
//!
//! Exit codes: 0 success, 2 bad input (file, expression, option), 3 the solve failed,
//! 130 interrupted (with a checkpoint).

mod cli;

use clap::Parser;
use cli::args::{CalibrateArgs, Cli, Command, CommonArgs, NewArgs, RunArgs};
use kpde::calibrate::Calibration;
use kpde::problem::load::Overrides;
use kpde::rhs::Engine;
use kpde::run::{Cancel, ProgressBar, Run, RunError, Settings};
use std::path::PathBuf;
use std::process::ExitCode;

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
        Command::Run(args) if cli::mpi::launched() => cli::mpi::run(args),
        Command::Run(args) => run(args),
        Command::Check(args) => check(args),
        Command::Sweep(args) => cli::study::sweep(args),
        Command::Bench(args) => cli::study::bench(args),
        Command::Kernels(args) => cli::study::kernels(args),
        Command::New(args) => new_problem(args),
        Command::Plot(args) => cli::study::plot(args),
        Command::Calibrate(args) => calibrate(args),
        #[cfg(feature = "serve")]
        Command::Serve(args) => cli::serve::serve(args),
    }
}

/// Print `message` as an error and exit 2.
pub fn bad_input(message: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {message}");
    ExitCode::from(2)
}

/// The engine calibration from kpde's cache directory (`kpde calibrate` writes it).
pub fn calibration() -> Calibration {
    kpde::calibrate::load_from(kpde::calibrate::cache_file())
}

/// The engine named on the command line.
pub fn engine(name: &str) -> Result<Engine, ExitCode> {
    Engine::by_name(name).ok_or_else(|| bad_input(format!("--engine {name}: expected direct, fft or auto")))
}

/// The command line's replacements of the file's values.
pub fn overrides(c: &CommonArgs, out: Option<PathBuf>) -> Overrides {
    Overrides {
        h: c.h.clone(),
        eps: c.eps.clone(),
        t_end: c.t_end.clone(),
        dt: c.dt.clone(),
        cfl: c.cfl.clone(),
        scheme: c.scheme.clone(),
        tol: c.tol.clone(),
        out,
        set: c.set.clone(),
        strict: c.strict,
    }
}

/// The run settings of the command line; `ranks_on_host` shares the default memory limit.
pub fn settings(c: &CommonArgs, ranks_on_host: usize, overlap: bool) -> Result<Settings, ExitCode> {
    Ok(Settings {
        threads: c.threads,
        engine: engine(&c.engine)?,
        calibration: calibration(),
        skip_empty: !c.no_skip,
        hoist: !c.no_hoist,
        fold: !c.no_fold,
        max_memory: Some(match c.max_memory {
            Some(g) => g * 1024f64.powi(3),
            None => kpde::run::default_memory_limit(ranks_on_host),
        }),
        overlap_exchange: overlap,
        estimate: !c.no_estimate,
        ..Settings::default()
    })
}

/// SIGINT, SIGTERM and SIGUSR1 (which OpenMPI's mpirun forwards to every rank) set the
/// token; the run stops at the end of the current step with a checkpoint.
pub fn cancel_on_signals() -> Cancel {
    let cancel = Cancel::new();
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGUSR1,
    ] {
        // Registration fails only for forbidden signals; these are allowed.
        let _ = signal_hook::flag::register(sig, cancel.flag());
    }
    cancel
}

/// Report a run's failure: the message, the failure report's files, the exit code.
pub fn failed(e: RunError, talk: bool) -> ExitCode {
    match &e {
        RunError::Interrupted { .. } => eprintln!("kpde: {e}"),
        RunError::Failed { report, .. } => {
            eprintln!("error: {e}");
            match report {
                Ok(files) if talk => files.iter().for_each(|f| eprintln!("kpde: wrote {}", f.display())),
                Ok(_) => {}
                Err(w) => eprintln!("error: {w}"),
            }
        }
        _ => eprintln!("error: {e}"),
    }
    ExitCode::from(e.exit_code())
}

/// The run to do: continued from a checkpoint, or the file with the command line's values.
/// Failures are printed when `talk` (not by MPI ranks other than 0); the exit code is returned.
pub fn prepare(args: &RunArgs, s: Settings, ranks: usize, rank: Option<usize>, talk: bool) -> Result<Run, u8> {
    let run = match &args.resume {
        Some(dir) => Run::resume(dir, s, ranks, rank),
        None => {
            let Some(file) = args.common.file.clone() else {
                if talk {
                    bad_input("kpde run: give a problem file (see 'kpde run --help')");
                }
                return Err(2);
            };
            Run::load(&file, overrides(&args.common, args.out.clone()), s, ranks)
        }
    };
    run.map_err(|e| {
        let code = e.exit_code();
        if talk {
            failed(e, false);
        }
        code
    })
}

fn run(args: RunArgs) -> ExitCode {
    let cancel = cancel_on_signals();
    let prepared = settings(&args.common, 1, !args.no_overlap)
        .map_err(|_| 2)
        .and_then(|s| prepare(&args, s, 1, None, true));
    let mut run = match prepared {
        Ok(r) => r,
        Err(code) => return ExitCode::from(code),
    };
    let talk = !args.quiet && !args.json;
    if talk && run.loaded.tol.is_some() {
        eprintln!(
            "kpde: solving pilots for --tol {:e} ...",
            run.loaded.tol.unwrap_or_default()
        );
    }
    if let Err(e) = run.plan_tolerance() {
        return failed(e, false);
    }
    if !args.quiet {
        for w in run.warnings() {
            eprintln!("warning: {}: {w}", run.loaded.path.display());
        }
    }
    let l = &run.loaded;
    if talk {
        eprintln!(
            "kpde: solving {} (h = {}, eps = {}, t_end = {}) ...",
            l.problem.title, l.h, l.eps, l.problem.t_end
        );
    }
    let mut bar = ProgressBar::new(talk, l.problem.t_end).warnings(!args.quiet);
    match run.execute(&mut bar, &cancel) {
        Ok(summary) => {
            if talk {
                if let Some(dir) = run.output_dir() {
                    eprintln!("kpde: wrote {}", dir.join("summary.json").display());
                }
            }
            print!("{}", summary.render(args.json));
            ExitCode::SUCCESS
        }
        Err(e) => failed(e, talk),
    }
}

fn check(args: CommonArgs) -> ExitCode {
    let Some(file) = args.file.clone() else {
        return bad_input("kpde check: give a problem file (see 'kpde check --help')");
    };
    let Ok(s) = settings(&args, 1, true) else {
        return ExitCode::from(2);
    };
    let report = Run::load(&file, overrides(&args, None), s, 1)
        .and_then(|mut run| run.plan_tolerance().map(|_| run))
        .and_then(|run| kpde::check::check(&run, &args.engine));
    match report {
        Ok(r) => {
            print!("{r}");
            ExitCode::SUCCESS
        }
        Err(e) => failed(e, false),
    }
}

fn calibrate(args: CalibrateArgs) -> ExitCode {
    let before = calibration();
    let (ms, ratio) = kpde::calibrate::measure();
    ms.iter().for_each(|m| println!("{m}"));
    println!("{}", kpde::calibrate::ratio_line(ratio, &before));
    if args.dry_run {
        return ExitCode::SUCCESS;
    }
    let Some(path) = kpde::calibrate::cache_file() else {
        return bad_input(kpde::calibrate::CalibrationError::NoCacheDirectory);
    };
    match kpde::calibrate::save(&path, ratio, &ms) {
        Ok(()) => {
            println!("wrote {}", path.display());
            ExitCode::SUCCESS
        }
        Err(e) => bad_input(e),
    }
}

fn new_problem(args: NewArgs) -> ExitCode {
    match kpde::problem::write_template(&args.name, args.dim, args.force) {
        Ok(path) => {
            println!("wrote {} — run it with: kpde run {}", path.display(), path.display());
            ExitCode::SUCCESS
        }
        Err(e) => bad_input(e),
    }
}
