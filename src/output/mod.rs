//! Results on disk and on stdout: the JSON summary of a run, atomic file writes, pictures.

mod plot;
pub mod snapshots;

pub use plot::{curve_png, error_history_png, field_gif, field_png, font_available};

use crate::grid::Grid;
use crate::problem::load::{Loaded, StepChoice};
use crate::solve::{Solution, SolveError};
use serde_json::{json, Value};
use std::io::Write;
use std::path::Path;

/// Write `bytes` to `path` atomically: into a temporary file in the same directory, flushed
/// to disk, then renamed over `path`. A failed write leaves any previous file intact.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Check that `dir` exists or can be created and that files can be written in it (before a
/// solve, so that a long run does not end in an unwritable directory).
pub fn check_writable(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let probe = dir.join(format!(".kpde-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"")?;
    std::fs::remove_file(&probe)
}

/// A finite number, or null (JSON has no NaN).
fn num(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// The summary of a run as one JSON object: the fields scripts rely on (`points`, `steps`,
/// `dt`, `wall_seconds`, `t_end`, and with an exact solution `linf_error`,
/// `linf_coef_error`, `linf_error_final`, `l2_error_final`) plus the resolved settings.
pub fn summary(loaded: &Loaded, sol: &Solution) -> Value {
    let mut v = json!({
        "status": "ok",
        "kpde_version": env!("CARGO_PKG_VERSION"),
        "file": loaded.path.display().to_string(),
        "title": loaded.problem.title,
        "dim": loaded.problem.dim,
        "points": sol.points,
        "shape": sol.shape,
        "h": loaded.h,
        "eps": loaded.eps,
        "half_width": sol.half_width,
        "taps": sol.taps,
        "kernel": {
            "base": loaded.kernel_settings.base,
            "k": loaded.kernel_settings.k,
            "order": loaded.kernel_settings.order,
            "scales": loaded.kernel_settings.scales,
        },
        "scheme": loaded.scheme_name,
        "steps": sol.steps,
        "dt": sol.dt,
        "rhs_evaluations": sol.rhs_evaluations,
        "t_end": sol.t_end,
        "wall_seconds": sol.wall_seconds,
        "threads": sol.threads,
        "engine": sol.engine,
    });
    let o = v.as_object_mut().expect("an object");
    match loaded.step {
        StepChoice::Dt(dt) => {
            o.insert("dt_requested".into(), json!(dt));
        }
        StepChoice::Cfl(c) => {
            o.insert("cfl".into(), json!(c));
        }
        StepChoice::Adaptive { cfl, rtol, atol } => {
            o.insert("cfl".into(), json!(cfl));
            o.insert("rtol".into(), json!(rtol));
            o.insert("atol".into(), json!(atol));
        }
    }
    o.insert("dt_min".into(), num(sol.dt_min));
    o.insert("rejected_steps".into(), json!(sol.rejected_steps));
    if let Some(s) = &sol.stable {
        o.insert("stable_dt".into(), num(s.dt));
        if s.non_finite > 0 {
            o.insert("stable_dt_lipschitz_points".into(), json!(s.non_finite));
        }
    }
    if let Some(m) = sol.stable_dt_min {
        o.insert("stable_dt_min".into(), num(m));
    }
    if let Some(e) = &sol.errors {
        o.insert("linf_error".into(), num(e.linf_error));
        o.insert("linf_error_t".into(), num(e.linf_error_t));
        o.insert("linf_error_x".into(), json!(e.linf_error_x));
        o.insert("linf_coef_error".into(), num(e.linf_coef_error));
        o.insert("linf_error_final".into(), num(e.linf_error_final));
        o.insert("l2_error_final".into(), num(e.l2_error_final));
        o.insert("linf_coef_error_final".into(), num(e.linf_coef_error_final));
        o.insert("l2_coef_error_final".into(), num(e.l2_coef_error_final));
    }
    v
}

/// Values as CSV text: one row per grid point, the coordinates then ρ_i (finite numbers only;
/// a non-finite value is written as an empty field).
pub fn state_csv(grid: &Grid, state: &[f64]) -> String {
    let dim = grid.dim();
    let mut out = String::new();
    for d in 0..dim {
        out.push_str(&crate::expr::names::coord_name(d, dim));
        out.push(',');
    }
    out.push_str("rho\n");
    let mut x = vec![0.0; dim];
    for (i, v) in state.iter().enumerate() {
        grid.point(i, &mut x);
        for c in &x {
            out.push_str(&format!("{c:e},"));
        }
        if v.is_finite() {
            out.push_str(&format!("{v:e}"));
        }
        out.push('\n');
    }
    out
}

/// After a failed solve: `summary.json` with the status and the message, and, when the
/// failure kept the last finite state, `last_finite.csv`. Returns the files written.
pub fn write_failure(loaded: &Loaded, dir: &Path, error: &SolveError) -> std::io::Result<Vec<std::path::PathBuf>> {
    let mut files = Vec::new();
    let mut v = json!({
        "status": "failed",
        "message": error.to_string(),
        "kpde_version": env!("CARGO_PKG_VERSION"),
        "file": loaded.path.display().to_string(),
        "title": loaded.problem.title,
        "h": loaded.h,
        "eps": loaded.eps,
        "scheme": loaded.scheme_name,
    });
    if let Some(last) = error.last_state() {
        v.as_object_mut()
            .expect("an object")
            .insert("last_finite_t".into(), num(last.t));
        if let Ok(grid) = Grid::new(&loaded.problem.lower, &loaded.problem.upper, loaded.h) {
            let path = dir.join("last_finite.csv");
            write_atomic(&path, state_csv(&grid, &last.state).as_bytes())?;
            files.push(path);
        }
    }
    let path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&v).expect("a JSON value serialises") + "\n";
    write_atomic(&path, text.as_bytes())?;
    files.push(path);
    Ok(files)
}

/// The sweep heat map as a PNG, written atomically.
pub fn heatmap_png(path: &Path, results: &[crate::sweep::EntryResult], title: &str) -> Result<(), String> {
    let tmp = path.with_extension(format!("tmp-{}.png", std::process::id()));
    plot::heatmap_png(&tmp, results, title)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        e.to_string()
    })
}

/// The work-precision diagram of `kpde bench` as a PNG, written atomically.
pub fn work_precision_png(path: &Path, points: &[(f64, f64, String)], title: &str) -> Result<(), String> {
    let tmp = path.with_extension(format!("tmp-{}.png", std::process::id()));
    plot::work_precision_png(&tmp, points, title)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        e.to_string()
    })
}

/// 64-bit FNV-1a hash (stable across versions and platforms), for provenance.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    })
}

/// The kernel picture of `kpde kernels --plot` (η and η'), written atomically.
pub fn kernel_png(path: &Path, kernel: &crate::kernel::Kernel) -> Result<(), String> {
    plot::kernel_png(path, kernel)
}
