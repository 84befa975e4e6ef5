//! Results on disk and on stdout: the JSON summary of a run, atomic file writes, pictures.

mod plot;
pub mod replot;
pub mod snapshots;

pub use plot::{column_indices, curve_png, error_history_png, field_gif, field_png, font_available, PlotError};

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
    grid_csv_parts(grid, columns).concat()
}

/// [`grid_csv`] in pieces, in order: the header line, then runs of rows (formatted in
/// parallel). Their concatenation is the text; a file writer can take them one after
/// another instead of copying them into one buffer (a serial copy of tens of MB for a large
/// snapshot, most of it page faults on the new buffer).
pub fn grid_csv_parts(grid: &Grid, columns: &[(&str, &[f64])]) -> Vec<String> {
    use rayon::prelude::*;
    let dim = grid.dim();
    let names: Vec<String> = (0..dim)
        .map(|d| crate::expr::names::coord_name(d, dim))
        .chain(columns.iter().map(|c| c.0.to_string()))
        .collect();
    // In more than one dimension a coordinate takes one of its axis's few values: each is
    // formatted once (the same text as formatting it in every row, since a point's
    // coordinate depends only on its index along the axis). In 1-D every point has its own,
    // formatted in its row (in parallel, as the values are).
    let cached = dim > 1;
    let coords: Vec<Vec<String>> = (0..if cached { dim } else { 0 })
        .map(|d| {
            let mut buf = zmij::Buffer::new();
            (0..grid.shape()[d])
                .map(|i| {
                    let mut t = String::new();
                    push_field(&mut t, &mut buf, grid.coord(d, i));
                    t
                })
                .collect()
        })
        .collect();
    // Rows are formatted in parallel, a run of them per task, and joined in order (the
    // formatting is most of the cost; the text is the same as row by row).
    const ROWS: usize = 4096;
    // Room for a run of rows at once, so a piece does not grow (and copy) itself a dozen
    // times: a field is at most 24 bytes and its separator (`-1.2345678901234567e-308,`).
    let row_room = 25 * (dim + columns.len());
    let header = names.join(",") + "\n";
    let rows = (0..grid.len().div_ceil(ROWS)).into_par_iter().map(|c| {
        let mut out = String::with_capacity(row_room * ROWS.min(grid.len() - c * ROWS));
        let mut buf = zmij::Buffer::new();
        let mut idx = vec![0usize; dim];
        for i in c * ROWS..grid.len().min((c + 1) * ROWS) {
            grid.unflatten(i, &mut idx);
            for (d, &k) in idx.iter().enumerate() {
                if d > 0 {
                    out.push(',');
                }
                if cached {
                    out.push_str(&coords[d][k]);
                } else {
                    push_field(&mut out, &mut buf, grid.coord(d, k));
                }
            }
            for (_, col) in columns {
                out.push(',');
                push_field(&mut out, &mut buf, col[i]);
            }
            out.push('\n');
        }
        out
    });
    let mut parts = vec![header];
    parts.par_extend(rows);
    parts
}

/// A CSV field: [`push_exp`] of a finite `v`, nothing for a non-finite one.
fn push_field(out: &mut String, buf: &mut zmij::Buffer, v: f64) {
    if v.is_finite() {
        push_exp(out, buf, v);
    }
}

/// Append the finite `v` in the layout of `write!(out, "{v:e}")`: the shortest digits that
/// read back as `v`, one before the point, then `e` and the decimal exponent (`1.25e-3`,
/// `-2e0`, `0e0`). The digits come from zmij, several times faster than the standard
/// library's formatting, which was most of the cost of a large snapshot; only their layout
/// is done here. Tested against `{:e}` on random and special values: the text is the same
/// except where two shortest strings are equally near `v` (an exact tie, at 16 or 17
/// digits): zmij takes the even last digit (as Python's `repr` does), the standard library
/// the one away from zero. Both read back as `v`. Grid coordinates lower + i·h are such ties
/// at fine h (e.g. −1.24997711181640625 is now written −1.2499771118164062e0, before
/// −1.2499771118164063e0).
pub(crate) fn push_exp(out: &mut String, buf: &mut zmij::Buffer, v: f64) {
    debug_assert!(v.is_finite());
    let s = buf.format_finite(v).as_bytes();
    // One pass over zmij's text (`-`? digits with one `.`? then `e`, `-`? digits?): the
    // significant digits, how many stand before the point, and the exponent.
    let mut digits = [0u8; 40];
    let (mut n, mut point, mut exp, mut neg_exp) = (0usize, None, 0i32, false);
    let neg = s.first() == Some(&b'-');
    let mut k = usize::from(neg);
    while k < s.len() {
        match s[k] {
            b'0'..=b'9' if n < digits.len() => {
                digits[n] = s[k];
                n += 1;
            }
            b'.' if point.is_none() => point = Some(n),
            b'e' | b'E' => break,
            _ => return fallback(out, v),
        }
        k += 1;
    }
    if k < s.len() {
        k += 1;
        if s.get(k) == Some(&b'-') {
            neg_exp = true;
            k += 1;
        } else if s.get(k) == Some(&b'+') {
            k += 1;
        }
        if k == s.len() || s.len() - k > 4 {
            return fallback(out, v);
        }
        for &c in &s[k..] {
            if !c.is_ascii_digit() {
                return fallback(out, v);
            }
            exp = 10 * exp + i32::from(c - b'0');
        }
        if neg_exp {
            exp = -exp;
        }
    }
    let point = point.unwrap_or(n) as i32;
    // The field, laid out in a small buffer and appended at once.
    let mut t = [0u8; 64];
    let mut m = 0;
    if neg {
        t[m] = b'-';
        m += 1;
    }
    let Some(first) = digits[..n].iter().position(|&d| d != b'0') else {
        t[m..m + 3].copy_from_slice(b"0e0");
        return push_ascii(out, &t[..m + 3]);
    };
    let last = digits[..n].iter().rposition(|&d| d != b'0').unwrap_or(first);
    t[m] = digits[first];
    m += 1;
    if last > first {
        t[m] = b'.';
        m += 1;
        let rest = &digits[first + 1..=last];
        t[m..m + rest.len()].copy_from_slice(rest);
        m += rest.len();
    }
    t[m] = b'e';
    m += 1;
    let e = exp + point - 1 - first as i32;
    if e < 0 {
        t[m] = b'-';
        m += 1;
    }
    // At most four digits: |e| ≤ 324 + 40 for any double's text.
    let mut u = e.unsigned_abs();
    let mut rev = [0u8; 10];
    let mut r = 0;
    loop {
        rev[r] = b'0' + (u % 10) as u8;
        r += 1;
        u /= 10;
        if u == 0 {
            break;
        }
    }
    for i in (0..r).rev() {
        t[m] = rev[i];
        m += 1;
    }
    push_ascii(out, &t[..m]);

    fn push_ascii(out: &mut String, bytes: &[u8]) {
        // ASCII by construction (digits, '-', '.', 'e'); the check is one short scan.
        out.push_str(std::str::from_utf8(bytes).unwrap_or_default());
    }
    fn fallback(out: &mut String, v: f64) {
        let _ = write!(out, "{v:e}");
    }
}

/// The coefficients as CSV text: the coordinates then ρ_i ([`grid_csv`]).
pub fn state_csv(grid: &Grid, state: &[f64]) -> String {
    grid_csv(grid, &[("rho", state)])
}

/// The failure report's summary: `head` (an object) with the solver's message and, when the
/// failure kept the last finite state, its time.
pub fn failure_summary(mut head: Value, error: &SolveError) -> Value {
    let o = head.as_object_mut().expect("an object");
    o.insert("message".into(), json!(error.to_string()));
    if let Some(last) = error.last_state() {
        o.insert("last_finite_t".into(), num(last.t));
    }
    head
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
    head = failure_summary(head, error);
    if let Some(last) = error.last_state() {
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

/// The work-precision diagram of `kpde bench` as a PNG, written atomically: points are
/// (seconds, error, label, group), one line per group (the kernel kind); `marked` (the point
/// `--tol` chose) is drawn as a red triangle.
pub fn work_precision_png(
    path: &Path,
    points: &[(f64, f64, String, String)],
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

#[cfg(test)]
mod tests {
    use super::push_exp;

    #[test]
    fn csv_rows_are_each_points_coordinates_and_values() {
        // The oracle: every row formatted on its own, from the point's coordinates, with
        // the standard library's `{:e}` (ties between shortest digits do not occur in these
        // coordinates and values; `push_exp`'s own test covers them). 1-D formats its
        // coordinates in the rows, 2-D and 3-D once per axis.
        for (lower, upper, h) in [
            (vec![-1.0], vec![1.0], 0.0625),
            (vec![-1.0, -0.5], vec![1.0, 0.75], 0.125),
            (vec![0.0, -1.0, 2.0], vec![0.5, 0.0, 2.25], 0.125),
        ] {
            let grid = crate::grid::Grid::new(&lower, &upper, h).unwrap();
            let n = grid.len();
            let a: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let b: Vec<f64> = (0..n)
                .map(|i| if i % 7 == 3 { f64::NAN } else { i as f64 / 3.0 })
                .collect();
            let got = super::grid_csv(&grid, &[("a", &a), ("b", &b)]);
            let mut want = String::new();
            let mut x = vec![0.0; grid.dim()];
            for i in 0..n {
                grid.point(i, &mut x);
                let fields: Vec<String> = x
                    .iter()
                    .chain([&a[i], &b[i]])
                    .map(|v| if v.is_finite() { format!("{v:e}") } else { String::new() })
                    .collect();
                want += &(fields.join(",") + "\n");
            }
            let body = got.split_once('\n').unwrap().1;
            assert_eq!(body, want, "dim {}", grid.dim());
        }
    }

    /// `push_exp` against the standard library's `{:e}` (the oracle).
    fn check(v: f64) {
        if !v.is_finite() {
            return;
        }
        let mut out = String::new();
        push_exp(&mut out, &mut zmij::Buffer::new(), v);
        let std = format!("{v:e}");
        if out == std {
            return;
        }
        // Only a tie between two shortest strings may differ: as many digits, the last one
        // off by one, and both read back as v.
        let digits = |s: &str| s.split('e').next().unwrap().bytes().filter(u8::is_ascii_digit).count();
        let (a, b) = (out.split('e').next().unwrap(), std.split('e').next().unwrap());
        let last = |s: &str| s.bytes().last().unwrap() as i32;
        assert!(
            digits(&out) == digits(&std)
                && digits(&out) >= 16
                && out.split('e').nth(1) == std.split('e').nth(1)
                && a[..a.len() - 1] == b[..b.len() - 1]
                && (last(a) - last(b)).abs() == 1
                && out.parse::<f64>().unwrap().to_bits() == v.to_bits()
                && std.parse::<f64>().unwrap().to_bits() == v.to_bits(),
            "bits {:#x}: {out} against {std}",
            v.to_bits()
        );
        TIES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    static TIES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

    #[test]
    fn exponent_form_is_that_of_the_standard_library() {
        let special = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-7,
            1e-5,
            1e15,
            1e16,
            1e17,
            123450.0,
            544431068535091.6,
            6.62607015e-34,
            f64::MIN_POSITIVE,
            f64::MIN_POSITIVE / 3.0,
            5e-324,
            f64::MAX,
            f64::MIN,
            f64::EPSILON,
            2f64.powi(-1074),
            9007199254740993.0,
        ];
        for v in special {
            check(v);
        }
        for k in -330..=310 {
            check(10f64.powi(k));
            check(-1.5 * 10f64.powi(k));
        }
        for i in 0..=4096 {
            check(i as f64);
            check(i as f64 / 1024.0);
        }
        // Random bit patterns (every finite one is a case), then random values of a
        // snapshot's typical sizes.
        let mut next = crate::scan::xorshift(0x9e37_79b9_7f4a_7c15);
        for _ in 0..200_000 {
            check(f64::from_bits(next()));
            let u = (next() >> 11) as f64 / (1u64 << 53) as f64;
            check((u - 0.5) * 10f64.powi((next() % 40) as i32 - 30));
        }
        // Ties are rare: a handful in 400 000 random values at most.
        let ties = TIES.load(std::sync::atomic::Ordering::Relaxed);
        assert!(ties < 100, "{ties} values formatted differently");
    }
}
