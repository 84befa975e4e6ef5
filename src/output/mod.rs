//! Results on disk and on stdout: the JSON summary of a run, atomic file writes, pictures.

mod plot;
pub mod replot;
pub mod snapshots;

pub use plot::{curve_png, error_history_png, field_gif, field_png, font_available, PlotError};

use crate::grid::Grid;
use crate::solve::SolveError;
use serde_json::{json, Value};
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
pub fn grid_csv(grid: &Grid, columns: &[(&str, &[f64])]) -> String {
    let dim = grid.dim();
    let mut w = csv::Writer::from_writer(Vec::new());
    let names = (0..dim).map(|d| crate::expr::names::coord_name(d, dim));
    w.write_record(names.chain(columns.iter().map(|c| c.0.to_string())))
        .expect("writing to memory");
    let field = |v: f64| if v.is_finite() { format!("{v:e}") } else { String::new() };
    let mut x = vec![0.0; dim];
    for i in 0..grid.len() {
        grid.point(i, &mut x);
        let row = x.iter().map(|&c| field(c)).chain(columns.iter().map(|c| field(c.1[i])));
        w.write_record(row).expect("writing to memory");
    }
    String::from_utf8(w.into_inner().expect("writing to memory")).expect("numbers are ASCII")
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

/// The work-precision diagram of `kpde bench` as a PNG, written atomically.
pub fn work_precision_png(path: &Path, points: &[(f64, f64, String)], title: &str) -> Result<(), PlotError> {
    let tmp = path.with_extension(format!("tmp-{}.png", std::process::id()));
    plot::work_precision_png(&tmp, points, title)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        PlotError(e.to_string())
    })
}

/// The kernel picture of `kpde kernels --plot` (η and η'), written atomically.
pub fn kernel_png(path: &Path, kernel: &crate::kernel::Kernel) -> Result<(), PlotError> {
    plot::kernel_png(path, kernel)
}
