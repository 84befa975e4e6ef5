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
//! Periodic axes are never split (the arrangement has one process along them): every
//! process holds the whole circle and its engine wraps around it, as one process does, so
//! no periodic neighbours are needed.
//!
//! Halos are filled in one round: every process sends to each of its up to 3ⁿ − 1
//! neighbours (diagonal ones included, for the corners) its owned points inside that
//! neighbour's extended box. Blocks are at least m wide, so a halo never reaches past the
//! nearest neighbour. While the messages travel, the owned points whose stencil window lies
//! inside the owned box ([`Block::interior_and_shell`]) can already be computed.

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

/// A grid that cannot be split as asked.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DecompositionError {
    /// A split axis leaves a process fewer points than the halo is wide.
    #[error(
        "axis {axis} has {points} points for {processes} processes: a block of {smallest} points is narrower than \
         the halo of m = {halo} points; use fewer processes or a finer grid"
    )]
    TooNarrow {
        /// The axis.
        axis: usize,
        /// Its points.
        points: usize,
        /// Processes along it.
        processes: usize,
        /// The smallest block's points.
        smallest: usize,
        /// The halo width m.
        halo: usize,
    },
    /// Every axis is periodic: there is no axis to split.
    #[error(
        "every axis is periodic, and a distributed run splits only zero axes (each process holds whole periodic \
         axes, its engine wrapping around them); run with one process, or with threads (--threads), instead of \
         mpirun -np {processes}"
    )]
    AllPeriodic {
        /// The processes asked for.
        processes: usize,
    },
    /// MPI gave no Cartesian communicator.
    #[error("MPI_Cart_create returned no communicator")]
    NoCommunicator,
}

impl Block {
    /// The box of the process at `coords` in an arrangement of `dims` processes over a grid
    /// of `global` points per axis, with halos of width `halo`. Refused when a split axis
    /// gives a process fewer than `halo` points (its neighbours' halos would reach past it)
    /// or none at all.
    pub fn new(global: &[usize], dims: &[usize], coords: &[usize], halo: usize) -> Result<Block, DecompositionError> {
        let dim = global.len();
        assert!(dim <= MAX_DIM && dims.len() == dim && coords.len() == dim);
        let (mut owned_lo, mut owned_shape, mut ext_lo, mut ext_shape) = (vec![], vec![], vec![], vec![]);
        for d in 0..dim {
            let smallest = global[d] / dims[d];
            if dims[d] > 1 && smallest < halo.max(1) {
                return Err(DecompositionError::TooNarrow {
                    axis: d,
                    points: global[d],
                    processes: dims[d],
                    smallest,
                    halo,
                });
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
}

pub use crate::grid::GridBox;

/// The intersection of two boxes, if not empty.
fn intersect(a: &GridBox, b: &GridBox) -> Option<GridBox> {
    let mut lo = Vec::with_capacity(a.0.len());
    let mut shape = Vec::with_capacity(a.0.len());
    for d in 0..a.0.len() {
        let l = a.0[d].max(b.0[d]);
        let h = (a.0[d] + a.1[d]).min(b.0[d] + b.1[d]);
        if l >= h {
            return None;
        }
        lo.push(l);
        shape.push(h - l);
    }
    Some((lo, shape))
}

/// One neighbour's share of the halo exchange.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Transfer {
    /// The neighbour's offset in the arrangement (each component −1, 0 or 1).
    pub direction: Vec<i64>,
    /// The neighbour's position in the arrangement.
    pub coords: Vec<usize>,
    /// Extended-box indices of what is sent: the owned points inside the neighbour's
    /// extended box, in that box's row-major order (the order the neighbour receives in).
    pub send: Vec<usize>,
    /// Extended-box indices of what is received: the neighbour's owned points inside this
    /// extended box.
    pub recv: Vec<usize>,
}

/// A message tag naming a direction (base-3 digits of direction + 1).
pub fn direction_tag(direction: &[i64]) -> i32 {
    direction.iter().fold(0i32, |t, &c| 3 * t + (c + 1) as i32)
}

impl Block {
    /// The owned box in global indices.
    pub fn owned_box(&self) -> GridBox {
        (self.owned_lo.clone(), self.owned_shape.clone())
    }

    /// The extended box in global indices.
    pub fn ext_box(&self) -> GridBox {
        (self.ext_lo.clone(), self.ext_shape.clone())
    }

    /// What this process exchanges with each neighbour (those whose boxes meet its extended
    /// box), in a fixed order.
    pub fn transfers(&self) -> Vec<Transfer> {
        let dim = self.dim();
        let mut out = Vec::new();
        for code in 0..3usize.pow(dim as u32) {
            let mut rem = code;
            let mut direction = vec![0i64; dim];
            for d in (0..dim).rev() {
                direction[d] = (rem % 3) as i64 - 1;
                rem /= 3;
            }
            if direction.iter().all(|&c| c == 0) {
                continue;
            }
            let coords: Option<Vec<usize>> = (0..dim)
                .map(|d| {
                    let c = self.coords[d] as i64 + direction[d];
                    (c >= 0 && c < self.dims[d] as i64).then_some(c as usize)
                })
                .collect();
            let Some(coords) = coords else { continue };
            let peer = Block::new(&self.global, &self.dims, &coords, self.halo).expect("the same arrangement");
            let local = |b: GridBox| box_indices(&self.ext_shape, &self.local(&b.0), &b.1);
            let send = intersect(&self.owned_box(), &peer.ext_box()).map(local);
            let recv = intersect(&self.ext_box(), &peer.owned_box()).map(local);
            if let (Some(send), Some(recv)) = (send, recv) {
                out.push(Transfer {
                    direction,
                    coords,
                    send,
                    recv,
                });
            }
        }
        out
    }

    /// A global multi-index relative to the extended box.
    fn local(&self, global: &[usize]) -> Vec<usize> {
        global.iter().zip(&self.ext_lo).map(|(g, e)| g - e).collect()
    }

    /// The owned points split into boxes (extended-box indices): the interior, whose
    /// stencil windows hold only owned points (or points outside the grid), computable
    /// before the halo arrives; and disjoint boxes covering the rest of the owned box.
    pub fn interior_and_shell(&self) -> (Vec<GridBox>, Vec<GridBox>) {
        let dim = self.dim();
        let off = self.owned_offset();
        let (mut olo, mut ohi, mut ilo, mut ihi) = (vec![0; dim], vec![0; dim], vec![0; dim], vec![0; dim]);
        for d in 0..dim {
            olo[d] = off[d];
            ohi[d] = off[d] + self.owned_shape[d];
            // Halo widths below and above (0 at the edge of the grid).
            let (below, above) = (off[d], self.ext_shape[d] - ohi[d]);
            ilo[d] = olo[d] + below;
            ihi[d] = ohi[d].saturating_sub(above).max(ilo[d]);
        }
        if (0..dim).any(|d| ilo[d] >= ihi[d]) {
            return (Vec::new(), vec![(olo, self.owned_shape.clone())]);
        }
        let interior = vec![(ilo.clone(), (0..dim).map(|d| ihi[d] - ilo[d]).collect())];
        let mut shell = Vec::new();
        for d in 0..dim {
            for (a, b) in [(olo[d], ilo[d]), (ihi[d], ohi[d])] {
                if a >= b {
                    continue;
                }
                let mut lo = vec![0; dim];
                let mut shape = vec![0; dim];
                for e in 0..dim {
                    let (l, h) = match e.cmp(&d) {
                        std::cmp::Ordering::Less => (ilo[e], ihi[e]),
                        std::cmp::Ordering::Equal => (a, b),
                        std::cmp::Ordering::Greater => (olo[e], ohi[e]),
                    };
                    lo[e] = l;
                    shape[e] = h - l;
                }
                shell.push((lo, shape));
            }
        }
        (interior, shell)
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
/// process (not MPI) memory: the same transfers as the MPI exchange. For tests of the
/// decomposition and for reading off what a distributed run computes.
pub fn exchange_in_memory(blocks: &[Block], arrays: &mut [Vec<f64>]) {
    let rank_of = |coords: &[usize], dims: &[usize]| coords.iter().zip(dims).fold(0, |r, (c, n)| r * n + c);
    let mut moves = Vec::new();
    for (r, b) in blocks.iter().enumerate() {
        for t in b.transfers() {
            let data: Vec<f64> = t.send.iter().map(|&i| arrays[r][i]).collect();
            let back: Vec<i64> = t.direction.iter().map(|c| -c).collect();
            moves.push((rank_of(&t.coords, &b.dims), back, data));
        }
    }
    // Every array is read before any is written, as with messages.
    for (nr, from, data) in moves {
        let t = blocks[nr]
            .transfers()
            .into_iter()
            .find(|t| t.direction == from)
            .expect("neighbourhood is symmetric");
        assert_eq!(t.recv.len(), data.len(), "the two sides disagree on a transfer's size");
        for (i, v) in t.recv.into_iter().zip(data) {
            arrays[nr][i] = v;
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
    fn interior_and_shell_tile_the_owned_box_and_the_interior_needs_no_halo() {
        for (global, dims, m) in [
            (vec![17, 23], vec![2, 3], 3),
            (vec![9, 10, 11], vec![2, 2, 2], 2),
            (vec![40], vec![4], 5),
            (vec![12, 12], vec![1, 1], 4),
            (vec![8, 30], vec![2, 1], 4),
        ] {
            let dim = global.len();
            let nproc: usize = dims.iter().product();
            for r in 0..nproc {
                let mut c = vec![0; dim];
                let mut rem = r;
                for d in (0..dim).rev() {
                    c[d] = rem % dims[d];
                    rem /= dims[d];
                }
                let b = Block::new(&global, &dims, &c, m).unwrap();
                let (interior, shell) = b.interior_and_shell();
                let mut count = vec![0; b.ext_len()];
                for (lo, shape) in interior.iter().chain(&shell) {
                    for i in box_indices(&b.ext_shape, lo, shape) {
                        count[i] += 1;
                    }
                }
                let mut owned = vec![false; b.ext_len()];
                for (e, _) in b.owned_indices() {
                    owned[e] = true;
                }
                for i in 0..b.ext_len() {
                    assert_eq!(
                        count[i], owned[i] as usize,
                        "{global:?} {dims:?} block {c:?}: point {i}"
                    );
                }
                // Every interior point's window (m on each axis) is owned or off the grid.
                for (lo, shape) in &interior {
                    for d in 0..dim {
                        let g_lo = b.ext_lo[d] + lo[d];
                        let g_hi = g_lo + shape[d];
                        let o_lo = b.owned_lo[d];
                        let o_hi = o_lo + b.owned_shape[d];
                        assert!(g_lo >= o_lo + m || o_lo == 0, "{global:?} {dims:?} {c:?} axis {d}");
                        assert!(
                            g_hi + m <= o_hi || o_hi == global[d],
                            "{global:?} {dims:?} {c:?} axis {d}"
                        );
                    }
                }
                // The interior is as large as that allows.
                let want: usize = (0..dim)
                    .map(|d| {
                        let below = if b.owned_lo[d] == 0 { 0 } else { m };
                        let above = if b.owned_lo[d] + b.owned_shape[d] == global[d] {
                            0
                        } else {
                            m
                        };
                        b.owned_shape[d].saturating_sub(below + above)
                    })
                    .product();
                let got: usize = interior.iter().map(|(_, s)| s.iter().product::<usize>()).sum();
                assert_eq!(got, want, "{global:?} {dims:?} block {c:?}");
            }
        }
    }

    #[test]
    fn direction_tags_are_distinct() {
        let mut seen = std::collections::HashSet::new();
        for a in -1..=1 {
            for b in -1..=1 {
                for c in -1..=1 {
                    assert!(seen.insert(direction_tag(&[a, b, c])));
                }
            }
        }
    }

    #[test]
    fn too_many_processes_for_the_halo_are_refused() {
        let e = Block::new(&[10], &[4], &[0], 3).unwrap_err();
        assert!(e.to_string().contains("narrower than the halo"), "{e}");
    }
}
