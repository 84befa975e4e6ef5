//! `kpde plot`: the pictures of a finished run drawn again from its snapshot CSVs,
//! `snapshots.pvd` (the times) and `errors.csv`.

use crate::grid::Grid;
use std::path::{Path, PathBuf};

/// A snapshot read back: its grid, \[ρ\] and (if present) the exact solution.
pub type Snapshot = (Grid, Vec<f64>, Option<Vec<f64>>);

/// Why the pictures could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum ReplotError {
    /// The directory is not a run's output.
    #[error("{dir}: {reason}")]
    NotARun {
        /// The directory.
        dir: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// A snapshot file is malformed.
    #[error("{path}: {reason}")]
    Snapshot {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A picture could not be written.
    #[error("{path}: {source}")]
    Picture {
        /// The picture.
        path: PathBuf,
        /// The cause.
        source: super::PlotError,
    },
}

/// A snapshot CSV read back: the grid it lives on and its columns.
pub fn read_snapshot(path: &Path) -> Result<Snapshot, ReplotError> {
    let bad = |reason: String| ReplotError::Snapshot {
        path: path.to_path_buf(),
        reason,
    };
    let mut reader = csv::Reader::from_path(path).map_err(|e| bad(e.to_string()))?;
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| bad(e.to_string()))?
        .iter()
        .map(String::from)
        .collect();
    let dim = header
        .iter()
        .position(|h| h == "rho_i")
        .ok_or_else(|| bad("no rho_i column".into()))?;
    let rec = dim + 1;
    let exact = header.iter().position(|h| h == "exact");
    let mut coords: Vec<Vec<f64>> = vec![Vec::new(); dim];
    let (mut r, mut e) = (Vec::new(), Vec::new());
    for (ln, row) in reader.records().enumerate() {
        let row = row.map_err(|err| bad(err.to_string()))?;
        let v: Vec<f64> = row
            .iter()
            .map(|x| x.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|err| bad(format!("line {}: {err}", ln + 2)))?;
        if v.len() <= rec {
            return Err(bad(format!(
                "line {}: {} fields, expected {}",
                ln + 2,
                v.len(),
                header.len()
            )));
        }
        for d in 0..dim {
            coords[d].push(v[d]);
        }
        r.push(v[rec]);
        if let Some(k) = exact {
            e.push(v[k]);
        }
    }
    let (mut lower, mut upper, mut h) = (Vec::new(), Vec::new(), f64::INFINITY);
    for c in &coords {
        let mut u = c.clone();
        u.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        u.dedup();
        let (Some(&lo), Some(&hi)) = (u.first(), u.last()) else {
            return Err(bad("no rows".into()));
        };
        lower.push(lo);
        upper.push(hi);
        if u.len() > 1 {
            h = h.min(u[1] - u[0]);
        }
    }
    let grid = Grid::new(&lower, &upper, h).map_err(|e| bad(e.to_string()))?;
    if grid.len() != r.len() {
        return Err(bad(format!(
            "{} rows do not form a grid of {} points",
            r.len(),
            grid.len()
        )));
    }
    Ok((grid, r, exact.map(|_| e)))
}

/// Draw every snapshot of the run in `dir` again (PNG), the error against time, and with
/// `gif` an animation of 2-D snapshots. Returns the files written and the pictures that
/// could not be drawn but are not essential (the error history), as warnings.
pub fn replot(dir: &Path, gif: bool) -> Result<(Vec<PathBuf>, Vec<String>), ReplotError> {
    let not_a_run = |reason: String| ReplotError::NotARun {
        dir: dir.to_path_buf(),
        reason,
    };
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| not_a_run(format!("{e}; expected the output directory of a run")))?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with("snapshot_") && n.ends_with(".csv"))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(not_a_run(
            "no snapshot_NNNN.csv files (1-D and 2-D runs write them)".into(),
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
    let picture = |path: &Path, r: Result<(), super::PlotError>| {
        r.map_err(|source| ReplotError::Picture {
            path: path.to_path_buf(),
            source,
        })
    };
    let (mut written, mut warnings, mut frames, mut grid2) = (Vec::new(), Vec::new(), Vec::new(), None);
    for (k, name) in names.iter().enumerate() {
        let path = dir.join(name);
        let (grid, rec, exact) = read_snapshot(&path)?;
        let t = times.get(k).copied();
        let label = match t {
            Some(t) => format!("{title}, t = {t:.4}"),
            None => format!("{title}, {name}"),
        };
        let png = path.with_extension("png");
        let r = match grid.dim() {
            1 => super::curve_png(&png, &grid, &rec, exact.as_deref(), &label),
            _ => super::field_png(&png, &grid, &rec, &label),
        };
        picture(&png, r)?;
        written.push(png);
        if grid.dim() == 2 {
            frames.push((t.unwrap_or(k as f64), rec));
            grid2 = Some(grid);
        }
    }
    if let Ok(mut reader) = csv::Reader::from_path(dir.join("errors.csv")) {
        let hist: Vec<(f64, f64)> = reader
            .records()
            .filter_map(|r| {
                let r = r.ok()?;
                Some((r.get(0)?.parse().ok()?, r.get(1)?.parse().ok()?))
            })
            .collect();
        if hist.len() > 1 {
            let path = dir.join("error.png");
            match super::error_history_png(&path, &hist, &title) {
                Ok(()) => written.push(path),
                Err(e) => warnings.push(format!("error.png: {e}")),
            }
        }
    }
    if gif {
        let Some(g) = grid2 else {
            return Err(not_a_run("--gif: the snapshots are not 2-D".into()));
        };
        let path = dir.join("snapshots.gif");
        picture(&path, super::field_gif(&path, &g, &frames, &title))?;
        written.push(path);
    }
    Ok((written, warnings))
}
