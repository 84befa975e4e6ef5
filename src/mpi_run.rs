//! `kpde run` under `mpirun` (built with `--features mpi`): the domain-decomposed solve of
//! [`kpde::distributed`]. Rank 0 prints and writes `summary.json` (with the ranks and the
//! decomposition); every rank writes its piece of the final state as `.vti`, rank 0 the
//! `.pvti` master.

use super::{bad_input, engine, file_arg, options, overrides, print_run, threads_ok, RunArgs};
use kpde::problem::load::{load_file, StepChoice};
use mpi::traits::*;
use std::process::ExitCode;

/// True when this process was started by an MPI launcher (OpenMPI's or a PMI one).
pub fn launched() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"]
        .iter()
        .any(|v| std::env::var_os(v).is_some())
}

/// Processes of this job on this machine (for the default thread count).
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
    // Only rank 0 talks; the others report failures through their exit code.
    let fail = |code: u8, message: String| -> ExitCode {
        if root {
            eprintln!("error: {message}");
        }
        ExitCode::from(code)
    };
    if let Err(code) = threads_ok(args.common.threads) {
        return code;
    }
    if args.resume.is_some() {
        return fail(
            2,
            "--resume: checkpoints are not available in distributed (MPI) runs; run without mpirun to resume".into(),
        );
    }
    // Threads per rank: the machine's cores shared among this machine's ranks. The global
    // pool is sized before anything runs in parallel.
    let threads = args.common.threads.unwrap_or_else(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (cores / local_ranks()).max(1)
    });
    if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global() {
        return fail(3, format!("could not start {threads} worker threads: {e}"));
    }
    let file = match file_arg(&args.common, "run") {
        Ok(f) => f,
        Err(c) => return c,
    };
    let loaded = match load_file(&file, &overrides(&args.common, args.out.clone())) {
        Ok(l) => l,
        Err(e) => return fail(2, e.to_string()),
    };
    if let StepChoice::Adaptive { .. } = loaded.step {
        return fail(
            2,
            format!(
                "{}: time.rtol/atol: adaptive stepping is not available in distributed (MPI) runs; \
                 give time.cfl or time.dt",
                loaded.path.display()
            ),
        );
    }
    if let Some(out) = &loaded.output {
        if let Err(e) = kpde::output::check_writable(&out.dir) {
            return fail(
                2,
                format!(
                    "{}: output directory '{}' is not writable: {e}",
                    loaded.path.display(),
                    out.dir.display()
                ),
            );
        }
    }
    let engine = match engine(&args.common.engine) {
        Ok(e) => e,
        Err(c) => return c,
    };
    let mut options = options(&loaded, Some(threads), engine);
    options.skip_empty = !args.common.no_skip;
    let scheme = loaded.scheme();
    let dec = match kpde::distributed::decompose(&loaded.problem, &scheme, &world) {
        Ok(d) => d,
        Err(e) => return fail(2, format!("{}: {} ranks: {e}", loaded.path.display(), world.size())),
    };
    if root && !args.quiet && !args.json {
        eprintln!(
            "kpde: solving {} on {} ranks ({:?} blocks, {} threads each) ...",
            loaded.problem.title,
            world.size(),
            dec.block.dims,
            threads
        );
    }
    let sol = match kpde::distributed::solve(&loaded.problem, &scheme, &options, &dec) {
        Ok(s) => s,
        Err(e) if e.is_input_error() => return fail(2, format!("{}: {e}", loaded.path.display())),
        Err(e) => return fail(3, format!("{}: the solve failed: {e}", loaded.path.display())),
    };
    let mut summary = kpde::output::summary(&loaded, &sol.solution);
    summary["ranks"] = serde_json::json!(world.size());
    summary["decomposition"] = serde_json::json!(dec.block.dims);
    summary["threads_per_rank"] = serde_json::json!(threads);
    summary["skip_empty"] = serde_json::json!(options.skip_empty);
    summary["problem_fnv1a64"] = serde_json::json!(format!("{:016x}", kpde::output::fnv1a64(loaded.text.as_bytes())));
    let mut status = 0u8;
    if let Some(out) = &loaded.output {
        let grid = kpde::grid::Grid::new(&loaded.problem.lower, &loaded.problem.upper, loaded.h)
            .expect("checked by the solve");
        let b = &dec.block;
        let error: Option<Vec<f64>> = sol
            .exact
            .as_ref()
            .map(|e| e.iter().zip(&sol.reconstruction).map(|(x, r)| r - x).collect());
        let mut arrays: Vec<(&str, &[f64])> = vec![("rho", &sol.solution.state), ("rho_rec", &sol.reconstruction)];
        if let (Some(e), Some(err)) = (&sol.exact, &error) {
            arrays.push(("exact", e));
            arrays.push(("error", err));
        }
        let name = |r: i32| format!("final_rank{r:04}.vti");
        let text = kpde::output::snapshots::piece_vti(&grid, &b.owned_lo, &b.owned_shape, &arrays);
        if let Err(e) = kpde::output::write_atomic(&out.dir.join(name(world.rank())), text.as_bytes()) {
            eprintln!("error: rank {}: could not write its piece: {e}", world.rank());
            status = 3;
        }
        if root {
            let pieces: Vec<_> = (0..world.size())
                .map(|r| {
                    let coords: Vec<usize> = dec
                        .comm()
                        .rank_to_coordinates(r)
                        .into_iter()
                        .map(|c| c as usize)
                        .collect();
                    let pb = kpde::decomposition::Block::new(&b.global, &b.dims, &coords, b.halo)
                        .expect("the same decomposition on every rank");
                    (pb.owned_lo, pb.owned_shape, name(r))
                })
                .collect();
            let names: Vec<&str> = arrays.iter().map(|a| a.0).collect();
            let master = kpde::output::snapshots::pvti(&grid, &pieces, &names);
            let mut files: Vec<String> = pieces.iter().map(|p| p.2.clone()).collect();
            files.push("final.pvti".into());
            summary["files"] = serde_json::json!(files);
            let written = kpde::output::write_atomic(&out.dir.join("final.pvti"), master.as_bytes()).and_then(|_| {
                let text = serde_json::to_string_pretty(&summary).expect("a JSON value serialises") + "\n";
                kpde::output::write_atomic(&out.dir.join("summary.json"), text.as_bytes())
            });
            if let Err(e) = written {
                eprintln!("error: could not write into {}: {e}", out.dir.display());
                status = 3;
            }
        }
    }
    // Every rank ends with the worst status of all.
    let mut worst = 0i32;
    world.all_reduce_into(&(status as i32), &mut worst, mpi::collective::SystemOperation::max());
    if worst != 0 {
        return ExitCode::from(worst as u8);
    }
    if root {
        if args.json {
            println!("{summary}");
        } else {
            print_run(&loaded, &sol.solution);
            println!("  ranks    {} ({:?} blocks)", world.size(), dec.block.dims);
        }
    }
    ExitCode::SUCCESS
}
