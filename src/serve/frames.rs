//! Frames of a served run: when to take them, and how a grid's arrays are cut to the size a
//! browser draws.
//!
//! - **1-D**: at most [`MAX_CURVE`] values. Longer arrays are thinned like the PNG writer's
//!   curves ([`crate::output::column_indices`]): over [`CURVE_COLUMNS`] columns of the axis,
//!   each column keeps its first and last point and each curve's lowest and highest, so every
//!   extreme survives; the kept points' x are sent with them.
//! - **2-D**: at most [`MAX_SIDE`] × [`MAX_SIDE`] values. An axis of n points is decimated to
//!   every s-th point, s = ⌈n / 256⌉, starting at the first: the values sent are grid values,
//!   the coordinates of the kept points are lower + k·s·h, and the frame's `lower` and
//!   `upper` are the first and last kept points.
//! - **3-D**: the mid-plane slice normal to the chosen axis (index ⌊n/2⌋), then as 2-D.

use crate::grid::Grid;

/// Most values in a 1-D frame's array.
pub const MAX_CURVE: usize = 4096;
/// Columns of the 1-D thinning: each keeps at most 2 + 2·3 points (ρ, \[ρ\], exact).
pub const CURVE_COLUMNS: usize = MAX_CURVE / 8;
/// Most points per axis of a 2-D frame (and of a 3-D slice).
pub const MAX_SIDE: usize = 256;

/// Which steps become frames: `frames` targets t_k = k·t_end/(frames − 1); a step is taken
/// when it reaches the next target, the final step always (for the target t_end). At most
/// `frames` are taken, t = 0 and the final step among them.
#[derive(Clone, Debug)]
pub struct Schedule {
    frames: usize,
    t_end: f64,
    next: usize,
}

impl Schedule {
    /// A schedule of `frames` ≥ 2 frames over [0, t_end].
    pub fn new(frames: usize, t_end: f64) -> Schedule {
        Schedule {
            frames: frames.max(2),
            t_end,
            next: 0,
        }
    }

    fn target(&self, k: usize) -> f64 {
        self.t_end * k as f64 / (self.frames - 1) as f64
    }

    /// Whether the step that reached `t` is a frame (`last`: the final step).
    pub fn wants(&self, t: f64, last: bool) -> bool {
        last || (self.next + 1 < self.frames && t >= self.target(self.next))
    }

    /// The frame at `t` was taken: the next target is the first after t.
    pub fn taken(&mut self, t: f64) {
        while self.next < self.frames && self.target(self.next) <= t {
            self.next += 1;
        }
    }
}

/// The grid indices a frame sends and its shape and corner points.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// Flat indices into the grid's row-major arrays, in the order sent.
    pub indices: Vec<usize>,
    /// The sent arrays' shape (1-D: the kept points; 2-D: rows × columns, row-major).
    pub shape: Vec<usize>,
    /// Grid axes shown (one or two).
    pub axes: Vec<usize>,
    /// The first kept point's coordinates on the shown axes.
    pub lower: Vec<f64>,
    /// The last kept point's.
    pub upper: Vec<f64>,
    /// 1-D: the coordinate of each kept point (thinning keeps them unevenly spaced).
    pub x: Option<Vec<f64>>,
    /// 3-D: the slice (axis normal to it, index, coordinate).
    pub slice: Option<(usize, usize, f64)>,
}

/// The column of point i of n in the 1-D thinning: ⌊i·C/n⌋ for C = [`CURVE_COLUMNS`], by a
/// floating multiply (an integer division per point was a third of a frame's cost).
pub fn column_of(n: usize) -> impl Fn(usize) -> i32 {
    let scale = CURVE_COLUMNS as f64 / n as f64;
    move |i| (i as f64 * scale) as i32
}

/// Every s-th index of 0..n, s = ⌈n / max⌉.
fn decimate(n: usize, max: usize) -> Vec<usize> {
    let s = n.div_ceil(max).max(1);
    (0..n).step_by(s).collect()
}

impl View {
    /// The view of `grid` for arrays `curves` (1-D thinning looks at their values; they are
    /// row-major on the grid). `slice_axis` picks the 3-D slice.
    pub fn of(grid: &Grid, curves: &[&[f64]], slice_axis: usize) -> View {
        let shape = grid.shape();
        let strides = grid.strides();
        match grid.dim() {
            1 => {
                let n = shape[0];
                let indices = if n <= MAX_CURVE {
                    (0..n).collect()
                } else {
                    crate::output::column_indices(curves, column_of(n))
                        // With a non-finite value the extremes mean nothing: every s-th point.
                        .unwrap_or_else(|| decimate(n, MAX_CURVE))
                };
                let x: Vec<f64> = indices.iter().map(|&i| grid.coord(0, i)).collect();
                View {
                    shape: vec![indices.len()],
                    axes: vec![0],
                    lower: vec![x[0]],
                    upper: vec![*x.last().unwrap_or(&x[0])],
                    x: Some(x),
                    indices,
                    slice: None,
                }
            }
            dim => {
                let (axes, slice) = if dim == 2 {
                    (vec![0, 1], None)
                } else {
                    let a = slice_axis.min(dim - 1);
                    let k = shape[a] / 2;
                    let axes: Vec<usize> = (0..dim).filter(|&d| d != a).collect();
                    (axes, Some((a, k, grid.coord(a, k))))
                };
                let rows = decimate(shape[axes[0]], MAX_SIDE);
                let cols = decimate(shape[axes[1]], MAX_SIDE);
                let base = slice.map_or(0, |(a, k, _)| k * strides[a]);
                let mut indices = Vec::with_capacity(rows.len() * cols.len());
                for &r in &rows {
                    for &c in &cols {
                        indices.push(base + r * strides[axes[0]] + c * strides[axes[1]]);
                    }
                }
                let corner = |pick: fn(&Vec<usize>) -> usize| {
                    vec![grid.coord(axes[0], pick(&rows)), grid.coord(axes[1], pick(&cols))]
                };
                View {
                    shape: vec![rows.len(), cols.len()],
                    lower: corner(|v| v[0]),
                    upper: corner(|v| *v.last().expect("an axis has points")),
                    axes,
                    x: None,
                    indices,
                    slice,
                }
            }
        }
    }

    /// `values` at the view's points.
    pub fn pick(&self, values: &[f64]) -> Vec<f64> {
        self.indices.iter().map(|&i| values[i]).collect()
    }
}

/// The `frame` event's data: `{t, step, grid_shape, shape, axes, lower, upper, x?, slice?,
/// rho, rec, exact?, error?, linf_error}`; `error` is \[ρ\] − exact, taken in f64 before
/// rounding (the difference of two rounded values would be rounding noise once the error is
/// below 1e-7 of the solution). The solve's thread only picks the values (a copy); the event
/// stream writes them ([`Frame::to_json`]).
///
/// The arrays rho, rec, exact and error are written in single precision: frames are for the
/// picture. As JSON numbers (the default) each is the shortest decimal that reads back as the
/// same f32, a value beyond f32's range keeps its f64 digits and a non-finite one is null. With
/// `?encoding=base64` each array is one string, the base64 (standard alphabet, padded) of its
/// little-endian f32 values (non-finite values and values beyond f32's range as IEEE NaN and
/// ±∞), 1-D's `x` is the base64 of its little-endian f64 values, and the frame says
/// `"encoding": "base64-f32le"`: a quarter of the bytes and a few percent of the formatting
/// time, which is what the page asks for. Times, coordinates and linf_error keep every digit
/// in both.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Time of the step.
    pub t: f64,
    /// Its number (0: the initial data).
    pub step: u64,
    /// The run's grid, points per axis.
    pub grid_shape: Vec<usize>,
    /// The arrays' shape (see [`View`]).
    pub shape: Vec<usize>,
    /// The grid axes shown.
    pub axes: Vec<usize>,
    /// The first point sent, on the shown axes.
    pub lower: Vec<f64>,
    /// The last point sent.
    pub upper: Vec<f64>,
    /// 1-D: the coordinate of each value.
    pub x: Option<Vec<f64>>,
    /// 3-D: the slice shown.
    pub slice: Option<Slice>,
    /// The coefficients ρ_i.
    pub rho: Vec<f64>,
    /// The reconstruction \[ρ\]_i.
    pub rec: Vec<f64>,
    /// The exact solution, when the file has one.
    pub exact: Option<Vec<f64>>,
    /// \[ρ\]_i − exact, when the file has an exact solution.
    pub error: Option<Vec<f64>>,
    /// max over the grid of |exact − \[ρ\]| at this step.
    pub linf_error: Option<f64>,
}

/// A 3-D frame's slice: the axis normal to it, its index and coordinate.
#[derive(Clone, Debug, serde::Serialize, PartialEq)]
pub struct Slice {
    /// The axis normal to the slice.
    pub axis: usize,
    /// Its grid index on that axis.
    pub index: usize,
    /// Its coordinate.
    pub x: f64,
}

/// How a frame's arrays are written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Encoding {
    /// JSON numbers (single-precision digits).
    #[default]
    Json,
    /// One base64 string of little-endian f32 per array.
    Base64,
}

impl Encoding {
    /// By the name in `?encoding=`.
    pub fn by_name(s: &str) -> Option<Encoding> {
        match s {
            "json" => Some(Encoding::Json),
            "base64" => Some(Encoding::Base64),
            _ => None,
        }
    }
}

/// Which of a frame's arrays an event stream writes (`?arrays=rec,error`; all four by
/// default). A page that draws only some of them asks for those: the 2-D page draws \[ρ\] and
/// the error map, half of the bytes. The picking on the solve's thread is the same either way
/// (it is the smaller part of a frame's cost); the writing, the sending and the client's
/// reading are what the choice saves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Arrays {
    /// ρ_i.
    pub rho: bool,
    /// \[ρ\]_i.
    pub rec: bool,
    /// The exact solution (when the file has one).
    pub exact: bool,
    /// \[ρ\]_i − exact (when the file has one).
    pub error: bool,
}

impl Default for Arrays {
    fn default() -> Arrays {
        Arrays {
            rho: true,
            rec: true,
            exact: true,
            error: true,
        }
    }
}

impl Arrays {
    /// From `?arrays=`: a comma-separated, non-empty list of rho, rec, exact and error.
    pub fn parse(s: &str) -> Result<Arrays, String> {
        let mut a = Arrays {
            rho: false,
            rec: false,
            exact: false,
            error: false,
        };
        for name in s.split(',') {
            match name.trim() {
                "rho" => a.rho = true,
                "rec" => a.rec = true,
                "exact" => a.exact = true,
                "error" => a.error = true,
                other => {
                    return Err(format!(
                    "arrays={s}: {other:?} is not an array; expected a comma-separated list of rho, rec, exact, error"
                ))
                }
            }
        }
        Ok(a)
    }
}

/// One value as the JSON frames write it.
enum Value32 {
    Single(f32),
    Double(f64),
}

impl serde::Serialize for Value32 {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            Value32::Single(v) => s.serialize_f32(v),
            Value32::Double(v) if v.is_finite() => s.serialize_f64(v),
            Value32::Double(_) => s.serialize_none(),
        }
    }
}

fn value32(v: f64) -> Value32 {
    if v.is_finite() && v.abs() <= f32::MAX as f64 {
        Value32::Single(v as f32)
    } else {
        Value32::Double(v)
    }
}

/// An array as JSON numbers (see [`value32`]).
struct Numbers<'a>(&'a [f64]);

impl serde::Serialize for Numbers<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().map(|&x| value32(x)))
    }
}

/// Appends `"key":` and the standard base64 (padded) of `bytes` as a JSON string. The
/// alphabet needs no escaping, so it is written straight into `out` (serde's string writer
/// scanned every character for escapes: a third of a 2-D frame's writing time).
fn push_base64(out: &mut String, key: &str, bytes: &[u8]) {
    use base64::Engine as _;
    out.reserve(key.len() + 6 + bytes.len().div_ceil(3) * 4);
    push_key(out, key);
    out.push('"');
    base64::engine::general_purpose::STANDARD.encode_string(bytes, out);
    out.push('"');
}

/// Appends `,"key":` (a frame's entries after the first).
fn push_key(out: &mut String, key: &str) {
    out.push_str(",\"");
    out.push_str(key);
    out.push_str("\":");
}

impl Frame {
    /// The event's JSON text: the scalars and shapes through serde, then the arrays asked for
    /// (and held), written into the same string.
    pub fn to_json(&self, encoding: Encoding, which: Arrays) -> String {
        use serde::ser::SerializeMap;
        struct Head<'a>(&'a Frame, Encoding);
        impl serde::Serialize for Head<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                let (f, e) = (self.0, self.1);
                let mut m = s.serialize_map(None)?;
                m.serialize_entry("t", &f.t)?;
                m.serialize_entry("step", &f.step)?;
                m.serialize_entry("grid_shape", &f.grid_shape)?;
                m.serialize_entry("shape", &f.shape)?;
                m.serialize_entry("axes", &f.axes)?;
                m.serialize_entry("lower", &f.lower)?;
                m.serialize_entry("upper", &f.upper)?;
                if let Some(sl) = &f.slice {
                    m.serialize_entry("slice", sl)?;
                }
                if e == Encoding::Base64 {
                    m.serialize_entry("encoding", "base64-f32le")?;
                }
                m.serialize_entry("linf_error", &f.linf_error)?;
                m.end()
            }
        }
        let mut out = serde_json::to_string(&Head(self, encoding)).expect("a frame serialises");
        out.pop(); // the closing brace: the arrays follow
        let arrays = [
            ("rho", Some(&self.rho).filter(|_| which.rho)),
            ("rec", Some(&self.rec).filter(|_| which.rec)),
            ("exact", self.exact.as_ref().filter(|_| which.exact)),
            ("error", self.error.as_ref().filter(|_| which.error)),
        ];
        match encoding {
            Encoding::Json => {
                let mut push = |key: &str, text: String| {
                    push_key(&mut out, key);
                    out.push_str(&text);
                };
                if let Some(x) = &self.x {
                    push("x", serde_json::to_string(x).expect("numbers serialise"));
                }
                for (key, values) in arrays {
                    if let Some(v) = values {
                        push(key, serde_json::to_string(&Numbers(v)).expect("numbers serialise"));
                    }
                }
            }
            Encoding::Base64 => {
                let mut bytes = Vec::new();
                if let Some(x) = &self.x {
                    bytes.extend(x.iter().flat_map(|&v| v.to_le_bytes()));
                    push_base64(&mut out, "x", &bytes);
                }
                for (key, values) in arrays {
                    if let Some(v) = values {
                        bytes.clear();
                        bytes.extend(v.iter().flat_map(|&v| (v as f32).to_le_bytes()));
                        push_base64(&mut out, key, &bytes);
                    }
                }
            }
        }
        out.push('}');
        out
    }
}

/// The frame of a step: the view's values of ρ, \[ρ\] and the exact solution.
#[allow(clippy::too_many_arguments)]
pub fn frame(
    grid: &Grid,
    slice_axis: usize,
    t: f64,
    step: u64,
    state: &[f64],
    recon: &[f64],
    exact: Option<&[f64]>,
    linf_error: Option<f64>,
) -> Frame {
    let mut curves: Vec<&[f64]> = vec![state, recon];
    curves.extend(exact);
    let view = View::of(grid, &curves, slice_axis);
    Frame {
        t,
        step,
        grid_shape: grid.shape().to_vec(),
        rho: view.pick(state),
        rec: view.pick(recon),
        exact: exact.map(|e| view.pick(e)),
        error: exact.map(|e| view.indices.iter().map(|&i| recon[i] - e[i]).collect()),
        linf_error,
        slice: view.slice.map(|(axis, index, x)| Slice { axis, index, x }),
        x: view.x,
        shape: view.shape,
        axes: view.axes,
        lower: view.lower,
        upper: view.upper,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_takes_t0_the_last_step_and_at_most_frames() {
        for (frames, steps) in [
            (2usize, 1usize),
            (2, 50),
            (5, 3),
            (10, 10),
            (100, 37),
            (100, 1000),
            (7, 6),
        ] {
            let t_end = 0.5;
            let mut s = Schedule::new(frames, t_end);
            let mut taken = Vec::new();
            for k in 0..=steps {
                let t = t_end * k as f64 / steps as f64;
                if s.wants(t, k == steps) {
                    s.taken(t);
                    taken.push(k);
                }
            }
            assert_eq!(taken.first(), Some(&0), "{frames} {steps}");
            assert_eq!(taken.last(), Some(&steps), "{frames} {steps}");
            assert!(taken.len() <= frames, "{frames} {steps}: {taken:?}");
            // As many as the steps allow: min(frames, steps + 1).
            assert_eq!(taken.len(), frames.min(steps + 1), "{frames} {steps}: {taken:?}");
        }
    }

    #[test]
    fn a_long_1d_array_keeps_every_extreme_within_the_limit() {
        let n = 100_001;
        let grid = Grid::new(&[-1.0], &[1.0], 2.0 / (n - 1) as f64).unwrap();
        assert_eq!(grid.len(), n);
        let a: Vec<f64> = (0..n).map(|i| ((i * 7919) % 1013) as f64).collect();
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.001).sin()).collect();
        let v = View::of(&grid, &[&a, &b], 0);
        assert!(v.indices.len() <= MAX_CURVE, "{}", v.indices.len());
        assert!(v.indices.windows(2).all(|w| w[0] < w[1]));
        assert_eq!((v.indices[0], *v.indices.last().unwrap()), (0, n - 1));
        // Each column's extremes, found by a plain scan over the column.
        let column = column_of(n);
        assert_eq!((column(0), column(n - 1)), (0, CURVE_COLUMNS as i32 - 1));
        assert!((1..n).all(|i| column(i) >= column(i - 1)));
        for c in 0..CURVE_COLUMNS as i32 {
            let members: Vec<usize> = (0..n).filter(|&i| column(i) == c).collect();
            assert!(!members.is_empty());
            for ys in [&a, &b] {
                let max = members.iter().map(|&i| ys[i]).fold(f64::NEG_INFINITY, f64::max);
                let kept = v.indices.iter().filter(|&&i| column(i) == c);
                assert_eq!(
                    kept.map(|&i| ys[i]).fold(f64::NEG_INFINITY, f64::max),
                    max,
                    "column {c}"
                );
            }
        }
        let x = v.x.as_ref().unwrap();
        assert_eq!(x[0], grid.coord(0, 0));
        // Short arrays are sent whole.
        let g = Grid::new(&[0.0], &[1.0], 1.0 / 64.0).unwrap();
        assert_eq!(View::of(&g, &[&vec![0.0; 65]], 0).indices, (0..65).collect::<Vec<_>>());
    }

    #[test]
    fn a_2d_grid_is_decimated_to_grid_values_and_a_3d_grid_sliced() {
        let h = 1.0 / 512.0;
        let grid = Grid::new(&[0.0, -0.5], &[1.0, 0.5], h).unwrap();
        let (n0, n1) = (grid.shape()[0], grid.shape()[1]);
        assert_eq!((n0, n1), (513, 513));
        let v = View::of(&grid, &[], 0);
        // s = ceil(513 / 256) = 3: indices 0, 3, ..., 510, that is 171 per axis.
        assert_eq!(v.shape, [171, 171]);
        assert_eq!(v.indices.len(), 171 * 171);
        assert_eq!(v.indices[1], 3);
        assert_eq!(v.indices[171], 3 * n1);
        assert_eq!(v.lower, [0.0, -0.5]);
        assert_eq!(v.upper, [510.0 * h, -0.5 + 510.0 * h]);
        let values: Vec<f64> = (0..grid.len()).map(|i| i as f64).collect();
        assert_eq!(v.pick(&values)[171 + 2], (3 * n1 + 6) as f64);

        let g3 = Grid::new(&[0.0; 3], &[1.0; 3], 0.125).unwrap();
        let s = View::of(&g3, &[], 0);
        assert_eq!(s.axes, [1, 2]);
        assert_eq!(s.slice, Some((0, 4, 0.5)));
        assert_eq!(s.shape, [9, 9]);
        assert_eq!(s.indices[0], 4 * 81);
        let z = View::of(&g3, &[], 2);
        assert_eq!(
            (z.axes.clone(), z.indices[1], z.indices[9]),
            (vec![0, 1], 4 + 9, 4 + 81)
        );
    }

    #[test]
    fn values_are_written_in_single_precision_and_the_rest_in_full() {
        let grid = Grid::new(&[0.0], &[1.0], 0.25).unwrap();
        let state = [0.1, 1.0 / 3.0, f64::NAN, 1e300, -2.5];
        let f = frame(&grid, 0, 0.1, 3, &state, &state, None, Some(1.0 / 3.0));
        let text = f.to_json(Encoding::Json, Arrays::default());
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let rho: Vec<Option<f64>> = v["rho"].as_array().unwrap().iter().map(|x| x.as_f64()).collect();
        assert_eq!(rho, [Some(0.1), Some(0.33333334), None, Some(1e300), Some(-2.5)]);
        // Each finite value within f32's rounding of the f64.
        for (a, b) in rho.iter().zip(state) {
            if let Some(a) = a {
                assert!((a - b).abs() <= b.abs() * f32::EPSILON as f64, "{a} {b}");
            }
        }
        assert_eq!(v["linf_error"].as_f64(), Some(1.0 / 3.0));
        assert_eq!(v["t"].as_f64(), Some(0.1));
        assert_eq!(v["x"][1].as_f64(), Some(0.25));
        assert!(v.get("exact").is_none() && v.get("slice").is_none());
        assert!(text.contains("\"rho\":[0.1,0.33333334,null,1e+300,-2.5]"), "{text}");
    }

    #[test]
    fn base64_frames_hold_the_same_single_precision_values() {
        use base64::Engine as _;
        let grid = Grid::new(&[0.0], &[1.0], 0.125).unwrap();
        let state: Vec<f64> = (0..9).map(|i| (i as f64 * 0.7).sin() / 3.0).collect();
        let exact: Vec<f64> = state.iter().map(|v| v + 1e-9).collect();
        let f = frame(&grid, 0, 0.5, 7, &state, &state, Some(&exact), None);
        let v: serde_json::Value = serde_json::from_str(&f.to_json(Encoding::Base64, Arrays::default())).unwrap();
        assert_eq!(v["encoding"], "base64-f32le");
        let decode = |k: &str| -> Vec<f32> {
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(v[k].as_str().unwrap())
                .unwrap();
            bytes
                .chunks(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let j: serde_json::Value = serde_json::from_str(&f.to_json(Encoding::Json, Arrays::default())).unwrap();
        for k in ["rho", "rec", "exact", "error"] {
            let from_json: Vec<f32> = j[k]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(decode(k), from_json, "{k}");
        }
        // The error is taken before rounding: -1e-9 to f32's digits, not a rounding residue.
        assert!(
            decode("error").iter().all(|&e| (e as f64 + 1e-9).abs() < 1e-15),
            "{:?}",
            decode("error")
        );
        let x = base64::engine::general_purpose::STANDARD
            .decode(v["x"].as_str().unwrap())
            .unwrap();
        let x: Vec<f64> = x.chunks(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(serde_json::json!(x), j["x"]);
    }
}
