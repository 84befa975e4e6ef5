//! The regular grid x_i = i·h, i ∈ Zⁿ, restricted to a box (the paper's Ω₁).
//!
//! Points are stored row-major: the last axis varies fastest. The grid evaluates nothing;
//! it only maps between flat indices, multi-indices and coordinates, and records for each
//! axis what lies beyond its ends ([`Boundary`]): zeros (the method's setting on Rⁿ) or
//! the grid itself again (a periodic axis, a circle of N = (upper − lower)/h points).

pub use crate::fields::MAX_DIM;

/// Errors in building a grid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// lower and upper disagree in length with the dimension.
    #[error("box has {lower} lower and {upper} upper bounds for dimension {dim}")]
    Shape {
        /// Dimension.
        dim: usize,
        /// Length of `lower`.
        lower: usize,
        /// Length of `upper`.
        upper: usize,
    },
    /// Dimension outside 1..=MAX_DIM.
    #[error("dimension {dim} is not supported for grids (1..={MAX_DIM})")]
    Dimension {
        /// Dimension.
        dim: usize,
    },
    /// lower ≥ upper on an axis, or non-finite.
    #[error("box axis {axis}: lower = {lower} must be finite and below upper = {upper}")]
    EmptyAxis {
        /// Axis.
        axis: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// h must be positive and finite.
    #[error("grid spacing h = {h} must be positive and finite")]
    Spacing {
        /// Spacing.
        h: f64,
    },
    /// A periodic axis whose length is not a whole number of cells.
    #[error(
        "periodic axis {axis}: (upper − lower)/h = ({upper} − {lower})/{h} = {cells} is not a whole number of \
         cells; expected upper − lower = N·h for an integer N"
    )]
    Period {
        /// Axis.
        axis: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
        /// Spacing.
        h: f64,
        /// (upper − lower)/h.
        cells: f64,
    },
    /// The boundary list disagrees in length with the dimension.
    #[error("{given} boundary entries for dimension {dim}")]
    BoundaryShape {
        /// Dimension.
        dim: usize,
        /// Entries given.
        given: usize,
    },
    /// No grid point falls inside an axis of the box.
    #[error("no grid point i·h (h = {h}) lies in [{lower}, {upper}] on axis {axis}")]
    NoPoints {
        /// Axis.
        axis: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
        /// Spacing.
        h: f64,
    },
}

/// What the convolutions see beyond the ends of an axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Boundary {
    /// The state is taken as zero outside the box (the problem lives on Rⁿ and its solution
    /// is expected to vanish near the box's edge). The points are the multiples of h in
    /// [lower, upper], both ends included.
    #[default]
    Zero,
    /// The axis is a circle of length upper − lower: the points are the multiples of h in
    /// [lower, upper), and the convolution wraps around.
    Periodic,
}

impl Boundary {
    /// Parse `zero` or `periodic`.
    pub fn by_name(s: &str) -> Option<Boundary> {
        match s {
            "zero" => Some(Boundary::Zero),
            "periodic" => Some(Boundary::Periodic),
            _ => None,
        }
    }
    /// The word used in problem files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Boundary::Zero => "zero",
            Boundary::Periodic => "periodic",
        }
    }
}

/// Relative tolerance (of a cell) within which a bound counts as a multiple of h, and a
/// period as a multiple of h.
pub const CELL_TOL: f64 = 1e-9;

/// The number of points N of a periodic axis [lower, upper) of spacing h, or, if the period
/// is not a whole number of cells (up to [`CELL_TOL`]), Err((upper − lower)/h).
pub fn period_points(lower: f64, upper: f64, h: f64) -> Result<usize, f64> {
    let cells = (upper - lower) / h;
    let n = cells.round();
    if (cells - n).abs() > CELL_TOL * cells.max(1.0) || n < 1.0 {
        Err(cells)
    } else {
        Ok(n as usize)
    }
}

/// A box of grid points: (first multi-index, points per axis).
pub type GridBox = (Vec<usize>, Vec<usize>);

/// A regular grid: the points i·h (i ∈ Zⁿ) inside `[lower, upper]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    h: f64,
    first: Vec<i64>,
    shape: Vec<usize>,
    strides: Vec<usize>,
    boundary: Vec<Boundary>,
}

impl Grid {
    /// All points i·h with lower ≤ i·h ≤ upper on every axis. A bound that is an integer
    /// multiple of h up to rounding (relative 1e-9 of a cell) counts as inside.
    pub fn new(lower: &[f64], upper: &[f64], h: f64) -> Result<Self, GridError> {
        Self::with_boundary(lower, upper, h, &vec![Boundary::Zero; lower.len()])
    }

    /// As [`new`](Self::new) with a boundary per axis: a periodic axis has the
    /// N = (upper − lower)/h points i·h in [lower, upper) (N must be an integer up to
    /// [`CELL_TOL`]).
    pub fn with_boundary(lower: &[f64], upper: &[f64], h: f64, boundary: &[Boundary]) -> Result<Self, GridError> {
        let dim = lower.len();
        if boundary.len() != dim {
            return Err(GridError::BoundaryShape {
                dim,
                given: boundary.len(),
            });
        }
        if lower.len() != upper.len() {
            return Err(GridError::Shape {
                dim,
                lower: lower.len(),
                upper: upper.len(),
            });
        }
        if dim == 0 || dim > MAX_DIM {
            return Err(GridError::Dimension { dim });
        }
        if !(h > 0.0 && h.is_finite()) {
            return Err(GridError::Spacing { h });
        }
        let mut first = Vec::with_capacity(dim);
        let mut shape = Vec::with_capacity(dim);
        for axis in 0..dim {
            let (lo, hi) = (lower[axis], upper[axis]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(GridError::EmptyAxis {
                    axis,
                    lower: lo,
                    upper: hi,
                });
            }
            let tol = CELL_TOL;
            let i0 = (lo / h - tol).ceil() as i64;
            let mut i1 = (hi / h + tol).floor() as i64;
            if boundary[axis] == Boundary::Periodic {
                let n = period_points(lo, hi, h).map_err(|cells| GridError::Period {
                    axis,
                    lower: lo,
                    upper: hi,
                    h,
                    cells,
                })?;
                i1 = i0 + n as i64 - 1;
            }
            if i1 < i0 {
                return Err(GridError::NoPoints {
                    axis,
                    lower: lo,
                    upper: hi,
                    h,
                });
            }
            first.push(i0);
            shape.push((i1 - i0 + 1) as usize);
        }
        let mut strides = vec![1usize; dim];
        for d in (0..dim.saturating_sub(1)).rev() {
            strides[d] = strides[d + 1] * shape[d + 1];
        }
        Ok(Grid {
            h,
            first,
            shape,
            strides,
            boundary: boundary.to_vec(),
        })
    }

    /// The sub-grid of the points with multi-indices `lo .. lo + shape` (same spacing; the
    /// coordinates are the same numbers as in `self`, computed from the same integers). A
    /// periodic axis stays periodic only if the block spans all of it.
    pub fn block(&self, lo: &[usize], shape: &[usize]) -> Grid {
        assert_eq!(lo.len(), self.dim());
        assert_eq!(shape.len(), self.dim());
        for d in 0..self.dim() {
            assert!(
                shape[d] > 0 && lo[d] + shape[d] <= self.shape[d],
                "block outside the grid"
            );
        }
        let dim = self.dim();
        let mut strides = vec![1usize; dim];
        for d in (0..dim.saturating_sub(1)).rev() {
            strides[d] = strides[d + 1] * shape[d + 1];
        }
        Grid {
            h: self.h,
            first: self.first.iter().zip(lo).map(|(&f, &l)| f + l as i64).collect(),
            shape: shape.to_vec(),
            strides,
            boundary: (0..dim)
                .map(|d| {
                    if shape[d] == self.shape[d] {
                        self.boundary[d]
                    } else {
                        Boundary::Zero
                    }
                })
                .collect(),
        }
    }

    /// What lies beyond the ends of each axis.
    pub fn boundary(&self) -> &[Boundary] {
        &self.boundary
    }
    /// True if axis `d` is periodic.
    #[inline]
    pub fn periodic(&self, d: usize) -> bool {
        self.boundary[d] == Boundary::Periodic
    }
    /// True if any axis is periodic.
    pub fn any_periodic(&self) -> bool {
        self.boundary.contains(&Boundary::Periodic)
    }

    /// Dimension n.
    pub fn dim(&self) -> usize {
        self.shape.len()
    }
    /// Spacing h.
    pub fn h(&self) -> f64 {
        self.h
    }
    /// Number of points per axis.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
    /// Integer index of the first point on each axis (x = index · h).
    pub fn first_index(&self) -> &[i64] {
        &self.first
    }
    /// Row-major strides.
    pub fn strides(&self) -> &[usize] {
        &self.strides
    }
    /// Total number of points.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// True if the grid has no points (never, for a validated grid).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Coordinate of point `i` along `axis`.
    #[inline]
    pub fn coord(&self, axis: usize, i: usize) -> f64 {
        (self.first[axis] + i as i64) as f64 * self.h
    }
    /// Multi-index of a flat index.
    pub fn unflatten(&self, mut flat: usize, out: &mut [usize]) {
        for (o, &s) in out.iter_mut().zip(&self.strides) {
            *o = flat / s;
            flat %= s;
        }
    }
    /// Coordinates of a flat index.
    pub fn point(&self, flat: usize, out: &mut [f64]) {
        let mut rem = flat;
        for (d, (o, &s)) in out.iter_mut().zip(&self.strides).enumerate() {
            *o = self.coord(d, rem / s);
            rem %= s;
        }
    }
    /// All coordinates, axis-major: `out[d * len + p]` is coordinate d of point p.
    pub fn coordinates_axis_major(&self) -> Vec<f64> {
        let n = self.len();
        let mut out = vec![0.0; self.dim() * n];
        let mut x = [0.0; MAX_DIM];
        for p in 0..n {
            self.point(p, &mut x);
            for d in 0..self.dim() {
                out[d * n + p] = x[d];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_box_contains_both_ends() {
        // Ω₁ = [−1.25, 0.75] with h = 2⁻⁹: i from −640 to 384.
        let g = Grid::new(&[-1.25], &[0.75], 2f64.powi(-9)).unwrap();
        assert_eq!(g.first_index(), &[-640]);
        assert_eq!(g.len(), 640 + 384 + 1);
        assert_eq!(g.coord(0, 0), -1.25);
        assert_eq!(g.coord(0, g.len() - 1), 0.75);
    }

    #[test]
    fn points_inside_only() {
        let g = Grid::new(&[-0.33, 0.0], &[0.5, 0.26], 0.1).unwrap();
        assert_eq!(g.shape(), &[9, 3]); // −0.3..0.5 (0.5 = 5h is on the edge) and 0.0..0.2
        let mut x = [0.0; 2];
        g.point(g.len() - 1, &mut x);
        assert!((x[0] - 0.5).abs() < 1e-15 && (x[1] - 0.2).abs() < 1e-15);
        assert_eq!(g.strides(), &[3, 1]);
    }

    #[test]
    fn periodic_axes_exclude_the_upper_end() {
        use Boundary::*;
        // [0, 1) with h = 1/8: the 8 points 0, 1/8, …, 7/8.
        let g = Grid::with_boundary(&[0.0, 0.0], &[1.0, 1.0], 0.125, &[Periodic, Zero]).unwrap();
        assert_eq!(g.shape(), &[8, 9]);
        assert_eq!(g.coord(0, 7), 0.875);
        assert!(g.periodic(0) && !g.periodic(1));
        // A lower bound off the lattice: the multiples of h in [−0.3, 0.7), still 10 of them.
        let g = Grid::with_boundary(&[-0.3], &[0.7], 0.1, &[Periodic]).unwrap();
        assert_eq!(g.shape(), &[10]);
        assert!((g.coord(0, 0) + 0.3).abs() < 1e-12 && g.coord(0, 9) < 0.7);
        // A period that is not a whole number of cells.
        let e = Grid::with_boundary(&[0.0], &[1.0], 0.3, &[Periodic]).unwrap_err();
        assert!(matches!(e, GridError::Period { .. }), "{e}");
        assert!(e.to_string().contains("3.33"), "{e}");
        assert!(matches!(
            Grid::with_boundary(&[0.0], &[1.0], 0.1, &[Periodic, Zero]),
            Err(GridError::BoundaryShape { dim: 1, given: 2 })
        ));
        // A block keeps a periodic axis only where it spans it.
        let g = Grid::with_boundary(&[0.0, 0.0], &[1.0, 1.0], 0.125, &[Periodic, Periodic]).unwrap();
        let b = g.block(&[0, 2], &[8, 4]);
        assert_eq!(b.boundary(), &[Periodic, Zero]);
    }

    #[test]
    fn bad_boxes_are_rejected() {
        assert!(matches!(
            Grid::new(&[0.0], &[0.0], 0.1),
            Err(GridError::EmptyAxis { .. })
        ));
        assert!(matches!(Grid::new(&[0.0], &[1.0], 0.0), Err(GridError::Spacing { .. })));
        assert!(matches!(
            Grid::new(&[0.0, 1.0], &[1.0], 0.1),
            Err(GridError::Shape { .. })
        ));
        assert!(matches!(
            Grid::new(&[0.01], &[0.02], 0.1),
            Err(GridError::NoPoints { .. })
        ));
    }
}
