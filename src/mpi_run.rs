//! `kpde run` under `mpirun` (built with `--features mpi`): the domain-decomposed solve of
//! [`kpde::distributed`]. Rank 0 prints and writes `summary.json` (with the ranks and the
//! decomposition); every rank writes its piece of the final state as `.vti` (and
//! `state_rankRRRR.bin`), rank 0 the `.pvti` master; snapshots are written the same way.
//!
//! SIGUSR1 (which mpirun forwards to every rank), SIGTERM or SIGINT delivered to the ranks
//! stop the run at the end of a step with a checkpoint: every rank writes
//! `checkpoint/state_rankRRRR.bin`, then rank 0 `checkpoint/checkpoint.json` with the number
//! of ranks and the decomposition. `--resume` needs the same number of ranks.

use super::{
    apply_resume, bad_input, checkpoint_dir, engine, install_signal_handlers, load_for_run, options, print_run,
    read_resume_info, read_state, threads_ok, ResumeInfo, RunArgs, RunObserver,
};
use kpde::output::snapshots::SnapshotWriter;
use kpde::problem::load::StepChoice;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::process::ExitCode;

/// The worst of every rank's status (0 = fine), on every rank.
fn worst(world: &SimpleCommunicator, status: u8) -> u8 {
    let mut out = 0i32;
    world.all_reduce_into(&(status as i32), &mut out, SystemOperation::max());
    out as u8
}

/// Every rank's box (lo, shape), in rank order.
fn boxes(dec: &kpde::distributed::Decomposed) -> Vec<(Vec<usize>, Vec<usize>)> {
    let b = &dec.block;
    (0..dec.size())
        .map(|r| {
            let coords: Vec<usize> = dec
                .comm()
                .rank_to_coordinates(r)
                .into_iter()
                .map(|c| c as usize)
                .collect();
            let pb = kpde::decomposition::Block::new(&b.global, &b.dims, &coords, b.halo)
                .expect("the same decomposition on every rank");
            (pb.owned_lo, pb.owned_shape)
        })
        .collect()
}

fn state_bytes(state: &[f64]) -> Vec<u8> {
    state.iter().flat_map(|v| v.to_le_bytes()).collect()
}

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

pub fn run(mut args: RunArgs) -> ExitCode {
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
    install_signal_handlers();
    let rank = world.rank();
    let size = world.size() as usize;
    // --resume: every rank reads the common part and its own state.
    let mut resume_info: Option<ResumeInfo> = None;
    if let Some(dir) = args.resume.clone() {
        let read = read_resume_info(&dir).and_then(|mut info| {
            match info.ranks {
                Some(n) if n == size => {}
                Some(n) => {
                    return Err(format!(
                    "--resume {}: the checkpoint was written by {n} ranks (decomposition {:?}), this run has {size}; \
                         each rank's state is its own box of the grid, so resume with mpirun -np {n}",
                    dir.display(),
                    info.decomposition.clone().unwrap_or_default()
                ))
                }
                None => {
                    return Err(format!(
                        "--resume {}: the checkpoint was written by a single-process run; resume it without mpirun",
                        dir.display()
                    ))
                }
            }
            info.solver.state = read_state(&dir.join("checkpoint").join(format!("state_rank{rank:04}.bin")), &dir)?;
            Ok(info)
        });
        // Every rank must agree before anything else happens.
        let ok = read.is_ok();
        if worst(&world, (!ok) as u8) != 0 {
            return match read {
                Err(e) => fail(2, e),
                Ok(_) => fail(
                    2,
                    format!(
                        "--resume {}: another rank could not read its part of the checkpoint",
                        dir.display()
                    ),
                ),
            };
        }
        let info = read.expect("checked");
        apply_resume(&mut args, &info, &dir);
        resume_info = Some(info);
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
    let loaded = match load_for_run(&args, resume_info.as_ref(), &|e| fail(2, e)) {
        Ok(l) => l,
        Err(code) => return code,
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
    options.hoist = !args.common.no_hoist;
    options.fold = !args.common.no_fold;
    options.overlap_exchange = !args.no_overlap;
    if let Some(info) = &resume_info {
        options.resume = Some(std::sync::Arc::new(info.solver.clone()));
    }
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
    let grid = kpde::grid::Grid::new(&loaded.problem.lower, &loaded.problem.upper, loaded.h)
        .expect("checked by the decomposition");
    // The single-process observer (snapshots as pieces here; no progress bar).
    let mut observer = RunObserver {
        bar: None,
        t_end: loaded.problem.t_end,
        writer: loaded.output.as_ref().map(|o| {
            SnapshotWriter::pieces(
                &o.dir,
                grid.clone(),
                o.every,
                true,
                &loaded.problem.title,
                rank as usize,
                boxes(&dec),
            )
        }),
    };
    if let (Some(w), Some(info)) = (observer.writer.as_mut(), &resume_info) {
        if let Some(state) = &info.snapshots {
            if let Err(e) = w.restore_state(state) {
                return fail(2, format!("--resume: {e}"));
            }
        }
    }
    let sol = match kpde::distributed::solve_observed(&loaded.problem, &scheme, &options, &dec, &mut observer) {
        Ok(s) => s,
        Err(e) if e.is_input_error() => return fail(2, format!("{}: {e}", loaded.path.display())),
        Err(kpde::solve::SolveError::Interrupted { t, step, checkpoint }) => {
            // Every rank stopped after the same step (the decision is global).
            let dir = checkpoint_dir(&loaded);
            let cp = dir.join("checkpoint");
            let mine = std::fs::create_dir_all(&cp).and_then(|_| {
                kpde::output::write_atomic(
                    &cp.join(format!("state_rank{rank:04}.bin")),
                    &state_bytes(&checkpoint.state),
                )
            });
            if let Err(e) = &mine {
                eprintln!("error: rank {rank}: could not write its checkpoint state: {e}");
            }
            // The common part is written last, and only when every piece exists.
            let all_written = worst(&world, mine.is_err() as u8) == 0;
            if root && all_written {
                let mut info = ResumeInfo::of(
                    &loaded,
                    &args,
                    &checkpoint,
                    observer.writer.as_ref().map(|w| w.export_state()),
                );
                info.threads = args.common.threads;
                info.ranks = Some(size);
                info.decomposition = Some(dec.block.dims.clone());
                let text = serde_json::to_string_pretty(&info).expect("serialises") + "\n";
                match kpde::output::write_atomic(&cp.join("checkpoint.json"), text.as_bytes()) {
                    Ok(()) => eprintln!(
                        "kpde: interrupted at t = {t} after step {step}; checkpoint of {size} ranks in {}; \
                         continue with: mpirun -np {size} kpde run --resume {}",
                        cp.display(),
                        dir.display()
                    ),
                    Err(e) => eprintln!("error: interrupted at t = {t}, but the checkpoint could not be written: {e}"),
                }
            } else if root {
                eprintln!("error: interrupted at t = {t}, but not every rank could write its checkpoint state");
            }
            return ExitCode::from(130);
        }
        Err(e) => return fail(3, format!("{}: the solve failed: {e}", loaded.path.display())),
    };
    let mut summary = kpde::output::summary(&loaded, &sol.solution);
    summary["ranks"] = serde_json::json!(world.size());
    summary["decomposition"] = serde_json::json!(dec.block.dims);
    summary["threads_per_rank"] = serde_json::json!(threads);
    summary["skip_empty"] = serde_json::json!(options.skip_empty);
    summary["hoist"] = serde_json::json!(options.hoist);
    summary["fold"] = serde_json::json!(options.fold);
    summary["overlap_exchange"] = serde_json::json!(options.overlap_exchange);
    // Halo exchange times, the largest over the ranks (a collective: every rank takes part).
    let mut times = [0.0f64; 2];
    world.all_reduce_into(
        &[sol.exchange.in_flight, sol.exchange.exposed][..],
        &mut times[..],
        SystemOperation::max(),
    );
    summary["exchange_seconds"] = serde_json::json!(times[0]);
    summary["exchange_exposed_seconds"] = serde_json::json!(times[1]);
    summary["problem_fnv1a64"] = serde_json::json!(format!("{:016x}", kpde::output::fnv1a64(loaded.text.as_bytes())));
    let mut status = 0u8;
    if let Some(out) = &loaded.output {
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
        // The final coefficients of this rank's box, little-endian f64 (exact comparisons).
        let written = kpde::output::write_atomic(&out.dir.join(name(rank)), text.as_bytes()).and_then(|_| {
            kpde::output::write_atomic(
                &out.dir.join(format!("state_rank{rank:04}.bin")),
                &state_bytes(&sol.solution.state),
            )
        });
        if let Err(e) = written {
            eprintln!("error: rank {rank}: could not write its piece: {e}");
            status = 3;
        }
        if let Some(w) = observer.writer.as_mut() {
            w.finish();
            if let Some(e) = &w.error {
                eprintln!("error: rank {rank}: writing snapshots failed: {e}");
                status = 3;
            }
        }
        if root {
            let pieces: Vec<_> = boxes(&dec)
                .into_iter()
                .enumerate()
                .map(|(r, (lo, shape))| (lo, shape, name(r as i32)))
                .collect();
            let names: Vec<&str> = arrays.iter().map(|a| a.0).collect();
            let master = kpde::output::snapshots::pvti(&grid, &pieces, &names);
            let mut files: Vec<String> = observer
                .writer
                .as_ref()
                .map(|w| {
                    w.files
                        .iter()
                        .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
                        .collect()
                })
                .unwrap_or_default();
            files.extend(pieces.iter().map(|p| p.2.clone()));
            files.push("final.pvti".into());
            summary["files"] = serde_json::json!(files);
            if resume_info.is_some() {
                summary["resumed"] = serde_json::json!(true);
            }
            let written = kpde::output::write_atomic(&out.dir.join("final.pvti"), master.as_bytes()).and_then(|_| {
                let text = serde_json::to_string_pretty(&summary).expect("a JSON value serialises") + "\n";
                kpde::output::write_atomic(&out.dir.join("summary.json"), text.as_bytes())
            });
            if let Err(e) = written {
                eprintln!("error: could not write into {}: {e}", out.dir.display());
                status = 3;
            }
        }
        // The checkpoint was read by every rank before the solve; it is used up now.
        if root && resume_info.is_some() && status == 0 {
            let _ = std::fs::remove_dir_all(out.dir.join("checkpoint"));
        }
    }
    // Every rank ends with the worst status of all.
    let status = worst(&world, status);
    if status != 0 {
        return ExitCode::from(status);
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
