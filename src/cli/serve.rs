//! `kpde serve`: the options into the library's server configuration, the first line, --open.

use super::args::ServeArgs;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

pub fn serve(args: ServeArgs) -> ExitCode {
    let paths = match args.paths.is_empty() {
        true if PathBuf::from("problems").is_dir() => vec![PathBuf::from("problems")],
        true => Vec::new(),
        false => args.paths,
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let max_runs = args.max_runs.unwrap_or(cores);
    if max_runs == 0 || args.max_points == 0 {
        return crate::bad_input("--max-runs and --max-points: expected positive numbers");
    }
    let max_memory = match args.max_memory {
        Some(g) if g > 0.0 && g.is_finite() => g * 1024f64.powi(3),
        Some(g) => return crate::bad_input(format!("--max-memory {g}: expected a positive number of GiB")),
        None => kpde::run::default_memory_limit(max_runs),
    };
    if !kpde::serve::is_loopback(&args.host) {
        eprintln!(
            "warning: kpde serve listens on {}: anyone who can reach this machine on that network can start runs",
            args.host
        );
    }
    let config = kpde::serve::Config {
        paths,
        host: args.host.clone(),
        port: args.port,
        max_runs,
        max_points: args.max_points,
        max_memory,
        calibration: crate::calibration(),
    };
    let open = args.open;
    let result = kpde::serve::serve(config, |addr, skipped| {
        skipped.iter().for_each(|s| eprintln!("warning: {s}"));
        let url = format!("http://{addr}/");
        println!("kpde serve: {url}");
        let _ = std::io::stdout().flush();
        if open {
            let opener = if cfg!(target_os = "macos") { "open" } else { "xdg-open" };
            if let Err(e) = std::process::Command::new(opener).arg(&url).spawn() {
                eprintln!("warning: --open: could not start {opener}: {e}; open {url} yourself");
            }
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
