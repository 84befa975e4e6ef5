//! `kpde run` under `mpirun` (`--features mpi`): the same run path, `Run::execute_distributed`; rank 0 prints.

use super::args::RunArgs;
use crate::{bad_input, cancel_on_signals, failed, prepare};
use kpde::run::RunError;
use mpi::traits::*;
use std::process::ExitCode;

/// True when this process was started by an MPI launcher (OpenMPI's or a PMI one).
pub fn launched() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"]
        .iter()
        .any(|v| std::env::var_os(v).is_some())
}

/// Processes of this job on this machine (for the default thread count and memory limit).
fn local_ranks() -> usize {
    ["OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.parse().ok())
        .unwrap_or(1)
}

pub fn run(args: RunArgs) -> ExitCode {
    let Some((universe, _threading)) = mpi::initialize_with_threading(mpi::Threading::Funneled) else {
        return bad_input("MPI could not be initialised (kpde was started by mpirun, but MPI_Init_thread failed)");
    };
    let world = universe.world();
    let root = world.rank() == 0;
    let size = world.size() as usize;
    let cancel = cancel_on_signals();
    // Threads per rank: the machine's cores shared among this machine's ranks. The global
    // pool is sized before anything runs in parallel.
    let threads = args.common.threads.unwrap_or_else(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (cores / local_ranks()).max(1)
    });
    if threads == 0 {
        return bad_input("--threads 0: expected a positive number of worker threads");
    }
    if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global() {
        return bad_input(format!("could not start {threads} worker threads: {e}"));
    }
    // Every rank checks the same run; only rank 0 reports, all exit with the same code.
    let quiet_fail = |e: RunError| {
        if root {
            failed(e, false)
        } else {
            ExitCode::from(e.exit_code())
        }
    };
    // --max-memory is per rank; its default shares 80 % of this machine among its ranks.
    let prepared = crate::settings(&args.common, local_ranks(), !args.no_overlap)
        .map_err(|_| 2)
        .and_then(|s| prepare(&args, s, size, Some(world.rank() as usize), root));
    let status = kpde::run::distributed::worst(&world, prepared.as_ref().err().map_or(0, |c| *c));
    let run = match (prepared, status) {
        (Ok(r), 0) => r,
        (Err(c), _) => return ExitCode::from(c),
        (Ok(_), s) => return ExitCode::from(s),
    };
    let talk = root && !args.quiet && !args.json;
    if root && !args.quiet {
        for w in run.warnings() {
            eprintln!("warning: {}: {w}", run.loaded.path.display());
        }
    }
    if talk {
        eprintln!(
            "kpde: solving {} on {size} ranks ({threads} threads each) ...",
            run.loaded.problem.title
        );
    }
    let mut warn = kpde::run::ProgressBar::new(false, run.loaded.problem.t_end).warnings(root && !args.quiet);
    match run.execute_distributed(&world, &mut warn, &cancel) {
        Ok(summary) => {
            if root {
                print!("{}", summary.render(args.json));
            }
            ExitCode::SUCCESS
        }
        Err(e) => quiet_fail(e),
    }
}
