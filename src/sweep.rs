//! Convergence studies over (h, ε): the paper's Tables 3 and 4 and the least-squares fit of
//! its error model (§6)
//!
//! ```text
//! e(h, ε) ≈ C₁ ε^a + C₂ h^b / ε^c        (paper: 68.7 ε^3.2 + 1.8 h^3.8 / ε^4.4, series A)
//! ```
//!
//! The fit is made in log space without weights: it minimises Σ_i (ln e_i − ln model_i)²,
//! so every entry counts by its relative error whatever its size (the table spans seven
//! decades; a fit of the raw errors would see only the largest). Levenberg–Marquardt on the
//! parameters (ln C₁, a, ln C₂, b, c) from a grid of starting points; the best is kept.

use crate::problem::load::{load_str, Overrides};
use crate::solve::{solve, SolveOptions, TimeStep};

/// The Tables 3 and 4 of the method paper (the errata's reading of them): series, ν_h, ν_ε
/// and the printed error, for h = 2^ν_h, ε = 2^ν_ε.
pub const PAPER_TABLES: &str = include_str!("../data/paper-tables.csv");

/// One entry of a paper table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperEntry {
    /// 'A' or 'B'.
    pub series: char,
    /// h = 2^nu_h.
    pub nu_h: i32,
    /// ε = 2^nu_eps.
    pub nu_eps: i32,
    /// The printed error.
    pub error: f64,
}

/// Every entry of the paper's tables.
pub fn paper_entries() -> Vec<PaperEntry> {
    PAPER_TABLES
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            PaperEntry {
                series: f[0].chars().next().expect("a series letter"),
                nu_h: f[1].parse().expect("an integer"),
                nu_eps: f[2].parse().expect("an integer"),
                error: f[3].parse().expect("a number"),
            }
        })
        .collect()
}

/// The paper's value for (series, ν_h, ν_ε), if it printed one.
pub fn paper_value(series: char, nu_h: i32, nu_eps: i32) -> Option<f64> {
    paper_entries()
        .into_iter()
        .find(|e| e.series == series && e.nu_h == nu_h && e.nu_eps == nu_eps)
        .map(|e| e.error)
}

pub use crate::accuracy::fit::{fit_error_model, ErrorFit};

/// The outcome of one (h, ε) entry of a sweep.
#[derive(Clone, Debug)]
pub struct EntryResult {
    /// h.
    pub h: f64,
    /// ε.
    pub eps: f64,
    /// The paper's error (max over steps of |ρ − \[ρ\]|), or the failure.
    pub outcome: Result<EntryValues, EntryError>,
}

/// Why an entry has no figures.
#[derive(Clone, Debug, thiserror::Error)]
pub enum EntryError {
    /// The file with this entry's h and ε did not load.
    #[error(transparent)]
    Load(#[from] crate::problem::load::LoadError),
    /// The solve failed.
    #[error(transparent)]
    Solve(#[from] crate::solve::SolveError),
    /// The file gives no exact solution.
    #[error("the problem file gives no exact solution")]
    NoExact,
    /// The paper printed no value for this entry.
    #[error("not in the paper's table")]
    NotInPaper,
}

/// A list of values that cannot be parsed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RangeError {
    /// A value is not a constant expression.
    #[error("{0}")]
    Value(String),
    /// An end of a range A:B is not a power of two.
    #[error("'{text}' = {value} is not a power of two; a range A:B runs over the powers of two from A to B")]
    NotPowerOfTwo {
        /// The end as written.
        text: String,
        /// Its value.
        value: f64,
    },
}

/// Figures of a successful entry.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct EntryValues {
    /// linf_error.
    pub linf_error: f64,
    /// linf_coef_error.
    pub linf_coef_error: f64,
    /// linf_error_final.
    pub linf_error_final: f64,
    /// Grid points.
    pub points: usize,
    /// Steps.
    pub steps: u64,
    /// Time step.
    pub dt: f64,
    /// Wall time of the solve.
    pub wall_seconds: f64,
    /// The validity guards that fired (the entry's figures are then suspect).
    pub warnings: Vec<crate::guards::GuardKind>,
    /// Read back from the output directory of an earlier run of the same sweep, not solved
    /// now (its wall time is the earlier solve's).
    #[serde(skip)]
    pub kept: bool,
}

/// A finished entry as kept in a sweep's output directory (`entries/`), with what it was
/// computed from: it is reused only if the problem text, the `--set` values and the step
/// rule are the same.
#[derive(serde::Serialize, serde::Deserialize)]
struct KeptEntry {
    problem: String,
    set: Vec<String>,
    dt_over_eps: Option<f64>,
    h: f64,
    eps: f64,
    values: EntryValues,
}

/// Where a sweep keeps its finished entries, so that running it again skips them.
#[derive(Clone, Debug)]
pub struct Keep {
    /// The directory (the sweep's output directory); entries go to `entries/` inside it.
    pub dir: std::path::PathBuf,
}

impl Keep {
    fn path(&self, h: f64, eps: f64) -> std::path::PathBuf {
        let name = match (power_of_two(h), power_of_two(eps)) {
            (Some(a), Some(b)) => format!("h=2^{a},eps=2^{b}.json"),
            _ => format!("h={h:e},eps={eps:e}.json"),
        };
        self.dir.join("entries").join(name)
    }

    /// The kept figures of (h, ε), if an earlier run computed them from the same input.
    fn load(&self, text: &str, base: &Overrides, dt_over_eps: Option<f64>, h: f64, eps: f64) -> Option<EntryValues> {
        let bytes = std::fs::read(self.path(h, eps)).ok()?;
        let k: KeptEntry = serde_json::from_slice(&bytes).ok()?;
        let same = k.problem == text && k.set == base.set && k.dt_over_eps == dt_over_eps && k.h == h && k.eps == eps;
        same.then_some(EntryValues { kept: true, ..k.values })
    }

    /// Keep a finished entry (written atomically; a failure to write only loses the reuse).
    fn store(&self, text: &str, base: &Overrides, dt_over_eps: Option<f64>, h: f64, eps: f64, v: &EntryValues) {
        let k = KeptEntry {
            problem: text.to_string(),
            set: base.set.clone(),
            dt_over_eps,
            h,
            eps,
            values: v.clone(),
        };
        let path = self.path(h, eps);
        if let Some(parent) = path.parent() {
            let _ = std::fs::create_dir_all(parent);
        }
        let json = serde_json::to_vec_pretty(&k).expect("serialises");
        let _ = crate::files::write_atomic(&path, &json);
    }
}

/// How the entries of a sweep are solved.
#[derive(Clone, Copy, Debug)]
pub struct EntrySettings {
    /// Fixed dt = c·ε (the paper's 0.05); None: the file's time step.
    pub dt_over_eps: Option<f64>,
    /// Workers for entries run side by side.
    pub jobs: usize,
    /// The engine cost ratio for the automatic engine choice.
    pub direct_over_fft: f64,
}

/// Run every (h, ε) of `pairs` for the problem file `text`. Entries whose estimated work is
/// small run side by side, one thread each, on `settings.jobs` workers; large ones one after
/// the other with every thread. `done` is called as each entry finishes.
pub fn run_entries(
    text: &str,
    file: &str,
    base: &Overrides,
    pairs: &[(f64, f64)],
    settings: EntrySettings,
    keep: Option<&Keep>,
    done: &(dyn Fn(&EntryResult) + Sync),
) -> Vec<EntryResult> {
    let EntrySettings {
        dt_over_eps,
        jobs,
        direct_over_fft,
    } = settings;
    // Entries an earlier run of this sweep finished are read back, not solved again.
    let mut results: Vec<Option<EntryResult>> = vec![None; pairs.len()];
    if let Some(k) = keep {
        for (r, &(h, eps)) in results.iter_mut().zip(pairs) {
            if let Some(v) = k.load(text, base, dt_over_eps, h, eps) {
                let e = EntryResult { h, eps, outcome: Ok(v) };
                done(&e);
                *r = Some(e);
            }
        }
    }
    let one = |&(h, eps): &(f64, f64), threads: Option<usize>| -> EntryResult {
        let ov = Overrides {
            h: Some(format!("{h:e}")),
            eps: Some(format!("{eps:e}")),
            ..base.clone()
        };
        let outcome = (|| {
            let l = load_str(text, file, &ov)?;
            let scheme = l.discretisation();
            let options = SolveOptions {
                tableau: l.tableau.clone(),
                time_step: match dt_over_eps {
                    Some(c) => TimeStep::EpsFraction(c),
                    None => l.step,
                },
                threads,
                max_growth: l.max_growth,
                engine: crate::rhs::Engine::Auto,
                direct_over_fft,
                guards: l.guards,
                ..SolveOptions::default()
            };
            let sol = solve(&l.problem, &scheme, &options)?;
            let warnings = sol.warnings.iter().map(|w| w.kind).collect();
            let e = sol.errors.ok_or(EntryError::NoExact)?;
            Ok(EntryValues {
                linf_error: e.linf_error,
                linf_coef_error: e.linf_coef_error,
                linf_error_final: e.linf_error_final,
                points: sol.points,
                steps: sol.steps,
                dt: sol.dt,
                wall_seconds: sol.wall_seconds,
                warnings,
                kept: false,
            })
        })();
        if let (Some(k), Ok(v)) = (keep, &outcome) {
            k.store(text, base, dt_over_eps, h, eps, v);
        }
        let r = EntryResult { h, eps, outcome };
        done(&r);
        r
    };
    // Work ≈ points × taps × steps ∝ h⁻ⁿ (ε/h)ⁿ ε⁻¹ (the box is the same for every entry).
    let dim = load_str(text, file, base).map(|l| l.problem.dim as i32).unwrap_or(1);
    let work = |&(h, eps): &(f64, f64)| (eps / h).powi(dim) / (h.powi(dim) * eps);
    // In 1-D a single solve uses two threads poorly (~1.3×), so every entry runs on one
    // thread, side by side, the largest first (work stealing balances the tail). In more
    // dimensions only the small entries do; the large ones get every thread in turn.
    let small_limit = if dim == 1 { f64::INFINITY } else { 2e9 };
    let mut order: Vec<usize> = (0..pairs.len()).filter(|&i| results[i].is_none()).collect();
    order.sort_by(|&a, &b| work(&pairs[b]).partial_cmp(&work(&pairs[a])).expect("finite work"));
    let (small, large): (Vec<usize>, Vec<usize>) = order.into_iter().partition(|&i| work(&pairs[i]) < small_limit);
    if jobs > 1 && small.len() > 1 {
        let out = crate::solve::side_by_side(jobs, small.len(), |k| one(&pairs[small[k]], Some(1)));
        for (&i, r) in small.iter().zip(out) {
            results[i] = Some(r);
        }
    } else {
        for &i in &small {
            results[i] = Some(one(&pairs[i], None));
        }
    }
    for &i in &large {
        results[i] = Some(one(&pairs[i], None));
    }
    results.into_iter().map(|r| r.expect("every entry ran")).collect()
}

/// The table laid out like the paper's: a row per h, a column per ε (descending), each cell
/// the error, with the paper's value and our/paper ratio when `paper` is given.
pub fn markdown_table(results: &[EntryResult], paper: Option<char>) -> String {
    let mut hs: Vec<f64> = results.iter().map(|r| r.h).collect();
    let mut es: Vec<f64> = results.iter().map(|r| r.eps).collect();
    hs.sort_by(|a, b| b.partial_cmp(a).expect("finite"));
    hs.dedup();
    es.sort_by(|a, b| b.partial_cmp(a).expect("finite"));
    es.dedup();
    let label = |v: f64| match power_of_two(v) {
        Some(k) => format!("2^{k}"),
        None => format!("{v}"),
    };
    let mut out = String::from("| h \\ ε |");
    for e in &es {
        out.push_str(&format!(" {} |", label(*e)));
    }
    out.push('\n');
    out.push_str(&"|---".repeat(es.len() + 1));
    out.push_str("|\n");
    for h in &hs {
        out.push_str(&format!("| {} |", label(*h)));
        for e in &es {
            let cell = match results.iter().find(|r| r.h == *h && r.eps == *e) {
                None => String::new(),
                Some(r) => match &r.outcome {
                    Err(_) => "failed".into(),
                    Ok(v) => {
                        let p = paper.and_then(|s| {
                            let (nh, ne) = (power_of_two(*h)?, power_of_two(*e)?);
                            paper_value(s, nh, ne)
                        });
                        match p {
                            Some(p) => format!("{:.3e} ({:.3e}, ×{:.3})", v.linf_error, p, v.linf_error / p),
                            None => format!("{:.3e}", v.linf_error),
                        }
                    }
                },
            };
            out.push_str(&format!(" {cell} |"));
        }
        out.push('\n');
    }
    out
}

/// CSV of the results: one line per entry.
pub fn csv_table(results: &[EntryResult], paper: Option<char>) -> String {
    let mut out = String::from(
        "h,eps,nu_h,nu_eps,linf_error,linf_coef_error,linf_error_final,points,steps,dt,wall_seconds,paper,ratio,status\n",
    );
    for r in results {
        let (nh, ne) = (power_of_two(r.h), power_of_two(r.eps));
        let fmt_i = |v: Option<i32>| v.map(|k| k.to_string()).unwrap_or_default();
        let p = paper.and_then(|s| paper_value(s, nh?, ne?));
        match &r.outcome {
            Ok(v) => out.push_str(&format!(
                "{:e},{:e},{},{},{:e},{:e},{:e},{},{},{:e},{:.3},{},{},ok\n",
                r.h,
                r.eps,
                fmt_i(nh),
                fmt_i(ne),
                v.linf_error,
                v.linf_coef_error,
                v.linf_error_final,
                v.points,
                v.steps,
                v.dt,
                v.wall_seconds,
                p.map(|x| format!("{x:e}")).unwrap_or_default(),
                p.map(|x| format!("{:.4}", v.linf_error / x)).unwrap_or_default(),
            )),
            Err(e) => out.push_str(&format!(
                "{:e},{:e},{},{},,,,,,,,{},,\"failed: {}\"\n",
                r.h,
                r.eps,
                fmt_i(nh),
                fmt_i(ne),
                p.map(|x| format!("{x:e}")).unwrap_or_default(),
                e.to_string().replace('"', "'")
            )),
        }
    }
    out
}

/// Parse a list of values: `2^-9:2^-14` (every power of two between the two, inclusive),
/// or a comma-separated list of constant expressions evaluated by `constant`.
pub fn parse_range(
    text: &str,
    constant: &dyn Fn(&str) -> Result<f64, crate::expr::LangError>,
) -> Result<Vec<f64>, RangeError> {
    let constant = |s: &str| constant(s).map_err(|e| RangeError::Value(e.kind.to_string()));
    if let Some((a, b)) = text.split_once(':') {
        let (x, y) = (constant(a.trim())?, constant(b.trim())?);
        let exponent = |v: f64, s: &str| -> Result<i32, RangeError> {
            let k = v.log2().round();
            if v > 0.0 && (2f64.powi(k as i32) - v).abs() <= 1e-12 * v {
                Ok(k as i32)
            } else {
                Err(RangeError::NotPowerOfTwo {
                    text: s.to_string(),
                    value: v,
                })
            }
        };
        let (ka, kb) = (exponent(x, a)?, exponent(y, b)?);
        let ks: Vec<i32> = if ka <= kb {
            (ka..=kb).collect()
        } else {
            (kb..=ka).rev().collect()
        };
        Ok(ks.into_iter().map(|k| 2f64.powi(k)).collect())
    } else {
        text.split(',').map(|s| constant(s.trim())).collect()
    }
}

pub use crate::metrics::power_of_two;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_a_known_model() {
        // Synthetic data from 50 ε^3 + 2 h^4 / ε^5 on the paper's grid, with ±5 % noise.
        let mut data = Vec::new();
        let mut s = 7u64;
        for nu_h in -18..=-9 {
            for nu_eps in -13..=-6 {
                if nu_eps <= nu_h {
                    continue;
                }
                let (h, eps) = (2f64.powi(nu_h), 2f64.powi(nu_eps));
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                let noise = 1.0 + 0.1 * ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
                data.push((h, eps, (50.0 * eps.powi(3) + 2.0 * h.powi(4) / eps.powi(5)) * noise));
            }
        }
        let f = fit_error_model(&data).unwrap();
        assert!(
            (f.a - 3.0).abs() < 0.05 && (f.b - 4.0).abs() < 0.1 && (f.c - 5.0).abs() < 0.1,
            "{f:?}"
        );
        assert!((f.c1 / 50.0).ln().abs() < 0.2 && (f.c2 / 2.0).ln().abs() < 0.5, "{f:?}");
        assert!(f.rms_log_residual < 0.05);
    }

    #[test]
    fn ranges_and_the_paper_table() {
        let c = |s: &str| crate::expr::Definitions::new(1).constant(s);
        assert_eq!(
            parse_range("2^-9:2^-11", &c).unwrap(),
            [2f64.powi(-9), 2f64.powi(-10), 2f64.powi(-11)]
        );
        assert_eq!(parse_range("2^-3:2^-2", &c).unwrap(), [0.125, 0.25]);
        assert_eq!(parse_range("0.1, 0.05", &c).unwrap(), [0.1, 0.05]);
        assert!(parse_range("0.3:2^-4", &c).is_err());
        let e = paper_entries();
        assert_eq!(e.iter().filter(|x| x.series == 'A').count(), 46);
        assert_eq!(e.iter().filter(|x| x.series == 'B').count(), 46);
        assert_eq!(paper_value('A', -12, -7), Some(3.39e-5));
        assert_eq!(power_of_two(0.25), Some(-2));
        assert_eq!(power_of_two(0.3), None);
    }
}

#[cfg(test)]
mod paper_fit {
    use super::*;

    fn table(series: char, min_nu_h: i32) -> Vec<(f64, f64, f64)> {
        paper_entries()
            .into_iter()
            .filter(|e| e.series == series && e.nu_h >= min_nu_h)
            .map(|e| (2f64.powi(e.nu_h), 2f64.powi(e.nu_eps), e.error))
            .collect()
    }

    /// The procedure applied to the paper's own Table 3: rows h ≥ 2⁻¹⁴ give exponents within
    /// 0.3 of the paper's 3.2, 3.8, 4.4; the whole table gives a model that fits better (in
    /// this measure) than the paper's printed one, with b and c about 0.5 higher. The pinned
    /// exponents are scipy's: `benches/fit_paper_table_scipy.py` (least_squares, method "lm",
    /// on the same residuals) prints C₁ = 149.9, a = 3.3581, C₂ = 4.73, b = 4.2560,
    /// c = 4.8836 for the whole table (its output: tests/data/fit_paper_table_scipy.txt).
    #[test]
    fn fitting_the_papers_own_table_3() {
        let rows = table('A', -14);
        let f = fit_error_model(&rows).unwrap();
        assert!(
            (f.a - 3.2).abs() <= 0.3 && (f.b - 3.8).abs() <= 0.3 && (f.c - 4.4).abs() <= 0.3,
            "{f:?}"
        );
        let all = table('A', -18);
        let f = fit_error_model(&all).unwrap();
        assert!(
            (f.a - 3.358).abs() < 0.01 && (f.b - 4.256).abs() < 0.01 && (f.c - 4.884).abs() < 0.01,
            "{f:?}"
        );
        let paper = ErrorFit {
            c1: 68.7,
            a: 3.2,
            c2: 1.8,
            b: 3.8,
            c: 4.4,
            rms_log_residual: 0.0,
            residuals: vec![],
        };
        let rms = (all
            .iter()
            .map(|&(h, e, y)| (y / paper.eval(h, e)).ln().powi(2))
            .sum::<f64>()
            / all.len() as f64)
            .sqrt();
        assert!(
            f.rms_log_residual < rms,
            "ours {} vs the paper's model {rms}",
            f.rms_log_residual
        );
    }
}

/// What `kpde sweep` is asked to do.
#[derive(Clone, Debug, Default)]
pub struct SweepRequest {
    /// The problem file.
    pub file: std::path::PathBuf,
    /// Values of h (None: not given).
    pub h: Option<Vec<f64>>,
    /// Values of ε.
    pub eps: Option<Vec<f64>>,
    /// Refine along h = ε/R (one entry per ε) instead of a table.
    pub ratio: Option<f64>,
    /// Run the entries of the paper's table for the file's series.
    pub paper_table: bool,
    /// Solve nothing: fit the paper's printed values.
    pub fit_paper_values: bool,
    /// Put the paper's value beside each entry.
    pub compare_paper: bool,
    /// Fixed dt = C·ε (default: the paper's 0.05 with the paper's table).
    pub dt_over_eps: Option<f64>,
    /// Entries run side by side when small.
    pub jobs: usize,
    /// `--set` values.
    pub set: Vec<String>,
    /// The engine cost ratio for the automatic engine choice.
    pub direct_over_fft: f64,
    /// Keep each finished entry in this directory and reuse the ones kept there by an
    /// earlier run of the same sweep (same problem text, `--set` values and step rule), so a
    /// long sweep can be spread over several sittings. None: keep nothing.
    pub keep: Option<Keep>,
}

/// Why a sweep cannot start.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The file did not load.
    #[error(transparent)]
    Load(#[from] crate::problem::load::LoadError),
    /// The request does not fit the file or itself.
    #[error("{0}")]
    Request(String),
}

/// Where a sweep's values come from: computed, or the paper's printed table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// Solved by kpde.
    Computed,
    /// The paper's printed values (`--fit-paper-values`); nothing was solved.
    Paper,
}

/// A sweep's outcome: the entries, the tables and the fit.
#[derive(Clone, Debug)]
pub struct SweepReport {
    /// The problem's title.
    pub title: String,
    /// Where the values come from.
    pub source: Source,
    /// One result per (h, ε).
    pub results: Vec<EntryResult>,
    /// Pairs with ε ≤ h left out.
    pub skipped: Vec<(f64, f64)>,
    /// The paper's series when the entries are compared with it.
    pub paper: Option<char>,
    /// The table (or, along a ratio, the convergence table) in Markdown.
    pub markdown: String,
    /// The fit of the error model, with its text and the residual table.
    pub fit: Option<ErrorFit>,
    /// The fit as text (empty without a fit).
    pub fit_text: String,
    /// (h, ε, error) of the successful entries.
    pub data: Vec<(f64, f64, f64)>,
    /// Seconds in all.
    pub wall_seconds: f64,
}

/// The series (A, B) whose kernel the file uses, if any.
fn series_of(l: &crate::problem::load::Loaded) -> Option<char> {
    let ks = &l.kernel_settings;
    match (ks.k, ks.order, l.problem.dim) {
        (2, 4, 1) => Some('A'),
        (1, 2, 1) => Some('B'),
        _ => None,
    }
}

/// The (h, ε) pairs of a request, and the ones skipped for ε ≤ h.
/// (h, ε) pairs.
type Pairs = Vec<(f64, f64)>;

fn pairs_of(req: &SweepRequest, series: Option<char>) -> Result<(Pairs, Pairs), SweepError> {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    let (mut pairs, mut skipped) = (Vec::new(), Vec::new());
    if req.paper_table {
        let s = series.expect("checked by the caller");
        for e in paper_entries().into_iter().filter(|e| e.series == s) {
            let (h, eps) = (2f64.powi(e.nu_h), 2f64.powi(e.nu_eps));
            let keep_h = req.h.as_ref().is_none_or(|v| v.iter().any(|x| close(*x, h)));
            let keep_e = req.eps.as_ref().is_none_or(|v| v.iter().any(|x| close(*x, eps)));
            if keep_h && keep_e {
                pairs.push((h, eps));
            }
        }
    } else if let Some(ratio) = req.ratio {
        let Some(es) = &req.eps else {
            return Err(SweepError::Request(
                "sweep --ratio: give the levels of eps with --eps (e.g. --eps 2^-2:2^-4)".into(),
            ));
        };
        if ratio.is_nan() || ratio <= 1.0 {
            return Err(SweepError::Request(format!("--ratio {ratio}: expected eps/h above 1")));
        }
        pairs.extend(es.iter().map(|&eps| (eps / ratio, eps)));
    } else {
        let (Some(hs), Some(es)) = (&req.h, &req.eps) else {
            return Err(SweepError::Request(
                "sweep: give --h and --eps ranges (e.g. --h 2^-9:2^-12 --eps 2^-6:2^-9), or --paper-table".into(),
            ));
        };
        for &h in hs {
            for &eps in es {
                if eps > h {
                    pairs.push((h, eps));
                } else {
                    skipped.push((h, eps));
                }
            }
        }
    }
    if pairs.is_empty() {
        return Err(SweepError::Request(
            "sweep: no (h, eps) pair with eps > h to run".into(),
        ));
    }
    Ok((pairs, skipped))
}

/// Levels h = ε/R: error and observed order in ε between successive levels
/// ([`crate::metrics::observed_orders`]).
pub fn convergence_table(results: &[EntryResult]) -> String {
    let mut out = String::from(
        "| ε | h | points | steps | linf_error | observed order | linf_error_final | order (final) |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut prev: Option<(f64, f64, f64)> = None;
    for r in results {
        match &r.outcome {
            Ok(v) => {
                let order = |now: f64, before: f64, eps_before: f64| {
                    format!(
                        "{:.2}",
                        crate::metrics::observed_orders(&[eps_before, r.eps], &[before, now])[0]
                    )
                };
                let (o1, o2) = match prev {
                    Some((pe, pl, pf)) => (order(v.linf_error, pl, pe), order(v.linf_error_final, pf, pe)),
                    None => (String::new(), String::new()),
                };
                out.push_str(&format!(
                    "| {:e} | {:e} | {} | {} | {:.4e} | {o1} | {:.4e} | {o2} |\n",
                    r.eps, r.h, v.points, v.steps, v.linf_error, v.linf_error_final
                ));
                prev = Some((r.eps, v.linf_error, v.linf_error_final));
            }
            Err(e) => {
                out.push_str(&format!("| {:e} | {:e} | | | failed: {e} | | | |\n", r.eps, r.h));
                prev = None;
            }
        }
    }
    out
}

/// ln(error/fit) as a table, a row per h and a column per ε.
fn residual_table(data: &[(f64, f64, f64)], fit: &ErrorFit) -> String {
    let label = |v: f64| power_of_two(v).map(|k| format!("2^{k}")).unwrap_or(format!("{v}"));
    let sorted = |k: usize| {
        let mut v: Vec<f64> = data.iter().map(|d| if k == 0 { d.0 } else { d.1 }).collect();
        v.sort_by(|a, b| b.partial_cmp(a).expect("finite"));
        v.dedup();
        v
    };
    let (hs, es) = (sorted(0), sorted(1));
    let mut res = String::from("\nresiduals ln(error/fit):\n| h \\ ε |");
    for e in &es {
        res.push_str(&format!(" {} |", label(*e)));
    }
    res.push_str(&format!("\n{}|\n", "|---".repeat(es.len() + 1)));
    for h in &hs {
        res.push_str(&format!("| {} |", label(*h)));
        for e in &es {
            match data.iter().position(|d| d.0 == *h && d.1 == *e) {
                Some(i) => res.push_str(&format!(" {:+.2} |", fit.residuals[i])),
                None => res.push_str(" |"),
            }
        }
        res.push('\n');
    }
    res
}

/// Run (or, with `fit_paper_values`, look up) every entry of `req`, fit the error model and
/// lay out the tables. `done` is called as each entry finishes.
pub fn sweep(req: &SweepRequest, done: &(dyn Fn(&EntryResult) + Sync)) -> Result<SweepReport, SweepError> {
    let base = Overrides {
        set: req.set.clone(),
        ..Default::default()
    };
    let file = req.file.display().to_string();
    let loaded = crate::problem::load::load_file(&req.file, &base)?;
    if loaded.problem.exact.is_none() {
        return Err(SweepError::Request(format!(
            "{file}: pde.exact: a sweep measures errors; the file gives no exact solution"
        )));
    }
    let series = series_of(&loaded);
    let compare = req.compare_paper || req.paper_table;
    if compare && series.is_none() {
        return Err(SweepError::Request(format!(
            "{file}: --compare/--paper-table: the kernel is neither series A's (k = 2, order 4) nor B's (k = 1, order 2) in 1-D"
        )));
    }
    let (pairs, skipped) = pairs_of(req, series)?;
    let dt_over_eps = req.dt_over_eps.or(if req.paper_table { Some(0.05) } else { None });
    let start = std::time::Instant::now();
    let (source, results) = if req.fit_paper_values {
        let s = series.expect("checked above");
        let results = pairs
            .iter()
            .map(|&(h, eps)| {
                let value = power_of_two(h)
                    .zip(power_of_two(eps))
                    .and_then(|(nh, ne)| paper_value(s, nh, ne));
                EntryResult {
                    h,
                    eps,
                    outcome: value
                        .map(|e| EntryValues {
                            linf_error: e,
                            linf_coef_error: f64::NAN,
                            linf_error_final: f64::NAN,
                            points: 0,
                            steps: 0,
                            dt: 0.0,
                            wall_seconds: 0.0,
                            warnings: Vec::new(),
                            kept: false,
                        })
                        .ok_or(EntryError::NotInPaper),
                }
            })
            .collect();
        (Source::Paper, results)
    } else {
        let jobs = req.jobs.max(1);
        let settings = EntrySettings {
            dt_over_eps,
            jobs,
            direct_over_fft: req.direct_over_fft,
        };
        let results = run_entries(&loaded.text, &file, &base, &pairs, settings, req.keep.as_ref(), done);
        (Source::Computed, results)
    };
    let paper = if compare { series } else { None };
    let markdown = if req.ratio.is_some() {
        convergence_table(&results)
    } else {
        markdown_table(&results, paper)
    };
    let data: Vec<(f64, f64, f64)> = results
        .iter()
        .filter_map(|r| r.outcome.as_ref().ok().map(|v| (r.h, r.eps, v.linf_error)))
        .collect();
    let fit = fit_error_model(&data);
    let fit_text = match &fit {
        Some(f) => {
            let mut t = format!(
                "fit (least squares of ln error, unweighted, {} entries{}): error ≈ {:.3}·eps^{:.3} + {:.3}·h^{:.3}/eps^{:.3}; \
                 rms of ln(error/fit) = {:.3}",
                data.len(),
                if source == Source::Paper { ", of the paper's values" } else { "" },
                f.c1,
                f.a,
                f.c2,
                f.b,
                f.c,
                f.rms_log_residual
            );
            if series == Some('A') && compare {
                t.push_str("\npaper (series A):  error ≈ 68.7·eps^3.2 + 1.8·h^3.8/eps^4.4");
            }
            t.push_str(&residual_table(&data, f));
            t
        }
        None => String::new(),
    };
    Ok(SweepReport {
        title: loaded.problem.title.clone(),
        source,
        results,
        skipped,
        paper,
        markdown,
        fit,
        fit_text,
        data,
        wall_seconds: start.elapsed().as_secs_f64(),
    })
}

impl std::fmt::Display for EntryResult {
    /// The progress line of an entry.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.outcome {
            Ok(v) => write!(
                f,
                "h = {:e}, eps = {:e}: linf_error {:.4e} ({} points, {} steps, {:.1} s{})",
                self.h,
                self.eps,
                v.linf_error,
                v.points,
                v.steps,
                v.wall_seconds,
                if v.kept { ", kept from an earlier run" } else { "" }
            ),
            Err(e) => write!(f, "h = {:e}, eps = {:e}: failed: {e}", self.h, self.eps),
        }
    }
}

impl std::fmt::Display for SweepReport {
    /// What `kpde sweep` prints: the table, the fit with its residuals, the count.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.source == Source::Paper {
            writeln!(f, "The paper's values (nothing was solved):\n")?;
        }
        writeln!(f, "{}", self.markdown)?;
        match self.fit {
            Some(_) => writeln!(f, "{}", self.fit_text)?,
            None => writeln!(f, "fit: not enough entries (need 5)")?,
        }
        let flagged: Vec<String> = self
            .results
            .iter()
            .filter_map(|r| match &r.outcome {
                Ok(v) if !v.warnings.is_empty() => Some(format!("h = {:e}, eps = {:e} ({:?})", r.h, r.eps, v.warnings)),
                _ => None,
            })
            .collect();
        if !flagged.is_empty() {
            writeln!(
                f,
                "warning: validity guards fired on {} entries (their errors are suspect): {}",
                flagged.len(),
                flagged.join("; ")
            )?;
        }
        writeln!(f, "{} entries in {:.1} s", self.results.len(), self.wall_seconds)
    }
}

impl SweepReport {
    /// `fit.json`: the fit, its residuals and where the values come from.
    pub fn fit_json(&self, file: &str) -> serde_json::Value {
        serde_json::json!({
            "file": file,
            "source": self.source,
            "entries": self.data.len(),
            "wall_seconds": self.wall_seconds,
            "method": "Levenberg-Marquardt on ln(error) - ln(C1 eps^a + C2 h^b / eps^c), unweighted",
            "fit": self.fit.as_ref().map(|f| serde_json::json!({
                "c1": f.c1, "a": f.a, "c2": f.c2, "b": f.b, "c": f.c,
                "rms_log_residual": f.rms_log_residual,
                "residuals": self.data.iter().zip(&f.residuals).map(|(d, r)| serde_json::json!({"h": d.0, "eps": d.1, "error": d.2, "ln_ratio": r})).collect::<Vec<_>>(),
            })),
        })
    }

    /// Write table.csv, table.md, fit.json and heatmap.png into `dir`; returns the files
    /// written and the heat map's failure, if it could not be drawn.
    pub fn write(&self, dir: &std::path::Path, file: &str) -> std::io::Result<Option<crate::output::PlotError>> {
        let paper_note = if self.source == Source::Paper {
            "The paper's values (Tables 3/4 as printed), not computed by kpde.\n\n"
        } else {
            ""
        };
        let fit_json = serde_json::to_string_pretty(&self.fit_json(file)).expect("serialises") + "\n";
        let mut csv = csv_table(&self.results, self.paper);
        if self.source == Source::Paper {
            csv = csv.replacen("linf_error", "paper_linf_error", 1);
        }
        for (name, bytes) in [
            ("table.csv", csv.into_bytes()),
            (
                "table.md",
                format!("{paper_note}{}\n{}\n", self.markdown, self.fit_text).into_bytes(),
            ),
            ("fit.json", fit_json.into_bytes()),
        ] {
            crate::files::write_atomic(&dir.join(name), &bytes)?;
        }
        let cells: Vec<(f64, f64, Option<f64>)> = self
            .results
            .iter()
            .map(|r| (r.h, r.eps, r.outcome.as_ref().ok().map(|v| v.linf_error)))
            .collect();
        let title = match self.source {
            Source::Paper => format!("{} (paper's values)", self.title),
            Source::Computed => self.title.clone(),
        };
        Ok(crate::output::heatmap_png(&dir.join("heatmap.png"), &cells, &title).err())
    }
}

/// One run of a work-precision study (`kpde bench`).
#[derive(Clone, Debug)]
pub struct BenchRow {
    /// h.
    pub h: f64,
    /// ε.
    pub eps: f64,
    /// `[kernel] reproduce` of the run (0: the plain kernel).
    pub reproduce: usize,
    /// The run's summary figures.
    pub solution: crate::solve::Solution,
    /// The paper's error of the run (NaN without an exact solution).
    pub linf_error: f64,
    /// Multiply-adds of the direct sum: (n + 1) per (k, −k) pair, point and evaluation
    /// ([`crate::stencil::cost::direct_units`]; for the FFT engine the direct-equivalent).
    pub multiply_adds: f64,
}

impl BenchRow {
    /// `h=2^-12, eps=2^-7` (or the numbers, if not powers of two).
    pub fn label(&self) -> String {
        match (power_of_two(self.h), power_of_two(self.eps)) {
            (Some(a), Some(b)) => format!("h=2^{a}, eps=2^{b}"),
            (Some(a), None) => format!("h=2^{a}, eps={}h", self.eps / self.h),
            _ => format!("h={:.3e}, eps={:.3e}", self.h, self.eps),
        }
    }

    /// The kernel kind, for the plot's legend: `plain` or `reproduce P`.
    pub fn kernel_kind(&self) -> String {
        match self.reproduce {
            0 => "plain kernel".into(),
            p => format!("reproducing, P = {p}"),
        }
    }

    /// Multiply-adds per second of the time loop.
    pub fn rate(&self) -> f64 {
        self.multiply_adds / self.solution.wall_seconds
    }
}

/// Solve `file` at (h, ε) with `options` (the file's method and step).
fn bench_row(
    file: &std::path::Path,
    h: f64,
    eps: f64,
    reproduce: Option<usize>,
    options: &SolveOptions,
) -> Result<BenchRow, EntryError> {
    let ov = Overrides {
        h: Some(format!("{h:e}")),
        eps: Some(format!("{eps:e}")),
        set: reproduce.map(|p| format!("kernel.reproduce={p}")).into_iter().collect(),
        ..Default::default()
    };
    let l = crate::problem::load::load_file(file, &ov)?;
    let o = SolveOptions {
        tableau: l.tableau.clone(),
        time_step: l.step,
        max_growth: l.max_growth,
        track_errors: true,
        ..options.clone()
    };
    let sol = solve(&l.problem, &l.discretisation(), &o)?;
    let linf_error = sol.errors.as_ref().map_or(f64::NAN, |e| e.linf_error);
    let pairs_n = (sol.taps - 1) / 2;
    let multiply_adds =
        sol.rhs_evaluations as f64 * crate::stencil::cost::direct_units(sol.points, pairs_n, l.problem.dim);
    Ok(BenchRow {
        h,
        eps,
        reproduce: l.kernel_settings.reproduce,
        solution: sol,
        linf_error,
        multiply_adds,
    })
}

/// `bench.csv`: a row per run of a work-precision study.
pub fn bench_csv(rows: &[BenchRow]) -> Vec<u8> {
    let mut csv = csv::Writer::from_writer(Vec::new());
    let header = "h,eps,points,taps,steps,rhs_evaluations,engine,threads,wall_seconds,linf_error,multiply_adds,\
                  multiply_adds_per_second,reproduce";
    let write = |csv: &mut csv::Writer<Vec<u8>>, r: &BenchRow| {
        let s = &r.solution;
        csv.serialize((
            format!("{:e}", r.h),
            format!("{:e}", r.eps),
            s.points,
            s.taps,
            s.steps,
            s.rhs_evaluations,
            s.engine,
            s.threads,
            format!("{:.4}", s.wall_seconds),
            format!("{:e}", r.linf_error),
            format!("{:e}", r.multiply_adds),
            format!("{:e}", r.rate()),
            r.reproduce,
        ))
    };
    csv.write_record(header.split(',')).expect("writing to memory");
    for r in rows {
        write(&mut csv, r).expect("writing to memory");
    }
    csv.into_inner().expect("writing to memory")
}

/// What `kpde bench` is asked to do.
#[derive(Clone, Debug)]
pub struct BenchRequest {
    /// The problem file (with an exact solution).
    pub file: std::path::PathBuf,
    /// Values of h, paired in order with `eps`; None (both): the file's (h, ε) and two
    /// coarser levels, (4h, 2ε) and (2h, √2 ε).
    pub h: Option<Vec<f64>>,
    /// Values of ε.
    pub eps: Option<Vec<f64>>,
    /// `[kernel] reproduce` per (h, ε) pair, or one for all; None: the file's.
    pub reproduce: Option<Vec<usize>>,
    /// Threads, engine and calibration (the method and step are the file's).
    pub options: SolveOptions,
    /// Also plan and run `--tol` for this tolerance, and mark its point.
    pub tol: Option<f64>,
}

/// The point `kpde bench --tol` chose and ran.
#[derive(Clone, Debug)]
pub struct TolPoint {
    /// The plan.
    pub plan: crate::accuracy::Plan,
    /// The chosen run.
    pub row: BenchRow,
}

impl TolPoint {
    /// Pilots and the chosen run's time loop.
    pub fn total_seconds(&self) -> f64 {
        self.plan.pilot_seconds + self.row.solution.wall_seconds
    }
}

/// Why a work-precision study did not finish.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The file did not load.
    #[error(transparent)]
    Load(#[from] crate::problem::load::LoadError),
    /// The request does not fit the file or itself.
    #[error("{0}")]
    Request(String),
    /// A run failed.
    #[error("{file}: h = {h:e}, eps = {eps:e}: the solve failed: {source}")]
    Solve {
        /// The problem file.
        file: String,
        /// The entry's h.
        h: f64,
        /// The entry's ε.
        eps: f64,
        /// Why.
        source: Box<crate::solve::SolveError>,
    },
}

/// A finished work-precision study.
#[derive(Clone, Debug)]
pub struct BenchReport {
    /// The problem's title.
    pub title: String,
    /// One row per (h, ε).
    pub rows: Vec<BenchRow>,
    /// What `--tol` chose, if asked.
    pub tol: Option<TolPoint>,
}

impl BenchRow {
    /// The row of the table `kpde bench` prints ([`BenchReport::HEADER`]).
    pub fn table_row(&self) -> String {
        let s = &self.solution;
        format!(
            "| {:e} | {:e} | {} | {} | {} | {} | {} | {:.3} | {:.4e} | {:.3e} |",
            self.h,
            self.eps,
            self.reproduce,
            s.points,
            s.taps,
            s.steps,
            s.engine,
            s.wall_seconds,
            self.linf_error,
            self.rate()
        )
    }
}

impl BenchReport {
    /// The head of the printed table.
    pub const HEADER: &'static str =
        "| h | ε | reproduce | points | taps | steps | engine | wall (s) | linf_error | multiply-adds/s |\n\
                                      |---|---|---|---|---|---|---|---|---|---|";

    /// Write bench.csv, then the work-precision plot as bench.png and bench.svg; a plot
    /// that cannot be drawn is returned with its name, not an error.
    pub fn write(
        &self,
        dir: &std::path::Path,
    ) -> std::io::Result<Vec<(std::path::PathBuf, Option<crate::output::PlotError>)>> {
        crate::files::write_atomic(&dir.join("bench.csv"), &bench_csv(&self.rows))?;
        let plot: Vec<(f64, f64, String, String)> = self
            .rows
            .iter()
            .map(|r| (r.solution.wall_seconds, r.linf_error, r.label(), r.kernel_kind()))
            .collect();
        Ok(["bench.png", "bench.svg"]
            .iter()
            .map(|name| {
                let path = dir.join(name);
                let marked = self
                    .tol
                    .as_ref()
                    .map(|t| (t.total_seconds(), t.row.linf_error, format!("--tol {:e}", t.plan.tol)));
                let drawn = crate::output::work_precision_png(&path, &plot, marked.as_ref(), &self.title).err();
                (path, drawn)
            })
            .collect())
    }
}

/// Run a work-precision study; `done` is called as each run finishes.
pub fn bench(req: &BenchRequest, done: &mut dyn FnMut(&BenchRow)) -> Result<BenchReport, BenchError> {
    let file = req.file.display().to_string();
    let base = crate::problem::load::load_file(&req.file, &Overrides::default())?;
    if base.problem.exact.is_none() {
        return Err(BenchError::Request(format!(
            "{file}: pde.exact: a work-precision study needs the exact solution"
        )));
    }
    let pairs: Vec<(f64, f64)> = match (&req.h, &req.eps) {
        (Some(hs), Some(es)) if hs.len() == es.len() => hs.iter().copied().zip(es.iter().copied()).collect(),
        (Some(hs), Some(es)) => {
            return Err(BenchError::Request(format!(
                "--h has {} values and --eps {}; they are paired, so give as many of each",
                hs.len(),
                es.len()
            )))
        }
        (None, None) => vec![
            (4.0 * base.h, 2.0 * base.eps),
            (2.0 * base.h, std::f64::consts::SQRT_2 * base.eps),
            (base.h, base.eps),
        ],
        _ => {
            return Err(BenchError::Request(
                "kpde bench: give both --h and --eps, or neither".into(),
            ))
        }
    };
    let reproduce: Vec<Option<usize>> = match &req.reproduce {
        None => vec![None; pairs.len()],
        Some(v) if v.len() == 1 => vec![Some(v[0]); pairs.len()],
        Some(v) if v.len() == pairs.len() => v.iter().map(|&p| Some(p)).collect(),
        Some(v) => {
            return Err(BenchError::Request(format!(
                "--reproduce has {} values for {} (h, eps) pairs; give one, or one per pair",
                v.len(),
                pairs.len()
            )))
        }
    };
    let mut rows = Vec::new();
    for ((h, eps), p) in pairs.into_iter().zip(reproduce) {
        let row = bench_row(&req.file, h, eps, p, &req.options).map_err(|e| match e {
            EntryError::Load(l) => BenchError::Load(l),
            EntryError::Solve(source) => BenchError::Solve {
                file: file.clone(),
                h,
                eps,
                source: Box::new(source),
            },
            other => BenchError::Request(other.to_string()),
        })?;
        done(&row);
        rows.push(row);
    }
    let tol = match req.tol {
        None => None,
        Some(tol) => {
            let options = SolveOptions {
                tableau: base.tableau.clone(),
                time_step: base.step,
                max_growth: base.max_growth,
                ..req.options.clone()
            };
            let disc = base.discretisation();
            let plan = crate::accuracy::plan(&crate::accuracy::PlanRequest::of(
                &base,
                &disc,
                &options,
                tol,
                &|_, _| true,
            ))
            .map_err(|e| BenchError::Request(format!("{file}: {e}")))?;
            let row = bench_row(&req.file, plan.h, plan.eps, Some(plan.reproduce), &req.options)
                .map_err(|e| BenchError::Request(e.to_string()))?;
            Some(TolPoint { plan, row })
        }
    };
    Ok(BenchReport {
        title: base.problem.title.clone(),
        rows,
        tol,
    })
}
