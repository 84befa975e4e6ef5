//! Per-machine calibration of the engine cost model ([`Engine::resolve`](crate::rhs::Engine::resolve),
//! [`crate::stencil::cost`]).
//!
//! The automatic engine choice compares multiply-add counts: the direct sum's (n + 1) per
//! (k, −k) pair and point against the FFT's ~2.5·L·log₂L per transform. One number turns
//! the two counts into comparable costs: the cost of a direct multiply-add relative to an
//! FFT operation. It depends on the machine (vector width, caches), so `kpde calibrate`
//! measures it — both engines on one 1-D grid at two stencil widths — and stores it in
//! `calibration.json` in kpde's cache directory (`$KPDE_CACHE_DIR`, else
//! `$XDG_CACHE_HOME/kpde`, else `~/.cache/kpde`). The front ends read it ([`load_from`]
//! with [`cache_file`]) and hand the ratio to the library as a value
//! ([`SolveOptions::direct_over_fft`](crate::solve::SolveOptions::direct_over_fft)); the
//! summary records it and where it came from. Without the file the built-in [`BUILT_IN`]
//! (measured on the development machine) is used, so runs stay reproducible until somebody
//! calibrates. Nothing here is read behind a caller's back.

use crate::grid::Grid;
use crate::kernel::Kernel;
use crate::stencil::cost::{direct_units, fft_grid_units};
use crate::stencil::{ConvolutionEngine, DirectEngine, FftEngine, Needs, Stencil};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use crate::stencil::cost::BUILT_IN;

/// The calibration file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// Neither KPDE_CACHE_DIR, XDG_CACHE_HOME nor HOME names a directory.
    #[error("no cache directory: set KPDE_CACHE_DIR or HOME")]
    NoCacheDirectory,
    /// Creating the directory or writing the file failed.
    #[error("could not write {path}: {source}")]
    Write {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Ratios outside this range are refused as implausible (a broken or hand-edited file).
const PLAUSIBLE: (f64, f64) = (1e-3, 1e3);

/// Where the ratio in use comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// [`BUILT_IN`]: no calibration file.
    BuiltIn,
    /// Read from this file.
    File(PathBuf),
    /// A file exists but was not usable (path, reason); [`BUILT_IN`] is used.
    Ignored(PathBuf, String),
    /// The ratio recorded in the checkpoint of the run being continued.
    Checkpoint,
}

/// The cost ratio in use and where it comes from.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// Cost of a direct multiply-add over the cost of an FFT operation.
    pub direct_over_fft: f64,
    /// Its origin.
    pub source: Source,
}

/// The calibration file's path: `calibration.json` in `$KPDE_CACHE_DIR`, else in `kpde/`
/// of the platform's cache directory (`dirs::cache_dir`: `$XDG_CACHE_HOME` or `~/.cache`
/// on Linux), if one can be named.
pub fn cache_file() -> Option<PathBuf> {
    let dir = match std::env::var_os("KPDE_CACHE_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => dirs::cache_dir()?.join("kpde"),
    };
    Some(dir.join("calibration.json"))
}

impl Calibration {
    /// The built-in ratio, no file.
    pub fn built_in() -> Calibration {
        Calibration {
            direct_over_fft: BUILT_IN,
            source: Source::BuiltIn,
        }
    }

    /// Where the ratio comes from, for the summary: "built-in" or the file's path.
    pub fn source_label(&self) -> String {
        match &self.source {
            Source::File(p) => p.display().to_string(),
            Source::Checkpoint => "checkpoint".into(),
            _ => "built-in".into(),
        }
    }
}

/// Read the calibration file (the front ends call this with [`cache_file`]): the built-in
/// ratio if there is none, or if it is unusable (then [`Source::Ignored`] says why).
pub fn load_from(path: Option<PathBuf>) -> Calibration {
    let built_in = |source| Calibration {
        direct_over_fft: BUILT_IN,
        source,
    };
    let Some(path) = path else {
        return built_in(Source::BuiltIn);
    };
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return built_in(Source::BuiltIn),
        Err(e) => return built_in(Source::Ignored(path, e.to_string())),
    };
    let ratio = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("direct_over_fft").and_then(|r| r.as_f64()));
    match ratio {
        Some(r) if r.is_finite() && r >= PLAUSIBLE.0 && r <= PLAUSIBLE.1 => Calibration {
            direct_over_fft: r,
            source: Source::File(path),
        },
        Some(r) => built_in(Source::Ignored(
            path,
            format!("direct_over_fft = {r} is outside [{}, {}]", PLAUSIBLE.0, PLAUSIBLE.1),
        )),
        None => built_in(Source::Ignored(
            path,
            "expected a JSON object with a number direct_over_fft".into(),
        )),
    }
}

/// One measurement: the times of both engines and the ratio they imply.
#[derive(Clone, Debug)]
pub struct Measurement {
    /// Stencil half-width.
    pub m: usize,
    /// Grid points.
    pub points: usize,
    /// Seconds per evaluation (fastest of 9), direct engine.
    pub direct_seconds: f64,
    /// Seconds per evaluation (fastest of 9), FFT engine.
    pub fft_seconds: f64,
    /// Model units of the direct engine ([`direct_units`]) for this grid and stencil.
    pub direct_units: f64,
    /// Model units of the FFT engine ([`fft_grid_units`]).
    pub fft_units: f64,
    /// (direct seconds per unit) / (FFT seconds per unit).
    pub ratio: f64,
}

impl std::fmt::Display for Measurement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "m = {:<4} {} points: direct {:.3} ms, fft {:.3} ms per evaluation -> ratio {:.3}",
            self.m,
            self.points,
            1e3 * self.direct_seconds,
            1e3 * self.fft_seconds,
            self.ratio
        )
    }
}

/// The line `kpde calibrate` prints after the measurements: the ratio measured, the one in
/// use before and the built-in one.
pub fn ratio_line(ratio: f64, before: &Calibration) -> String {
    format!(
        "direct/FFT cost ratio {ratio:.3} (in use before: {:.3}, built in: {BUILT_IN:.3}; fastest of 9 calls each, \
         so run it on an otherwise idle machine)",
        before.direct_over_fft
    )
}

/// The fastest of `reps` timed calls, after one warm-up call: on a shared machine a parallel
/// phase waits for its slowest thread, and a thread descheduled for a time slice makes a
/// call many times slower, so the minimum is the machine's figure, the median is not.
fn min_seconds(reps: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up (plans, caches)
    (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// Time both engines on a 1-D grid of 2¹⁵ + 1 points (the series-A kernel, values and
/// gradient) at stencil half-widths 32 and 256, and return the measurements and their
/// geometric-mean ratio. Well under a second; best run on an otherwise idle machine.
pub fn measure() -> (Vec<Measurement>, f64) {
    let out = measure_grid(2f64.powi(-15), &[32, 256], 9);
    let mean = (out.iter().map(|m| m.ratio.ln()).sum::<f64>() / out.len() as f64).exp();
    (out, mean)
}

/// Time both engines on the 1-D grid of spacing `h` over [−1/2, 1/2], on a state that is
/// non-zero everywhere (so the direct engine's empty-window skip finds nothing), values and
/// gradient with the series-A kernel, at each stencil half-width of `ms`: the fastest of
/// `reps` calls each. [`measure`] uses it at one size; `examples/engine_crossover` over
/// several.
pub fn measure_grid(h: f64, ms: &[usize], reps: usize) -> Vec<Measurement> {
    let grid = Grid::new(&[-0.5], &[0.5], h).expect("a valid grid");
    let n = grid.len();
    let kernel = Kernel::wendland(1, 2, 4).expect("a valid kernel");
    let rho: Vec<f64> = (0..n)
        .map(|i| {
            let x = grid.coord(0, i);
            (1.0 - 4.0 * x * x).max(0.0).powi(3) + 0.1 * (7.0 * x).sin()
        })
        .collect();
    let needs = Needs::all(1);
    let (mut v, mut g) = (vec![0.0; n], vec![0.0; n]);
    ms.iter()
        .map(|&m| {
            let st = Stencil::new(&kernel, h, (m as f64 + 0.5) * h);
            let mut d = DirectEngine::new(&grid, &st);
            let mut f = FftEngine::new(&grid, &st);
            let td = min_seconds(reps, || d.apply(&rho, &needs, &mut v, &mut g));
            let tf = min_seconds(reps, || f.apply(&rho, &needs, &mut v, &mut g));
            let fu = fft_grid_units(&[n], |_| false, st.half_width(), needs.count());
            let du = direct_units(n, st.pairs(), 1);
            Measurement {
                m,
                points: n,
                direct_seconds: td,
                fft_seconds: tf,
                direct_units: du,
                fft_units: fu,
                ratio: (td / du) / (tf / fu),
            }
        })
        .collect()
}

/// Write the ratio to the calibration file `path` (atomically).
pub fn save(path: &Path, ratio: f64, measurements: &[Measurement]) -> Result<(), CalibrationError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|source| CalibrationError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    let body = serde_json::json!({
        "direct_over_fft": ratio,
        "kpde_version": env!("CARGO_PKG_VERSION"),
        "threads": rayon::current_num_threads(),
        "measurements": measurements.iter().map(|m| serde_json::json!({
            "m": m.m, "points": m.points, "direct_seconds": m.direct_seconds,
            "fft_seconds": m.fft_seconds, "ratio": m.ratio,
        })).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&body).expect("JSON serialises") + "\n";
    crate::files::write_atomic(path, text.as_bytes()).map_err(|source| CalibrationError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn files_are_read_checked_and_refused_with_a_reason() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("calibration.json");
        assert_eq!(load_from(Some(p.clone())).source, Source::BuiltIn, "no file");
        std::fs::write(&p, r#"{"direct_over_fft": 0.125, "kpde_version": "x"}"#).unwrap();
        let c = load_from(Some(p.clone()));
        assert_eq!((c.direct_over_fft, c.source), (0.125, Source::File(p.clone())));
        for (text, why) in [
            (r#"{"direct_over_fft": 1e9}"#, "outside"),
            (r#"{"direct_over_fft": -1}"#, "outside"),
            (r#"{"ratio": 0.5}"#, "expected a JSON object"),
            ("not json", "expected a JSON object"),
        ] {
            std::fs::write(&p, text).unwrap();
            let c = load_from(Some(p.clone()));
            assert_eq!(c.direct_over_fft, BUILT_IN, "{text}");
            match c.source {
                Source::Ignored(q, reason) => assert!(q == p && reason.contains(why), "{text}: {reason}"),
                s => panic!("{text}: {s:?}"),
            }
        }
    }

    #[test]
    fn the_ratio_moves_the_choice_between_the_engines() {
        // 1-D, 32769 points, m = 64: direct with the built-in ratio (the measured faster
        // engine there, BENCHMARKS.md); a machine whose multiply-adds cost 100 FFT operations
        // would use the FFT, one where they cost 1/1000 the direct sum even at m = 1024.
        use crate::rhs::Engine;
        let grid = Grid::new(&[-1.0], &[1.0], 2f64.powi(-14)).unwrap();
        let kernel = Kernel::wendland(1, 2, 4).unwrap();
        let needs = Needs::all(1);
        let h = grid.h();
        let at =
            |m: f64, ratio: f64| Engine::Auto.resolve(&grid, &Stencil::new(&kernel, h, (m + 0.5) * h), &needs, ratio);
        assert_eq!(at(64.0, BUILT_IN), Engine::Direct);
        assert_eq!(at(1024.0, BUILT_IN), Engine::Fft);
        assert_eq!(at(64.0, 100.0), Engine::Fft);
        assert_eq!(at(1024.0, 1e-3), Engine::Direct);
        // Explicit choices are never changed.
        assert_eq!(
            Engine::Direct.resolve(&grid, &Stencil::new(&kernel, h, 1024.5 * h), &needs, 100.0),
            Engine::Direct
        );
    }
}
