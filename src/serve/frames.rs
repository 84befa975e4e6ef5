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
use serde_json::{json, Value};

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
                    crate::output::column_indices(curves, |i| (i * CURVE_COLUMNS / n) as i32)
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

/// The `frame` event's data: `{t, step, shape, lower, upper, axes, x?, slice?, rho, rec,
/// exact?, linf_error}` (non-finite values are sent as null).
#[allow(clippy::too_many_arguments)]
pub fn frame_json(
    grid: &Grid,
    slice_axis: usize,
    t: f64,
    step: u64,
    state: &[f64],
    recon: &[f64],
    exact: Option<&[f64]>,
    linf_error: Option<f64>,
) -> Value {
    let mut curves: Vec<&[f64]> = vec![state, recon];
    curves.extend(exact);
    let view = View::of(grid, &curves, slice_axis);
    let mut o = json!({
        "t": t,
        "step": step,
        "grid_shape": grid.shape(),
        "shape": view.shape,
        "axes": view.axes,
        "lower": view.lower,
        "upper": view.upper,
        "rho": view.pick(state),
        "rec": view.pick(recon),
        "linf_error": linf_error,
    });
    let m = o.as_object_mut().expect("an object");
    if let Some(e) = exact {
        m.insert("exact".into(), json!(view.pick(e)));
    }
    if let Some(x) = &view.x {
        m.insert("x".into(), json!(x));
    }
    if let Some((axis, index, x)) = view.slice {
        m.insert("slice".into(), json!({"axis": axis, "index": index, "x": x}));
    }
    o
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
        for c in 0..CURVE_COLUMNS {
            let members: Vec<usize> = (0..n).filter(|&i| i * CURVE_COLUMNS / n == c).collect();
            for ys in [&a, &b] {
                let max = members.iter().map(|&i| ys[i]).fold(f64::NEG_INFINITY, f64::max);
                let kept = v.indices.iter().filter(|&&i| i * CURVE_COLUMNS / n == c);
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
}
