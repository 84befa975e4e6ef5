//! [`Run::execute_distributed`]: the same run under `mpirun` (`--features mpi`), on the
//! domain-decomposed time loop of [`crate::distributed`]. Rank 0 writes `summary.json`
//! (with the ranks and the decomposition); every rank writes its piece of the final state
//! as `.vti` and `state_rankRRRR.bin`, rank 0 the `.pvti` master; snapshots are written the
//! same way. A checkpoint holds one state file per rank and, written last by rank 0 once
//! every piece exists, `checkpoint.json` with the ranks and the decomposition.

use super::checkpoint::ResumeInfo;
use super::{write, write_summary, Cancel, Distribution, Progress, Run, RunError, RunObserver, Summary};
use crate::distributed::{decompose, solve_observed, Decomposed};
use crate::output::snapshots::{piece_vti, pvti, SnapshotWriter};
use crate::solve::SolveError;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// The worst of every rank's status (0 = fine), on every rank.
pub fn worst(world: &SimpleCommunicator, status: u8) -> u8 {
    let mut out = 0i32;
    world.all_reduce_into(&(status as i32), &mut out, SystemOperation::max());
    out as u8
}

/// Every rank's box (lo, shape), in rank order.
fn boxes(dec: &Decomposed) -> Vec<(Vec<usize>, Vec<usize>)> {
    let b = &dec.block;
    (0..dec.size())
        .map(|r| {
            let coords: Vec<usize> = dec
                .comm()
                .rank_to_coordinates(r)
                .into_iter()
                .map(|c| c as usize)
                .collect();
            let pb = crate::decomposition::Block::new(&b.global, &b.dims, &coords, b.halo)
                .expect("the same decomposition on every rank");
            (pb.owned_lo, pb.owned_shape)
        })
        .collect()
}

impl Run {
    /// Solve over the processes of `world` (every rank calls this with the same run). Only
    /// rank 0's summary carries the file list; every rank returns the same figures. A
    /// failure on any rank fails every rank.
    pub fn execute_distributed(
        &self,
        world: &SimpleCommunicator,
        progress: &mut dyn Progress,
        cancel: &Cancel,
    ) -> Result<Summary, RunError> {
        let l = &self.loaded;
        let rank = world.rank();
        let size = world.size() as usize;
        let root = rank == 0;
        let dec = decompose(&l.problem, &l.discretisation(), world).map_err(|e| RunError::Refused {
            file: l.path.display().to_string(),
            what: format!("{size} ranks: {e}"),
        })?;
        let grid = l.problem.grid(l.h).expect("checked by the decomposition");
        let writer = l.output.as_ref().map(|o| {
            SnapshotWriter::pieces(
                &o.dir,
                grid.clone(),
                o.every,
                true,
                &l.problem.title,
                rank as usize,
                boxes(&dec),
            )
            .vtk_encoding(o.vtk)
        });
        let mut observer = RunObserver::new(writer, progress, cancel, self.resume.as_ref())?;
        let options = self.solve_options();
        let sol = match solve_observed(&l.problem, &l.discretisation(), &options, &dec, &mut observer) {
            Ok(s) => s,
            Err(SolveError::Interrupted { t, step, checkpoint }) => {
                // Every rank stopped after the same step (the decision is global).
                let dir = self.checkpoint_dir();
                let mut info = ResumeInfo::of(self, &checkpoint, observer.writer.as_mut().map(|w| w.export_state()));
                info.ranks = Some(size);
                info.decomposition = Some(dec.block.dims.clone());
                let mine = info.write(&dir, &checkpoint.state, Some(rank as usize));
                // The common part is written last, and only when every piece exists.
                let all_written = worst(world, mine.is_err() as u8) == 0;
                let written = match (mine, all_written) {
                    (Err(e), _) => Err(Box::new(e)),
                    (Ok(()), false) => Err(Box::new(RunError::OtherRank)),
                    (Ok(()), true) if root => info.write_common(&dir).map_err(Box::new),
                    (Ok(()), true) => Ok(()),
                };
                return Err(RunError::Interrupted {
                    t,
                    step,
                    checkpoint: written.map(|()| dir.clone()),
                    resume: format!("mpirun -np {size} kpde run --resume {}", dir.display()),
                    ranks: Some(size),
                });
            }
            Err(e) => return Err(self.failure(e, &observer.warnings)),
        };
        let mut summary = self.summary(sol.solution);
        // Halo exchange times, the largest over the ranks (a collective: every rank takes part).
        let mut times = [0.0f64; 2];
        world.all_reduce_into(
            &[sol.exchange.in_flight, sol.exchange.exposed][..],
            &mut times[..],
            SystemOperation::max(),
        );
        summary.distribution = Some(Distribution {
            ranks: size,
            decomposition: dec.block.dims.clone(),
            threads_per_rank: rayon::current_num_threads(),
            overlap_exchange: options.overlap_exchange,
            exchange_seconds: times[0],
            exchange_exposed_seconds: times[1],
        });
        let mut failure: Option<RunError> = None;
        if let Some(dir) = self.output_dir() {
            let b = &dec.block;
            let error: Option<Vec<f64>> = sol
                .exact
                .as_ref()
                .map(|e| e.iter().zip(&sol.reconstruction).map(|(x, r)| r - x).collect());
            let state = &summary.solution.state;
            let mut arrays: Vec<(&str, &[f64])> = vec![("rho", state), ("rho_rec", &sol.reconstruction)];
            if let (Some(e), Some(err)) = (&sol.exact, &error) {
                arrays.push(("exact", e));
                arrays.push(("error", err));
            }
            let name = |r: i32| format!("final_rank{r:04}.vti");
            let vtk = l.output.as_ref().map(|o| o.vtk).unwrap_or_default();
            let bytes = piece_vti(&grid, &b.owned_lo, &b.owned_shape, &arrays, vtk);
            // The final coefficients of this rank's box, little-endian f64 (exact comparisons).
            let written = write(&dir.join(name(rank)), &bytes).and_then(|()| {
                write(
                    &dir.join(format!("state_rank{rank:04}.bin")),
                    &super::state_bytes(state),
                )
            });
            if let Err(e) = written {
                failure = Some(e);
            }
            if let Some(w) = observer.writer.as_mut() {
                w.finish();
                if let Some(e) = &w.error {
                    failure = Some(RunError::Snapshots {
                        rank: Some(rank as usize),
                        message: e.clone(),
                    });
                }
            }
            let names: Vec<&str> = arrays.iter().map(|a| a.0).collect();
            if root {
                let pieces: Vec<_> = boxes(&dec)
                    .into_iter()
                    .enumerate()
                    .map(|(r, (lo, shape))| (lo, shape, name(r as i32)))
                    .collect();
                let master = pvti(&grid, &pieces, &names);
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
                summary.files = Some(files);
                if let Err(e) =
                    write(&dir.join("final.pvti"), master.as_bytes()).and_then(|()| write_summary(dir, &summary))
                {
                    failure = Some(e);
                }
            }
            // The checkpoint was read by every rank before the solve; it is used up now.
            if root && self.resume.is_some() && failure.is_none() {
                let _ = std::fs::remove_dir_all(dir.join("checkpoint"));
            }
        }
        // Every rank ends with the worst status of all.
        let status = worst(world, failure.as_ref().map_or(0, RunError::exit_code));
        match failure {
            Some(e) => Err(e),
            None if status != 0 => Err(RunError::OtherRank),
            None => Ok(summary),
        }
    }
}
