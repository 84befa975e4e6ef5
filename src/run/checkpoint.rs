//! The checkpoint an interrupted run leaves in `OUT/checkpoint/`: `checkpoint.json` (the
//! problem file's text, the overrides and switches of the run, the solver's state as bit
//! patterns, the snapshot writer's schedule) and the coefficients, little-endian f64, in
//! `state.bin` — one `state_rankRRRR.bin` per process for a distributed run.

use super::{Run, RunError, Settings};
use crate::problem::load::Overrides;
use crate::rhs::Engine;
use crate::solve::Checkpoint;
use std::path::{Path, PathBuf};

/// A checkpoint that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// `checkpoint.json` is missing or unreadable.
    #[error("--resume {dir}: no usable checkpoint ({reason}); expected {dir}/checkpoint/checkpoint.json from an interrupted run")]
    Missing {
        /// The output directory.
        dir: PathBuf,
        /// The cause.
        reason: String,
    },
    /// A state file is missing or truncated.
    #[error("--resume {dir}: {file}: {reason}")]
    State {
        /// The output directory.
        dir: PathBuf,
        /// The state file's name.
        file: String,
        /// The cause.
        reason: String,
    },
    /// The number of processes differs from the interrupted run's.
    #[error("--resume {dir}: {what}")]
    Ranks {
        /// The output directory.
        dir: PathBuf,
        /// What differs and how to resume.
        what: String,
    },
    /// The snapshot writer's saved schedule is malformed.
    #[error("--resume: {0}")]
    Snapshots(#[from] crate::output::snapshots::MalformedState),
    /// The engine named in the checkpoint is unknown.
    #[error("--resume: the checkpoint names the engine '{0}'; expected direct, fft or auto")]
    Engine(String),
}

/// What `--resume` needs besides the coefficients.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct ResumeInfo {
    /// The problem file as given.
    pub file: String,
    /// Its text.
    pub text: String,
    /// The command line's replacements of the file's values (`--h`, `--eps`, `--t-end`,
    /// `--dt`, `--cfl`, `--scheme`, `--set`), as top-level keys.
    #[serde(flatten)]
    pub overrides: Overrides,
    /// The engine asked for.
    pub engine: String,
    /// `--no-skip`.
    pub no_skip: bool,
    /// `--no-hoist`.
    #[serde(default)]
    pub no_hoist: bool,
    /// `--no-fold`.
    #[serde(default)]
    pub no_fold: bool,
    /// `--threads`.
    pub threads: Option<usize>,
    /// The engine cost ratio the interrupted run chose its engine with.
    #[serde(default)]
    pub direct_over_fft: Option<f64>,
    /// The solver's state (the coefficients are read from the state file).
    pub solver: Checkpoint,
    /// The snapshot writer's schedule.
    pub snapshots: Option<serde_json::Value>,
    /// Distributed runs: the number of ranks (the state is then in one file per rank,
    /// `state_rankRRRR.bin`).
    #[serde(default)]
    pub ranks: Option<usize>,
    /// Distributed runs: their arrangement.
    #[serde(default)]
    pub decomposition: Option<Vec<usize>>,
    /// `--no-overlap`.
    #[serde(default)]
    pub no_overlap: bool,
}

fn engine_name(e: Engine) -> &'static str {
    match e {
        Engine::Direct => "direct",
        Engine::Fft => "fft",
        Engine::Auto => "auto",
    }
}

impl ResumeInfo {
    /// What a resumed run needs to repeat `run` from `checkpoint`.
    pub fn of(run: &Run, checkpoint: &Checkpoint, snapshots: Option<serde_json::Value>) -> ResumeInfo {
        let s = &run.settings;
        ResumeInfo {
            file: run.loaded.path.display().to_string(),
            text: run.loaded.text.clone(),
            overrides: Overrides {
                out: None,
                ..run.overrides.clone()
            },
            engine: engine_name(s.engine).into(),
            no_skip: !s.skip_empty,
            no_hoist: !s.hoist,
            no_fold: !s.fold,
            threads: s.threads,
            direct_over_fft: Some(s.calibration.direct_over_fft),
            solver: checkpoint.clone(),
            snapshots,
            ranks: None,
            decomposition: None,
            no_overlap: !s.overlap_exchange,
        }
    }

    /// The interrupted run's settings; `base` gives what a checkpoint does not fix (the
    /// memory limit, and the calibration of a checkpoint that did not record its ratio).
    pub fn settings(&self, base: Settings) -> Result<Settings, CheckpointError> {
        let engine = Engine::by_name(&self.engine).ok_or_else(|| CheckpointError::Engine(self.engine.clone()))?;
        let mut calibration = base.calibration;
        if let Some(r) = self.direct_over_fft {
            if r != calibration.direct_over_fft {
                calibration = crate::calibrate::Calibration {
                    direct_over_fft: r,
                    source: crate::calibrate::Source::Checkpoint,
                };
            }
        }
        Ok(Settings {
            threads: self.threads,
            engine,
            calibration,
            skip_empty: !self.no_skip,
            hoist: !self.no_hoist,
            fold: !self.no_fold,
            max_memory: base.max_memory,
            overlap_exchange: !self.no_overlap,
            // A resumed run continues from the checkpoint's state.
            initial: None,
            write_checkpoint: base.write_checkpoint,
            estimate: base.estimate,
        })
    }

    /// Read `DIR/checkpoint/checkpoint.json` and the state of this process (`rank` of a
    /// distributed run of `ranks` processes, or the single process's).
    pub fn read(dir: &Path, ranks: usize, rank: Option<usize>) -> Result<ResumeInfo, CheckpointError> {
        let cp = dir.join("checkpoint");
        let mut info: ResumeInfo = std::fs::read_to_string(cp.join("checkpoint.json"))
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
            .map_err(|reason| CheckpointError::Missing {
                dir: dir.to_path_buf(),
                reason,
            })?;
        let ranks_err = |what: String| CheckpointError::Ranks {
            dir: dir.to_path_buf(),
            what,
        };
        match (info.ranks, rank) {
            (Some(n), None) => {
                return Err(ranks_err(format!(
                    "the checkpoint was written by a distributed run on {n} ranks (decomposition {:?}); \
                     resume it with the same number: mpirun -np {n} kpde run --resume {}",
                    info.decomposition.clone().unwrap_or_default(),
                    dir.display()
                )))
            }
            (Some(n), Some(_)) if n != ranks => {
                return Err(ranks_err(format!(
                    "the checkpoint was written by {n} ranks (decomposition {:?}), this run has {ranks}; \
                     each rank's state is its own box of the grid, so resume with mpirun -np {n}",
                    info.decomposition.clone().unwrap_or_default()
                )))
            }
            (None, Some(_)) => {
                return Err(ranks_err(
                    "the checkpoint was written by a single-process run; resume it without mpirun".into(),
                ))
            }
            _ => {}
        }
        let name = state_file(rank);
        info.solver.state = match std::fs::read(cp.join(&name)) {
            Ok(b) if b.len() % 8 == 0 => b
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            Ok(_) => {
                return Err(CheckpointError::State {
                    dir: dir.to_path_buf(),
                    file: name,
                    reason: "truncated".into(),
                })
            }
            Err(e) => {
                return Err(CheckpointError::State {
                    dir: dir.to_path_buf(),
                    file: name,
                    reason: e.to_string(),
                })
            }
        };
        Ok(info)
    }

    /// Write this process's state (`rank` of a distributed run) into `DIR/checkpoint/`, and,
    /// unless `rank` is a non-zero rank, `checkpoint.json` after it.
    pub fn write(&self, dir: &Path, state: &[f64], rank: Option<usize>) -> Result<(), RunError> {
        let cp = dir.join("checkpoint");
        std::fs::create_dir_all(&cp).map_err(|source| RunError::Write {
            path: cp.clone(),
            source,
        })?;
        super::write(&cp.join(state_file(rank)), &super::state_bytes(state))?;
        if rank.unwrap_or(0) == 0 && self.ranks.is_none() {
            self.write_common(dir)?;
        }
        Ok(())
    }

    /// `DIR/checkpoint/checkpoint.json` (written last, when every state file exists).
    pub fn write_common(&self, dir: &Path) -> Result<(), RunError> {
        let text = serde_json::to_string_pretty(self).expect("serialises") + "\n";
        super::write(&dir.join("checkpoint").join("checkpoint.json"), text.as_bytes())
    }
}

/// The state file of a process.
fn state_file(rank: Option<usize>) -> String {
    match rank {
        Some(r) => format!("state_rank{r:04}.bin"),
        None => "state.bin".into(),
    }
}
