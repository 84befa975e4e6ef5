//! The small shared type at the bottom of the layers: [`Fields`], a view of per-axis values
//! (coordinates, gradients, precomputed fields) over a block of points. The expression
//! compiler evaluates on it and the semi-discrete system hands it over, so neither needs
//! to know the other.

/// Largest supported space dimension (the kernels exist for any n; a grid beyond this many
/// axes cannot be stored on one machine anyway).
pub const MAX_DIM: usize = 8;

/// Points per block: f is evaluated over blocks of this many points, and a compiled
/// program's registers hold one block (one constant for both, so that a block of f is one
/// pass of its program).
pub const BLOCK: usize = 256;

/// A view of `dim` fields (one slice per axis) restricted to a block of points.
#[derive(Clone, Copy, Debug)]
pub struct Fields<'a> {
    axes: [&'a [f64]; MAX_DIM],
    dim: usize,
    len: usize,
}

impl<'a> Fields<'a> {
    /// Fields stored axis-major with `stride` values per axis, restricted to
    /// points `start .. start + len`.
    #[inline]
    pub fn new(data: &'a [f64], stride: usize, start: usize, len: usize) -> Self {
        let dim = data.len().checked_div(stride).unwrap_or(0);
        assert!(dim <= MAX_DIM);
        let mut axes: [&'a [f64]; MAX_DIM] = [&[]; MAX_DIM];
        for (d, a) in axes.iter_mut().enumerate().take(dim) {
            *a = &data[d * stride + start..][..len];
        }
        Fields { axes, dim, len }
    }
    /// Fields given as one slice per axis, all of the same length.
    #[inline]
    pub fn from_axes(slices: &[&'a [f64]]) -> Self {
        assert!(slices.len() <= MAX_DIM);
        let len = slices.first().map_or(0, |s| s.len());
        let mut axes: [&'a [f64]; MAX_DIM] = [&[]; MAX_DIM];
        for (a, s) in axes.iter_mut().zip(slices) {
            assert_eq!(s.len(), len, "fields of different lengths");
            *a = s;
        }
        Fields {
            axes,
            dim: slices.len(),
            len,
        }
    }
    /// No fields at all (for inputs a computation does not read).
    #[inline]
    pub fn empty() -> Fields<'static> {
        Fields {
            axes: [&[]; MAX_DIM],
            dim: 0,
            len: 0,
        }
    }
    /// Number of components (axes) stored.
    #[inline]
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Component `d` over the block.
    #[inline]
    pub fn axis(&self, d: usize) -> &'a [f64] {
        assert!(d < self.dim, "axis {d} of {} fields", self.dim);
        self.axes[d]
    }
    /// Number of points.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }
    /// True for an empty block.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}
