//! Results on disk and on stdout: the JSON summary of a run, atomic file writes, pictures.

mod plot;
pub mod replot;
pub mod snapshots;

pub use plot::{curve_png, error_history_png, field_gif, field_png, font_available, PlotError};

use crate::grid::Grid;
use crate::solve::SolveError;
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::Path;

pub use crate::files::{check_writable, write_atomic};

/// A finite number, or null (JSON has no NaN).
fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// CSV text of values on a grid: a row per point, its coordinates and then one field per
/// column (`(name, values)`, one value per point); a non-finite value is an empty field.
///
/// Written directly rather than through the csv crate (which `replot` reads these files
/// with): every field is a number, which never needs quoting, and the crate's per-field
/// quoting pass cost 23 % more instructions here (callgrind, a 385² snapshot), 5 % of a
/// short run of transport_rotation_2d.
pub fn grid_csv(grid: &Grid, columns: &[(&str, &[f64])]) -> String {
    use rayon::prelude::*;
    let dim = grid.dim();
    let names: Vec<String> = (0..dim)
        .map(|d| crate::expr::names::coord_name(d, dim))
        .chain(columns.iter().map(|c| c.0.to_string()))
        .collect();
    // Rows are formatted in parallel, a run of them per task, and joined in order (the
    // formatting is most of the cost; the text is the same as row by row).
    const ROWS: usize = 4096;
    let parts: Vec<String> = (0..grid.len().div_ceil(ROWS))
        .into_par_iter()
        .map(|c| {
            let mut out = String::new();
            let mut x = vec![0.0; dim];
            for i in c * ROWS..grid.len().min((c + 1) * ROWS) {
                grid.point(i, &mut x);
                let values = x.iter().copied().chain(columns.iter().map(|c| c.1[i]));
                for (k, v) in values.enumerate() {
                    if k > 0 {
                        out.push(',');
                    }
                    if v.is_finite() {
                        let _ = write!(out, "{v:e}");
                    }
                }
                out.push('\n');
            }
            out
        })
        .collect();
    let mut out = names.join(",") + "\n";
    out.reserve(parts.iter().map(String::len).sum());
    for p in &parts {
        out.push_str(p);
    }
    out
}

/// The coefficients as CSV text: the coordinates then ρ_i ([`grid_csv`]).
pub fn state_csv(grid: &Grid, state: &[f64]) -> String {
    grid_csv(grid, &[("rho", state)])
}

/// After a failed solve: `summary.json` (`head`, an object, with the message added) and,
/// when the failure kept the last finite state, `last_finite.csv` on `grid`. Returns the
/// files written.
pub fn write_failure(
    dir: &Path,
    mut head: Value,
    grid: Option<&Grid>,
    error: &SolveError,
) -> std::io::Result<Vec<std::path::PathBuf>> {
    let mut files = Vec::new();
    let o = head.as_object_mut().expect("an object");
    o.insert("message".into(), json!(error.to_string()));
    if let Some(last) = error.last_state() {
        o.insert("last_finite_t".into(), num(last.t));
        if let Some(grid) = grid.filter(|g| g.len() == last.state.len()) {
            let path = dir.join("last_finite.csv");
            write_atomic(&path, state_csv(grid, &last.state).as_bytes())?;
            files.push(path);
        }
    }
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&head).expect("a JSON value serialises") + "\n";
    write_atomic(&path, text.as_bytes())?;
    files.push(path);
    Ok(files)
}

/// The sweep heat map as a PNG, written atomically.
pub fn heatmap_png(path: &Path, results: &[(f64, f64, Option<f64>)], title: &str) -> Result<(), PlotError> {
    let tmp = path.with_extension(format!("tmp-{}.png", std::process::id()));
    plot::heatmap_png(&tmp, results, title)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        PlotError(e.to_string())
    })
}

/// The work-precision diagram of `kpde bench` as a PNG, written atomically; `marked` (the
/// point `--tol` chose) is drawn as a red triangle.
pub fn work_precision_png(
    path: &Path,
    points: &[(f64, f64, String)],
    marked: Option<&(f64, f64, String)>,
    title: &str,
) -> Result<(), PlotError> {
    let tmp = path.with_extension(format!("tmp-{}.png", std::process::id()));
    plot::work_precision_png(&tmp, points, marked, title)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        PlotError(e.to_string())
    })
}

/// The kernel picture of `kpde kernels --plot` (η and η'), written atomically.
pub fn kernel_png(path: &Path, kernel: &crate::kernel::Kernel) -> Result<(), PlotError> {
    plot::kernel_png(path, kernel)
}
