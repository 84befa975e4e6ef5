//! Block decomposition of a grid over a Cartesian arrangement of processes, and the halo
//! layout the distributed solver exchanges (`--features mpi`, module `distributed`).
//!
//! The pure index arithmetic lives here, without MPI, so that the default build tests it:
//! every process owns a box of grid points and keeps, around it, a halo of m = stencil
//! half-width layers copied from its neighbours. The convolutions at an owned point read
//! only points within m of it on every axis, all of which are in the owned box or its halo
//! (or outside the global grid, where the state is zero as in a single-process run), so
//! the engine run on the extended box gives every owned point exactly its single-process
//! inputs.
//!
//! Halos are filled axis by axis: along axis d a process sends the m layers at each end of
//! its box, spanning the extended range on the axes before d (already exchanged, which
//! carries the corners) and the owned range on the axes after d.

use crate::grid::MAX_DIM;

/// Start and length of part `p` of `n` points split into `parts` nearly equal parts (the
/// first `n % parts` parts get one point more).
pub fn split(n: usize, parts: usize, p: usize) -> (usize, usize) {
    assert!(parts > 0 && p < parts);
    let base = n / parts;
    let extra = n % parts;
    (p * base + p.min(extra), base + usize::from(p < extra))
}

/// One process's box of the global grid, with its halo.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Block {
    /// Processes per axis.
    pub dims: Vec<usize>,
    /// This process's position in the arrangement.
    pub coords: Vec<usize>,
    /// Points of the global grid per axis.
    pub global: Vec<usize>,
    /// First owned multi-index (global).
    pub owned_lo: Vec<usize>,
    /// Owned points per axis.
    pub owned_shape: Vec<usize>,
    /// First multi-index of the extended box (owned box and halo, clipped to the grid).
    pub ext_lo: Vec<usize>,
    /// Points of the extended box per axis.
    pub ext_shape: Vec<usize>,
    /// Halo width m.
    pub halo: usize,
}

impl Block {
    /// The box of the process at `coords` in an arrangement of `dims` processes over a grid
    /// of `global` points per axis, with halos of width `halo`. Refused when a split axis
    /// gives a process fewer than `halo` points (its neighbours' halos would reach past it)
    /// or none at all.
    pub fn new(global: &[usize], dims: &[usize], coords: &[usize], halo: usize) -> Result<Block, String> {
        let dim = global.len();
        assert!(dim <= MAX_DIM && dims.len() == dim && coords.len() == dim);
        let (mut owned_lo, mut owned_shape, mut ext_lo, mut ext_shape) = (vec![], vec![], vec![], vec![]);
        for d in 0..dim {
            let smallest = global[d] / dims[d];
            if dims[d] > 1 && smallest < halo.max(1) {
                return Err(format!(
                    "axis {d} has {} points for {} processes: a block of {smallest} points is narrower than \
                     the halo of m = {halo} points; use fewer processes or a finer grid",
                    global[d], dims[d]
                ));
            }
            let (lo, len) = split(global[d], dims[d], coords[d]);
            let elo = lo.saturating_sub(halo);
            let ehi = (lo + len + halo).min(global[d]);
            owned_lo.push(lo);
            owned_shape.push(len);
            ext_lo.push(elo);
            ext_shape.push(ehi - elo);
        }
        Ok(Block {
            dims: dims.to_vec(),
            coords: coords.to_vec(),
            global: global.to_vec(),
            owned_lo,
            owned_shape,
            ext_lo,
            ext_shape,
            halo,
        })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.global.len()
    }

    /// Number of owned points.
    pub fn owned_len(&self) -> usize {
        self.owned_shape.iter().product()
    }

    /// Number of points of the extended box.
    pub fn ext_len(&self) -> usize {
        self.ext_shape.iter().product()
    }

    /// Offset of the owned box inside the extended box, per axis.
    pub fn owned_offset(&self) -> Vec<usize> {
        self.owned_lo.iter().zip(&self.ext_lo).map(|(o, e)| o - e).collect()
    }

    /// For every owned point in row-major order of the owned box: (flat index in the
    /// extended box, flat index in the global grid).
    pub fn owned_indices(&self) -> Vec<(usize, usize)> {
        let off = self.owned_offset();
        let ext = box_indices(&self.ext_shape, &off, &self.owned_shape);
        let glob = box_indices(&self.global, &self.owned_lo, &self.owned_shape);
        ext.into_iter().zip(glob).collect()
    }

    /// True if the process has a neighbour on the `upper` (or lower) side of axis `d`.
    pub fn has_neighbour(&self, d: usize, upper: bool) -> bool {
        if upper {
            self.coords[d] + 1 < self.dims[d]
        } else {
            self.coords[d] > 0
        }
    }

    /// The flat extended-box indices of the slab sent to (`send`) or received from the
    /// neighbour on the `upper` or lower side of axis `d`, in the order both sides use.
    pub fn slab(&self, d: usize, upper: bool, send: bool) -> Vec<usize> {
        let off = self.owned_offset();
        let m = self.halo;
        let mut lo = vec![0; self.dim()];
        let mut shape = vec![0; self.dim()];
        for a in 0..self.dim() {
            if a < d {
                lo[a] = 0;
                shape[a] = self.ext_shape[a];
            } else if a > d {
                lo[a] = off[a];
                shape[a] = self.owned_shape[a];
            }
        }
        shape[d] = m;
        lo[d] = match (upper, send) {
            (false, true) => off[d],
            (true, true) => off[d] + self.owned_shape[d] - m,
            (false, false) => off[d] - m,
            (true, false) => off[d] + self.owned_shape[d],
        };
        box_indices(&self.ext_shape, &lo, &shape)
    }
}

/// Flat row-major indices, in a grid of `outer` points per axis, of the box `lo .. lo +
/// shape` (in the box's own row-major order).
pub fn box_indices(outer: &[usize], lo: &[usize], shape: &[usize]) -> Vec<usize> {
    let dim = outer.len();
    let mut strides = vec![1usize; dim];
    for d in (0..dim.saturating_sub(1)).rev() {
        strides[d] = strides[d + 1] * outer[d + 1];
    }
    let total: usize = shape.iter().product();
    let mut out = Vec::with_capacity(total);
    let mut idx = vec![0usize; dim];
    for _ in 0..total {
        out.push((0..dim).map(|d| (lo[d] + idx[d]) * strides[d]).sum());
        for d in (0..dim).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

/// Fill the halos of every block's extended array from the others' owned points, in
/// process (not MPI) memory: the same slabs, in the same order, as the MPI exchange. For
/// tests of the decomposition and for reading off what a distributed run computes.
pub fn exchange_in_memory(blocks: &[Block], arrays: &mut [Vec<f64>]) {
    let rank_of = |coords: &[usize], dims: &[usize]| coords.iter().zip(dims).fold(0, |r, (c, n)| r * n + c);
    let dim = blocks[0].dim();
    for d in 0..dim {
        let mut moves = Vec::new();
        for (r, b) in blocks.iter().enumerate() {
            for upper in [false, true] {
                if !b.has_neighbour(d, upper) {
                    continue;
                }
                let mut nc = b.coords.clone();
                if upper {
                    nc[d] += 1;
                } else {
                    nc[d] -= 1;
                }
                let nr = rank_of(&nc, &b.dims);
                let data: Vec<f64> = b.slab(d, upper, true).iter().map(|&i| arrays[r][i]).collect();
                moves.push((nr, !upper, data));
            }
        }
        for (nr, from_upper, data) in moves {
            let idx = blocks[nr].slab(d, from_upper, false);
            assert_eq!(idx.len(), data.len(), "slab sizes of neighbours differ");
            for (i, v) in idx.into_iter().zip(data) {
                arrays[nr][i] = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_covers_every_point_once() {
        for n in [1, 7, 64, 65, 100] {
            for parts in 1..=n.min(9) {
                let mut next = 0;
                for p in 0..parts {
                    let (s, l) = split(n, parts, p);
                    assert_eq!(s, next);
                    assert!(l == n / parts || l == n / parts + 1);
                    next = s + l;
                }
                assert_eq!(next, n);
            }
        }
    }

    #[test]
    fn halos_hold_the_neighbours_values_in_2_and_3_d() {
        for (global, dims, m) in [
            (vec![17, 23], vec![2, 3], 3),
            (vec![9, 10, 11], vec![2, 2, 2], 2),
            (vec![40], vec![4], 5),
        ] {
            let dim = global.len();
            let total: usize = global.iter().product();
            let nproc: usize = dims.iter().product();
            let blocks: Vec<Block> = (0..nproc)
                .map(|r| {
                    let mut c = vec![0; dim];
                    let mut rem = r;
                    for d in (0..dim).rev() {
                        c[d] = rem % dims[d];
                        rem /= dims[d];
                    }
                    Block::new(&global, &dims, &c, m).unwrap()
                })
                .collect();
            // Owned boxes tile the grid.
            let mut seen = vec![0; total];
            for b in &blocks {
                for (_, g) in b.owned_indices() {
                    seen[g] += 1;
                }
            }
            assert!(seen.iter().all(|&s| s == 1));
            // Value of a global point = its flat index; halos start as NaN.
            let mut arrays: Vec<Vec<f64>> = blocks
                .iter()
                .map(|b| {
                    let mut a = vec![f64::NAN; b.ext_len()];
                    for (e, g) in b.owned_indices() {
                        a[e] = g as f64;
                    }
                    a
                })
                .collect();
            exchange_in_memory(&blocks, &mut arrays);
            for (b, a) in blocks.iter().zip(&arrays) {
                let all = box_indices(&b.global, &b.ext_lo, &b.ext_shape);
                for (e, g) in all.into_iter().enumerate() {
                    assert_eq!(a[e], g as f64, "block {:?}, extended index {e}", b.coords);
                }
            }
        }
    }

    #[test]
    fn too_many_processes_for_the_halo_are_refused() {
        let e = Block::new(&[10], &[4], &[0], 3).unwrap_err();
        assert!(e.contains("narrower than the halo"), "{e}");
    }
}
