//! Direct convolution: for every output point, a sum over the stencil's (k, −k) pairs; in
//! 2-D, over its input rows instead, two output rows at a time ([`rows`]).
//!
//! The state is copied into a padded array (halo of m points on every axis) so the inner
//! loops never test bounds. On a zero axis the halo stays zero; on a periodic axis it holds
//! copies of the points at the other end (wrapped index ranges), refreshed on every call. Outputs are processed in short blocks along the last
//! (contiguous) axis with all accumulators of a block held in registers; the block loop
//! runs over the pairs, so each pair costs two contiguous loads per block and the loads
//! vectorise. On x86-64 with AVX2+FMA (detected at run time) the same code is compiled
//! with fused multiply-adds, and with AVX-512 (F, DQ, VL) for 512-bit vectors and longer
//! blocks ([`DirectIsa`]). The AVX2 and AVX-512 builds perform the same fused operations
//! on every output in the same order, so their results are bitwise equal (tested).
//!
//! In up to three dimensions only the requested components are accumulated: each request
//! (the value, and which gradient axes) has its own block loop, with the gradient weights
//! of the requested axes packed together; in more, every component is and only the
//! requested ones are stored.
//!
//! Every output is computed by the same sequence of operations whatever the block and
//! thread decomposition and whichever other components are computed with it, so results
//! are bitwise reproducible across thread counts and requests.

mod rows;

use super::{ConvolutionEngine, Done, Needs, OutPtr, Source, Stencil, Stored};
use crate::grid::{Grid, GridBox, MAX_DIM};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

/// Relative size below which inputs count as zero for the empty-window skip (2⁻⁶⁰ ≈ 8.7e-19).
pub const SKIP_THRESHOLD: f64 = 8.673617379884035e-19;

/// Outputs per parallel work item along the last axis (default; [`DirectEngine::set_segment`]).
const SEGMENT: usize = 512;

/// At most this many packed gradient weights (pairs × needed axes) are kept for a request
/// that needs only some axes (32 MiB); beyond it every component is computed.
const PACKED_LIMIT: usize = 1 << 22;

/// In 2-D, the smallest half-width m that takes the row loop ([`rows`]); narrower stencils
/// keep the pair loop. The row loop's set-up per input row costs more than its shared loads
/// save on short rows. On a Zen 5 host (`cargo run --release --example segment_tuning -- 5
/// all|grad avx512|avx2`, 513² points, segment 512), row loop against pair loop, ms:
///
/// | m | every component, AVX-512 | gradient, AVX-512 | every component, AVX2 | gradient, AVX2 |
/// |---|---|---|---|---|
/// | 4 | 0.56 / 0.57 | 0.46 / 0.51 | 0.90 / 0.69 | 0.71 / 0.59 |
/// | 5 | 0.68 / 0.74 | 0.55 / 0.64 | 1.12 / 0.90 | 0.88 / 0.78 |
/// | 8 | 1.21 / 1.67 | 0.95 / 1.29 | 2.35 / 1.91 | 1.57 / 1.67 |
///
/// and at m = 2, with every component, 1.19x (AVX-512) and 1.73x (AVX2) the pair loop's time
/// (`cargo bench --bench rhs -- engines/2d/direct`). The threshold follows the AVX-512 figures.
/// The AVX2 column with every component is that of blocks of 8; the written-out blocks of 12
/// (`rows::block_all_12_avx2`) since take, against the pair loop in the same run (three
/// interleaved rounds, a busier hour), 1.14 / 1.12 ms at m = 4, 1.50 / 1.39 at m = 5, 2.98 /
/// 2.94 at m = 8 and 10.25 / 10.18 at m = 16: 1–8 % slower, where blocks of 8 were 23–30 %.
/// The choice depends on the stencil only, never on the instruction set, so every host
/// computes the same bits.
const ROWS_MIN_HALF_WIDTH: usize = 5;

/// Values per parallel piece when copying the input into the padded array.
const FILL_CHUNK: usize = 8192;

/// The direct convolution engine.
#[derive(Debug)]
pub struct DirectEngine {
    dim: usize,
    shape: Vec<usize>,
    len: usize,
    m: usize,
    padded: Vec<f64>,
    pstrides: Vec<usize>,
    center: f64,
    /// Flat offset of each pair in the padded array.
    offs: Vec<isize>,
    /// The largest |offset| (0 without pairs).
    reach: usize,
    w: Vec<f64>,
    /// Gradient weights, `dim` per pair.
    g: Vec<f64>,
    /// Gradient weights of some axes only, packed per pair: (the axes, the weights), one per
    /// distinct request that needs fewer than every axis.
    packed: Vec<(Vec<usize>, Vec<f64>)>,
    /// In 2-D, the weights by input row for the loop of [`rows`] (`None`: the pair loop).
    rows2: Option<rows::RowTerms>,
    isa: DirectIsa,
    /// Outputs per work item along the last axis.
    segment: usize,
    /// Skip segments whose whole stencil window is zero (their outputs are zero).
    skip_empty: bool,
    /// What the skip threshold is relative to (`None`: max|ρ_i| of the input).
    skip_scale: Option<f64>,
    /// Per padded row (all axes but the last): the padded columns [first, end) that may hold
    /// non-zero values (first ≥ end: the row is zero).
    row_nonzero: Vec<(u32, u32)>,
    /// Strides of the padded rows (the padded strides divided by the last padded length).
    row_strides: Vec<usize>,
    /// Padded row index of each grid line.
    line_rows: Vec<usize>,
    /// Padded flat index of each grid line's first point.
    line_bases: Vec<usize>,
    /// Scratch of the input copy: max|v| of each piece (a line, or a piece of a long single
    /// line), and each line's range before it goes to its row.
    piece_max: Vec<f64>,
    line_ranges: Vec<(u32, u32)>,
    /// Per grid line: whether its padded row holds +0 everywhere because the last copy
    /// wrote it from a source that knew it zero ([`Source::known_zero`]); such a row is
    /// neither written again nor scanned while the source still knows it zero.
    line_zero: Vec<bool>,
    /// Axes whose halo holds the other end's points.
    periodic: Vec<bool>,
    /// Output sets offered by `set_output_sets`: work items (line, first column, length).
    output_sets: Vec<Vec<(usize, usize, usize)>>,
    /// The selected set (`None`: every output).
    active: Option<usize>,
    /// Whether the caller keeps its output buffers ([`ConvolutionEngine::keep_outputs`]).
    keeps_outputs: bool,
    /// Whether `done` is the only reader of the outputs ([`ConvolutionEngine::hand_on_only`]).
    hand_on_only: bool,
    /// With kept outputs: what the values buffer holds outside the computed columns.
    written_v: Record,
    /// With kept outputs: what the gradient buffer holds outside the computed columns.
    written_g: Record,
}

/// A record entry claiming nothing: every column may hold anything.
const UNKNOWN: u64 = (u32::MAX as u64) << 32;

/// What a record of written outputs is about: the output buffer (its address and length)
/// and which of its components were written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct OutputKey {
    buffer: (usize, usize),
    components: u32,
}

impl OutputKey {
    fn of(buffer: &[f64], components: u32) -> Self {
        OutputKey {
            buffer: (buffer.as_ptr() as usize, buffer.len()),
            components,
        }
    }
}

/// With kept outputs: per work item (line × segment), the columns [a, b) it computed at the
/// last call that wrote the buffer of `key`, packed as `a | b << 32`; the item's other
/// outputs hold zeros there. [`UNKNOWN`] where nothing is known.
#[derive(Debug, Default)]
struct Record {
    entries: Vec<AtomicU64>,
    /// The buffer described (`None`: no record).
    key: Option<OutputKey>,
}

impl Record {
    /// Keep the record for a call writing `key` over `items` items, or start a new one.
    fn check(&mut self, key: OutputKey, items: usize) {
        if self.key == Some(key) && self.entries.len() == items {
            return;
        }
        self.entries.clear();
        self.entries.resize_with(items, || AtomicU64::new(UNKNOWN));
        self.key = Some(key);
    }
}

impl DirectEngine {
    /// An engine for `stencil` on `grid`.
    pub fn new(grid: &Grid, stencil: &Stencil) -> Self {
        assert_eq!(grid.dim(), stencil.dim());
        let dim = grid.dim();
        let m = stencil.half_width();
        for d in (0..dim).filter(|&d| grid.periodic(d)) {
            assert!(
                2 * m < grid.shape()[d],
                "periodic axis {d}: the stencil (2m + 1 = {}) wraps onto itself on {} points",
                2 * m + 1,
                grid.shape()[d]
            );
        }
        let pshape: Vec<usize> = grid.shape().iter().map(|s| s + 2 * m).collect();
        let mut pstrides = vec![1usize; dim];
        for d in (0..dim.saturating_sub(1)).rev() {
            pstrides[d] = pstrides[d + 1] * pshape[d + 1];
        }
        let plen: usize = pshape.iter().product();
        let mut offs: Vec<isize> = Vec::with_capacity(stencil.pairs());
        let mut w = Vec::with_capacity(stencil.pairs());
        let mut g = Vec::with_capacity(stencil.pairs() * dim);
        for p in 0..stencil.pairs() {
            let k = stencil.offset(p);
            offs.push(k.iter().zip(&pstrides).map(|(&kd, &s)| kd as isize * s as isize).sum());
            w.push(stencil.value_weight(p));
            g.extend_from_slice(stencil.grad_weight(p));
        }
        let plast = pshape[dim - 1];
        let rows = plen / plast;
        let row_strides: Vec<usize> = pstrides[..dim - 1].iter().map(|s| s / plast).collect();
        let shape = grid.shape().to_vec();
        let lines = grid.len() / shape[dim - 1];
        let line_rows = (0..lines)
            .map(|line| {
                let mut rem = line;
                let mut r = 0;
                for d in (0..dim - 1).rev() {
                    r += (rem % shape[d] + m) * row_strides[d];
                    rem /= shape[d];
                }
                r
            })
            .collect();
        let pieces = lines.max(shape[dim - 1].div_ceil(FILL_CHUNK));
        // Radial kernels give the symmetric weights the 2-D row loop needs.
        let rows2 = (dim == 2 && m >= ROWS_MIN_HALF_WIDTH)
            .then(|| {
                let offsets: Vec<[i64; 2]> = (0..stencil.pairs())
                    .map(|p| [stencil.offset(p)[0], stencil.offset(p)[1]])
                    .collect();
                rows::RowTerms::new(m, &offsets, &w, &g, stencil.center())
            })
            .flatten();
        let mut engine = DirectEngine {
            dim,
            shape,
            len: grid.len(),
            m,
            padded: vec![0.0; plen],
            pstrides,
            center: stencil.center(),
            reach: offs.iter().map(|o| o.unsigned_abs()).max().unwrap_or(0),
            offs,
            w,
            rows2,
            g,
            packed: Vec::new(),
            isa: DirectIsa::detect(),
            segment: SEGMENT,
            skip_empty: true,
            skip_scale: None,
            row_nonzero: vec![(0, 0); rows],
            row_strides,
            line_rows,
            line_bases: Vec::new(),
            piece_max: vec![0.0; pieces],
            line_ranges: vec![(0, 0); lines],
            line_zero: vec![false; lines],
            periodic: (0..dim).map(|d| grid.periodic(d)).collect(),
            output_sets: Vec::new(),
            active: None,
            keeps_outputs: false,
            hand_on_only: false,
            written_v: Record::default(),
            written_g: Record::default(),
        };
        engine.line_bases = (0..lines).map(|l| engine.line_base(l)).collect();
        engine
    }

    /// Work items (line, first column, length) covering the outputs of `boxes`.
    fn items_of(&self, boxes: &[GridBox]) -> Vec<(usize, usize, usize)> {
        let dim = self.dim;
        let mut items = Vec::new();
        for (lo, shape) in boxes {
            assert!(
                (0..dim).all(|d| lo[d] + shape[d] <= self.shape[d]),
                "output box outside the grid"
            );
            if shape.contains(&0) {
                continue;
            }
            let lines: usize = shape[..dim - 1].iter().product();
            for l in 0..lines {
                // Multi-index of the line inside the box, then its flat line number.
                let mut rem = l;
                let mut idx = [0usize; MAX_DIM];
                for d in (0..dim - 1).rev() {
                    idx[d] = lo[d] + rem % shape[d];
                    rem /= shape[d];
                }
                let line = (0..dim - 1).fold(0, |acc, d| acc * self.shape[d] + idx[d]);
                let (c0, c1) = (lo[dim - 1], lo[dim - 1] + shape[dim - 1]);
                let mut j = c0;
                while j < c1 {
                    let len = self.segment.min(c1 - j);
                    items.push((line, j, len));
                    j += len;
                }
            }
        }
        items
    }

    /// The outputs `j0 .. j0 + len` of `line` that may be non-zero, as a sub-range
    /// `[a, b)` of `j0 .. j0 + len` (a ≥ b: every input they read is zero). An output j
    /// reads the padded columns `[j, j + 2m]` of the rows in its window; it is kept if one
    /// of those rows has a non-zero range `[f, e)` meeting them, i.e. if `f − 2m ≤ j < e`.
    fn live_range(&self, line: usize, j0: usize, len: usize) -> (usize, usize) {
        let m = self.m as isize;
        let nd = self.dim - 1;
        let (mut lo, mut hi) = (usize::MAX, 0usize);
        // The rows of the window: offsets −m … m along each of the first dim − 1 axes, the
        // last of them innermost (an odometer over the others; no divisions).
        let inner = if nd > 0 { self.row_strides[nd - 1] as isize } else { 0 };
        let reach = if nd > 0 { m } else { 0 };
        let outer_axes = nd.saturating_sub(1);
        let mut delta = [-m; MAX_DIM];
        loop {
            let outer: isize = (0..outer_axes).map(|d| delta[d] * self.row_strides[d] as isize).sum();
            let mid = self.line_rows[line] as isize + outer;
            for c in -reach..=reach {
                let (f, e) = self.row_nonzero[(mid + c * inner) as usize];
                if f < e {
                    lo = lo.min((f as usize).saturating_sub(2 * self.m));
                    hi = hi.max(e as usize);
                }
            }
            // The next offsets of the outer axes, or done.
            let Some(d) = (0..outer_axes).rev().find(|&d| delta[d] < m) else {
                break;
            };
            delta[d] += 1;
            delta[d + 1..outer_axes].fill(-m);
        }
        (lo.max(j0), hi.min(j0 + len))
    }

    /// Use (or not) the FMA code path (the widest this CPU has); for tests that compare.
    pub fn set_fma(&mut self, on: bool) {
        self.isa = if on { DirectIsa::detect() } else { DirectIsa::Scalar };
    }

    /// Use the code path `isa` if this CPU runs it (else the next narrower one); returns the
    /// one chosen. For tests and benchmarks.
    pub fn set_isa(&mut self, isa: DirectIsa) -> DirectIsa {
        let best = DirectIsa::detect();
        self.isa = if isa > best { best } else { isa };
        self.isa
    }

    /// The code path in use.
    pub fn isa(&self) -> DirectIsa {
        self.isa
    }

    /// Outputs per work item along the last axis (at least 1; default 512). Results do not
    /// depend on it (every output's operations are the same); for tuning benchmarks. Output
    /// sets offered before keep their items.
    pub fn set_segment(&mut self, segment: usize) {
        self.segment = segment.max(1);
        self.written_v.key = None;
        self.written_g.key = None;
    }

    /// Work items per line (the record of written outputs has one entry per item).
    fn segments_per_line(&self) -> usize {
        self.shape.last().unwrap().div_ceil(self.segment)
    }

    fn fill_padded(&mut self, src: &dyn Source) {
        assert_eq!(src.len(), self.len);
        let last = *self.shape.last().unwrap();
        let lines = self.len / last;
        let m = self.m;
        let bases = &self.line_bases;
        let padded = OutPtr(self.padded.as_mut_ptr());
        let plen = self.padded.len();
        // The padded row of `line`'s points, columns m .. m + last.
        let row = |line: usize| {
            let b = bases[line];
            assert!(b + last <= plen);
            // SAFETY: lines occupy disjoint ranges [b, b + last) of the padded array
            // (different rows), inside its length (asserted); in each pass below every line
            // is taken by one work item, and the passes run one after the other.
            unsafe { std::slice::from_raw_parts_mut(padded.get().add(b), last) }
        };
        // Pass 1: the source's values into the padded rows, and max|v| of each piece: a
        // line, or for a long single line a piece of it, so no thread waits on a serial
        // copy. The halo is always zero here.
        let long = lines == 1 && last > 2 * FILL_CHUNK;
        // max|v| in the widest vectors the engine uses (the same value: a maximum does not
        // depend on the order it is taken in).
        let isa = self.isa;
        let piece_max = |d: &[f64]| -> f64 {
            #[cfg(target_arch = "x86_64")]
            match isa {
                // SAFETY: `isa` names only instruction sets `DirectIsa::detect` found.
                DirectIsa::Avx512 => return unsafe { max_abs_avx512(d) },
                DirectIsa::Avx2 => return unsafe { max_abs_avx2(d) },
                DirectIsa::Scalar => {}
            }
            let _ = isa;
            crate::scan::max_abs(d)
        };
        let maxima = if long {
            let maxima = &mut self.piece_max[..last.div_ceil(FILL_CHUNK)];
            row(0)
                .par_chunks_mut(FILL_CHUNK)
                .zip(maxima.par_iter_mut())
                .enumerate()
                .for_each(|(k, (d, mx))| {
                    src.write_into(k * FILL_CHUNK, d);
                    *mx = piece_max(d);
                });
            &self.piece_max[..last.div_ceil(FILL_CHUNK)]
        } else {
            self.piece_max[..lines]
                .par_iter_mut()
                .zip(self.line_zero.par_iter_mut())
                .with_min_len((FILL_CHUNK / last).max(1))
                .enumerate()
                .for_each(|(line, (mx, was_zero))| {
                    // A row the source knows zero, and that holds +0 from the last copy
                    // already, would be written with the same +0s: left as it is.
                    let zero = src.known_zero(line * last, last);
                    if zero && *was_zero {
                        *mx = 0.0;
                        return;
                    }
                    let d = row(line);
                    src.write_into(line * last, d);
                    *mx = piece_max(d);
                    *was_zero = zero;
                });
            &self.piece_max[..lines]
        };
        // Inputs below τ·max|ρ| count as zero for the skip: the scheme spreads its support by
        // one stencil radius per stage, leaving values that fall off super-exponentially
        // (1e-40 and less a few radii out); a skipped output then differs from the computed
        // one by at most τ·max|ρ|·Σ|w|.
        let max = self
            .skip_scale
            .unwrap_or_else(|| maxima.iter().copied().fold(0.0, f64::max));
        let tiny = SKIP_THRESHOLD * max;
        // Pass 2: each line's range of values above τ·max, in padded columns. A piece whose
        // maximum is not above it has none; elsewhere the search stops at the first (last)
        // such value, so it reads little of a line that is non-zero at its ends.
        use crate::scan::{first_above, last_above};
        let range = |first: Option<usize>, last: Option<usize>| match (first, last) {
            (Some(f), Some(l)) => ((f + m) as u32, (l + 1 + m) as u32),
            _ => (0, 0),
        };
        if long {
            let line = row(0);
            let first_at = maxima.iter().position(|&p| p > tiny).map(|k| {
                let at = k * FILL_CHUNK;
                at + first_above(&line[at..], tiny).expect("the piece's maximum is above τ·max")
            });
            let last_at = maxima.iter().rposition(|&p| p > tiny).map(|k| {
                let at = k * FILL_CHUNK;
                let end = (at + FILL_CHUNK).min(line.len());
                at + last_above(&line[at..end], tiny).expect("the piece's maximum is above τ·max")
            });
            self.row_nonzero[self.line_rows[0]] = range(first_at, last_at);
        } else {
            self.line_ranges
                .par_iter_mut()
                .with_min_len((FILL_CHUNK / last).max(1))
                .zip(maxima.par_iter())
                .enumerate()
                .for_each(|(line, (r, &mx))| {
                    *r = if mx > tiny {
                        let d = row(line);
                        range(first_above(d, tiny), last_above(d, tiny))
                    } else {
                        (0, 0)
                    };
                });
            for (&row, &r) in self.line_rows.iter().zip(&self.line_ranges) {
                self.row_nonzero[row] = r;
            }
        }
        if self.periodic.contains(&true) {
            self.wrap_halos();
        }
    }

    /// Fill the halo of every periodic axis with the points at the axis's other end, and
    /// the non-zero ranges of the rows that fill touches. Axes are done in order, each copying
    /// whole slabs (halos of the earlier axes included), so the corners of two periodic axes
    /// receive the diagonal neighbour's points.
    fn wrap_halos(&mut self) {
        let dim = self.dim;
        let m = self.m;
        if m == 0 {
            return;
        }
        for d in (0..dim).filter(|&d| self.periodic[d]) {
            let n = self.shape[d];
            let plen = n + 2 * m;
            let inner = self.pstrides[d];
            let outer: usize = self.shape[..d].iter().map(|s| s + 2 * m).product();
            // Padded index a of the halo reads padded index a + n (left) or a − n (right).
            let pairs = || {
                (0..m)
                    .map(move |a| (a, a + n))
                    .chain((n + m..n + 2 * m).map(move |a| (a, a - n)))
            };
            for o in 0..outer {
                let base = o * plen * inner;
                for (dst, src) in pairs() {
                    self.padded
                        .copy_within(base + src * inner..base + (src + 1) * inner, base + dst * inner);
                }
            }
            if d < dim - 1 {
                // The copied slabs are whole rows: their ranges travel with them.
                let rs = self.row_strides[d];
                for o in 0..outer {
                    let base = o * plen * rs;
                    for (dst, src) in pairs() {
                        self.row_nonzero
                            .copy_within(base + src * rs..base + (src + 1) * rs, base + dst * rs);
                    }
                }
            } else {
                // Along a row: the left halo holds columns [n, n + m) and the right one
                // [m, 2m); widen each row's range to cover the copies of its non-zero part.
                // A support straddling the seam gives one range over nearly the whole row
                // (the skip is then conservative there, never wrong).
                for r in self.row_nonzero.iter_mut() {
                    let (f, e) = (r.0 as usize, r.1 as usize);
                    if f >= e {
                        continue;
                    }
                    let mut nf = f;
                    let mut ne = e;
                    if e > n {
                        nf = nf.min(f.max(n) - n);
                    }
                    if f < 2 * m {
                        ne = ne.max(e.min(2 * m) + n);
                    }
                    *r = (nf as u32, ne as u32);
                }
            }
        }
    }

    /// Padded flat index of the first output point of `line` (all axes but the last fixed).
    fn line_base(&self, line: usize) -> usize {
        let mut rem = line;
        let mut base = self.m; // last axis starts after its halo
        for d in (0..self.dim - 1).rev() {
            let i = rem % self.shape[d];
            rem /= self.shape[d];
            base += (i + self.m) * self.pstrides[d];
        }
        base
    }
}

/// The instruction sets the convolution loops are compiled for, narrowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum DirectIsa {
    /// The build target's instructions, separate multiplies and adds.
    Scalar,
    /// AVX2 with fused multiply-adds (256-bit vectors).
    Avx2,
    /// AVX-512 F/DQ/VL with fused multiply-adds (512-bit vectors).
    Avx512,
}

impl DirectIsa {
    /// The widest set this CPU runs.
    pub fn detect() -> DirectIsa {
        #[cfg(target_arch = "x86_64")]
        {
            if fma_available()
                && std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512dq")
                && std::is_x86_feature_detected!("avx512vl")
            {
                return DirectIsa::Avx512;
            }
        }
        if fma_available() {
            DirectIsa::Avx2
        } else {
            DirectIsa::Scalar
        }
    }
}

/// Whether the AVX2+FMA path can run on this CPU.
pub fn fma_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Multiply-add, fused when `FMA`.
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// Accumulate one block of `B` consecutive outputs starting at padded index `base`: the
/// value (when `V`) and `NG` gradient components, whose weights `g` holds `NG` per pair.
/// Components not computed cost nothing; each computed one takes the same operations in
/// the same order whichever others are computed with it.
///
/// # Safety
/// Every window must lie in `p`: `base ≥ |off|` and `base + |off| + B ≤ p.len()` for every
/// offset, and `g` must hold `NG` weights per pair.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn block<const V: bool, const NG: usize, const B: usize, const FMA: bool>(
    p: &[f64],
    base: usize,
    center: f64,
    offs: &[isize],
    w: &[f64],
    g: &[f64],
    outv: &mut [f64; B],
    outg: &mut [[f64; B]; NG],
) {
    if V {
        let c = &p[base..base + B];
        for l in 0..B {
            outv[l] = center * c[l];
        }
    }
    for gd in outg.iter_mut() {
        *gd = [0.0; B];
    }
    let pp = p.as_ptr();
    for (pi, (&off, &wk)) in offs.iter().zip(w).enumerate() {
        // SAFETY: both windows lie in p, and g has NG weights per pair (the caller's promise).
        let (lo, hi) = unsafe { (pp.offset(base as isize - off), pp.offset(base as isize + off)) };
        let gk = unsafe { g.get_unchecked(pi * NG..pi * NG + NG) };
        for l in 0..B {
            // SAFETY: l < B, inside both windows.
            let (a, b) = unsafe { (*lo.add(l), *hi.add(l)) };
            if V {
                outv[l] = madd::<FMA>(wk, a + b, outv[l]);
            }
            for d in 0..NG {
                outg[d][l] = madd::<FMA>(gk[d], a - b, outg[d][l]);
            }
        }
    }
}

/// What one call computes: whether the value, and which gradient components, with the
/// gradient weights packed for them.
struct Selection<'a> {
    /// Compute \[ρ\] (when the variant computes values) and write it.
    write_values: bool,
    /// The gradient weights, `NG` per pair, component k for axis `axes[k]`.
    g: &'a [f64],
    /// The output axis of each computed gradient component (`None`: computed, not written;
    /// only in the variant that computes every component).
    axes: [Option<usize>; MAX_DIM],
}

/// Process one segment of a line: `len` outputs starting at padded index `base`, writing
/// output index `out0` onwards. `D` is the grid's dimension.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn segment<const D: usize, const V: bool, const NG: usize, const B: usize, const FMA: bool>(
    e: &DirectEngine,
    sel: &Selection<'_>,
    base: usize,
    len: usize,
    out0: usize,
    vals: OutPtr,
    grads: OutPtr,
) {
    let n = e.len;
    let mut j = 0;
    let mut bv = [0.0; B];
    let mut bg = [[0.0; B]; NG];
    let mut qv = [0.0; 4];
    let mut qg = [[0.0; 4]; NG];
    let mut sv = [0.0; 1];
    let mut sg = [[0.0; 1]; NG];
    let want_v = V && sel.write_values;
    // Every window of the segment's outputs lies in the padded array (its halo is as wide
    // as the stencil), and the gradient weights are NG per pair: `block`'s promise.
    assert!(base >= e.reach && base + len + e.reach <= e.padded.len());
    assert!(sel.g.len() == e.offs.len() * NG && e.w.len() == e.offs.len());
    assert!(sel.axes[..NG].iter().all(|a| a.is_none_or(|a| a < D)));
    while j < len {
        // Blocks of B, then of 4 (one 256-bit vector) for the rest, then single outputs.
        let width = if j + B <= len {
            B
        } else if B > 4 && j + 4 <= len {
            4
        } else {
            1
        };
        // SAFETY: asserted above for outputs base .. base + len, which contain this block.
        unsafe {
            let (p, c, o, w, g) = (&e.padded, e.center, &e.offs, &e.w, sel.g);
            match width {
                1 => block::<V, NG, 1, FMA>(p, base + j, c, o, w, g, &mut sv, &mut sg),
                4 if B > 4 => block::<V, NG, 4, FMA>(p, base + j, c, o, w, g, &mut qv, &mut qg),
                _ => block::<V, NG, B, FMA>(p, base + j, c, o, w, g, &mut bv, &mut bg),
            }
        }
        // SAFETY: indices out0 + j .. out0 + j + width belong to this segment only, and
        // segments are disjoint; buffers have length n and dim·n (checked in `apply`), and
        // every written axis is below D (asserted).
        // In 1-D, copies of a fixed length in each branch, so that they compile to vector
        // stores rather than calls to memcpy (1.4x the speed at m = 31 on an AVX2 host); in
        // 2-D and 3-D that made the block loop itself twice as slow, so there the copies are
        // of the block's width.
        if D > 1 {
            let (ov, og): (&[f64], [&[f64]; NG]) = match width {
                1 => (&sv, std::array::from_fn(|k| &sg[k][..])),
                4 if B > 4 => (&qv, std::array::from_fn(|k| &qg[k][..])),
                _ => (&bv, std::array::from_fn(|k| &bg[k][..])),
            };
            unsafe {
                if want_v {
                    std::slice::from_raw_parts_mut(vals.0.add(out0 + j), width).copy_from_slice(ov);
                }
                for (axis, out) in sel.axes.iter().zip(og) {
                    if let Some(d) = *axis {
                        std::slice::from_raw_parts_mut(grads.0.add(d * n + out0 + j), width).copy_from_slice(out);
                    }
                }
            }
            j += width;
            continue;
        }
        unsafe {
            if want_v {
                match width {
                    1 => *vals.0.add(out0 + j) = sv[0],
                    4 if B > 4 => std::slice::from_raw_parts_mut(vals.0.add(out0 + j), 4).copy_from_slice(&qv),
                    _ => std::slice::from_raw_parts_mut(vals.0.add(out0 + j), B).copy_from_slice(&bv),
                }
            }
            for k in 0..NG {
                if let Some(d) = sel.axes[k] {
                    let at = grads.0.add(d * n + out0 + j);
                    match width {
                        1 => *at = sg[k][0],
                        4 if B > 4 => std::slice::from_raw_parts_mut(at, 4).copy_from_slice(&qg[k]),
                        _ => std::slice::from_raw_parts_mut(at, B).copy_from_slice(&bg[k]),
                    }
                }
            }
        }
        j += width;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn segment_avx2<const D: usize, const V: bool, const NG: usize, const B: usize>(
    e: &DirectEngine,
    sel: &Selection<'_>,
    base: usize,
    len: usize,
    out0: usize,
    vals: OutPtr,
    grads: OutPtr,
) {
    segment::<D, V, NG, B, true>(e, sel, base, len, out0, vals, grads)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn segment_avx512<const D: usize, const V: bool, const NG: usize, const B: usize>(
    e: &DirectEngine,
    sel: &Selection<'_>,
    base: usize,
    len: usize,
    out0: usize,
    vals: OutPtr,
    grads: OutPtr,
) {
    segment::<D, V, NG, B, true>(e, sel, base, len, out0, vals, grads)
}

/// [`crate::scan::max_abs`] compiled for AVX-512.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
unsafe fn max_abs_avx512(s: &[f64]) -> f64 {
    crate::scan::max_abs(s)
}

/// [`crate::scan::max_abs`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn max_abs_avx2(s: &[f64]) -> f64 {
    crate::scan::max_abs(s)
}

/// The row loop compiled for an instruction set: `$name` with `$features` enabled (`$x`:
/// with [`rows::segment`]'s written-out AVX2 block, for a set that includes AVX2 and FMA).
macro_rules! rows_for_isa {
    ($name:ident, $features:literal, $x:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        unsafe fn $name<const V: bool, const G0: bool, const G1: bool, const R: usize, const B: usize>(
            p: &[f64],
            stride: usize,
            t: &rows::RowTerms,
            base: usize,
            len: usize,
            over: bool,
            o: rows::Outputs,
        ) {
            unsafe { rows::segment::<V, G0, G1, R, B, true, $x>(p, stride, t, base, len, over, o) }
        }
    };
}
rows_for_isa!(rows_avx2, "avx2,fma", true);
rows_for_isa!(rows_avx512, "avx512f,avx512dq,avx512vl,avx2,fma", false);

impl DirectEngine {
    /// The 2-D row loop ([`rows`]) for the request (value `V`, ∂₀ `G0`, ∂₁ `G1`): blocks of
    /// `BZ` outputs with AVX-512, `BY` with AVX2, and pairs of rows where the instruction
    /// set has the registers for them (`PAIR2`: with AVX2 too). Work items are a pair of
    /// lines (or one) × a segment; every output's operations are the same either way.
    #[allow(clippy::too_many_arguments)]
    fn run_rows<const V: bool, const G0: bool, const G1: bool, const BZ: usize, const BY: usize, const PAIR2: bool>(
        &self,
        t: &rows::RowTerms,
        needs: &Needs,
        vals: OutPtr,
        grads: OutPtr,
        done: Option<&Done<'_>>,
        scratch: bool,
    ) {
        assert_eq!(self.dim, 2);
        let (lines, last) = (self.shape[0], self.shape[1]);
        let seg = self.segment;
        let nseg = self.segments_per_line();
        let record_v = (needs.values && self.written_v.key.is_some()).then_some(&self.written_v.entries[..]);
        let record_g =
            (needs.grad.contains(&true) && self.written_g.key.is_some()).then_some(&self.written_g.entries[..]);
        let pair = match self.isa {
            DirectIsa::Avx512 => true,
            DirectIsa::Avx2 => PAIR2,
            DirectIsa::Scalar => false,
        };
        let group = if pair { 2 } else { 1 };
        let stride = self.pstrides[0];
        let isa = self.isa;
        // The buffers, or (with `scratch`) an item's own scratch of two rows of a segment.
        let buffers = RowDest {
            vals,
            grads,
            comp: self.len,
            line: last,
            first: 0,
            j0: 0,
        };
        // Rows line .. line + r, columns [a, b).
        let kernel = |d: RowDest, r: usize, line: usize, a: usize, b: usize| {
            if a >= b {
                return;
            }
            let (base, len) = (self.line_bases[line] + a, b - a);
            let m = t.m;
            // The inputs the loop reads lie in the padded array, and the outputs in the
            // buffers (lengths checked in `dispatch`) or in the item's scratch (two rows of
            // a segment each): `rows::segment`'s promise.
            let end = base + (r - 1 + m) * stride + m + len;
            assert!(base >= m * stride + m && end <= self.padded.len());
            // Room for a last block of 8 read whole (see `rows::segment`).
            let over = end + 7 <= self.padded.len();
            assert!(line + r <= lines && b <= last);
            assert!(line >= d.first && a >= d.j0 && (line + r - 1 - d.first) * d.line + b - d.j0 <= d.comp);
            let o = rows::Outputs {
                vals: d.vals,
                grads: d.grads,
                write_v: needs.values,
                n: d.comp,
                out0: (line - d.first) * d.line + a - d.j0,
                line: d.line,
            };
            let p = &self.padded[..];
            // SAFETY: the bounds above; the outputs belong to this work item only; the
            // AVX-512 (AVX2) code runs only where `DirectIsa::detect` found the features.
            unsafe {
                #[cfg(target_arch = "x86_64")]
                match (isa, r) {
                    (DirectIsa::Avx512, 2) => return rows_avx512::<V, G0, G1, 2, BZ>(p, stride, t, base, len, over, o),
                    (DirectIsa::Avx512, _) => return rows_avx512::<V, G0, G1, 1, BZ>(p, stride, t, base, len, over, o),
                    (DirectIsa::Avx2, 2) => return rows_avx2::<V, G0, G1, 2, BY>(p, stride, t, base, len, over, o),
                    (DirectIsa::Avx2, _) => return rows_avx2::<V, G0, G1, 1, BY>(p, stride, t, base, len, over, o),
                    (DirectIsa::Scalar, _) => {}
                }
                let _ = isa;
                if r == 2 {
                    rows::segment::<V, G0, G1, 2, 4, false, false>(p, stride, t, base, len, over, o)
                } else {
                    rows::segment::<V, G0, G1, 1, 4, false, false>(p, stride, t, base, len, over, o)
                }
            }
        };
        // Zero what the item does not compute, and say what it computes.
        let prepare = |d: RowDest, line: usize, j0: usize, len: usize, rv, rg| {
            if !scratch {
                return self.prepare(needs, vals, grads, line, j0, len, rv, rg);
            }
            let (a, b) = self.computed_range(line, j0, len);
            let row = (line - d.first) * d.line;
            // SAFETY: the item's scratch, two rows of `seg` per component (see `kernel`).
            unsafe {
                let zero = |p: OutPtr, at: usize| {
                    let out = std::slice::from_raw_parts_mut(p.get().add(at), len);
                    out[..a - j0].fill(0.0);
                    out[b - j0..].fill(0.0);
                };
                if needs.values {
                    zero(d.vals, row);
                }
                for (c, &want) in needs.grad.iter().enumerate() {
                    if want {
                        zero(d.grads, c * d.comp + row);
                    }
                }
            }
            (a, b)
        };
        let finish = |d: RowDest, line: usize, j0: usize, len: usize, a: usize, b: usize| {
            if let Some(done) = done {
                let at = (line - d.first) * d.line + j0 - d.j0;
                // SAFETY: this item has just written these outputs, and no other item
                // touches them.
                unsafe {
                    self.hand_on(
                        done,
                        d.vals,
                        d.grads,
                        d.comp,
                        at,
                        line * last + j0,
                        len,
                        a.min(b) - j0..b - j0,
                    )
                };
            }
        };
        let terms = t.wv.len() * group;
        let min_len = (65536 / (seg * (terms + 1))).max(1);
        match self.active {
            None => (0..lines.div_ceil(group) * nseg)
                .into_par_iter()
                .with_min_len(min_len)
                .for_each(|s| {
                    let (l0, sg) = (s / nseg * group, s % nseg);
                    let j0 = sg * seg;
                    let len = seg.min(last - j0);
                    let item = |d: RowDest| {
                        let rec = |l: usize| (record_v.map(|r| &r[l * nseg + sg]), record_g.map(|r| &r[l * nseg + sg]));
                        let (rv, rg) = rec(l0);
                        let (a0, b0) = prepare(d, l0, j0, len, rv, rg);
                        if group == 2 && l0 + 1 < lines {
                            let l1 = l0 + 1;
                            let (rv, rg) = rec(l1);
                            let (a1, b1) = prepare(d, l1, j0, len, rv, rg);
                            // Both rows over the columns both compute; each alone over the rest.
                            let (a, b) = (a0.max(a1), b0.min(b1));
                            if a < b {
                                kernel(d, 2, l0, a, b);
                                kernel(d, 1, l0, a0, a);
                                kernel(d, 1, l0, b, b0);
                                kernel(d, 1, l1, a1, a);
                                kernel(d, 1, l1, b, b1);
                            } else {
                                kernel(d, 1, l0, a0, b0);
                                kernel(d, 1, l1, a1, b1);
                            }
                            finish(d, l1, j0, len, a1, b1);
                        } else {
                            kernel(d, 1, l0, a0, b0);
                        }
                        finish(d, l0, j0, len, a0, b0);
                    };
                    if !scratch {
                        return item(buffers);
                    }
                    // Taken out of the cell for the item (a `done` that ran another item on
                    // this thread would find it empty and use one of its own).
                    let mut buf = ROW_SCRATCH.with(|c| c.take());
                    let comp = 2 * seg;
                    if buf.len() < 3 * comp {
                        buf.resize(3 * comp, 0.0);
                    }
                    let base = buf.as_mut_ptr();
                    item(RowDest {
                        vals: OutPtr(base),
                        // SAFETY: within `buf` (three components of `comp`).
                        grads: OutPtr(unsafe { base.add(comp) }),
                        comp,
                        line: seg,
                        first: l0,
                        j0,
                    });
                    ROW_SCRATCH.with(|c| c.replace(buf));
                }),
            Some(k) => self.output_sets[k]
                .par_iter()
                .with_min_len(min_len)
                .for_each(|&(line, j0, len)| {
                    let (a, b) = self.prepare(needs, vals, grads, line, j0, len, None, None);
                    kernel(buffers, 1, line, a, b);
                    finish(buffers, line, j0, len, a, b);
                }),
        }
    }
}

/// Where the row loop of one work item stores its outputs: row `line` (from `first` on) and
/// column `j` (from `j0` on) of component c at `(line − first)·line_len + j − j0 + c·comp`,
/// values from `vals`, gradient components from `grads`. For the output buffers: first =
/// j0 = 0, rows of the grid's last length, components n apart.
#[derive(Clone, Copy)]
struct RowDest {
    vals: OutPtr,
    grads: OutPtr,
    comp: usize,
    line: usize,
    first: usize,
    j0: usize,
}

thread_local! {
    /// Per thread: the row loop's scratch for outputs that only `done` reads.
    static ROW_SCRATCH: std::cell::Cell<Vec<f64>> = const { std::cell::Cell::new(Vec::new()) };
}

impl DirectEngine {
    /// Hand the outputs `out0 .. out0 + len` of every component to `done`, with `live` the
    /// part computed (the rest is zero).
    ///
    /// # Safety
    /// Those outputs must have been written by the caller's work item, and no other item may
    /// touch them while `done` reads them; the buffers have length n and dim·n (checked in
    /// `dispatch`).
    #[allow(clippy::too_many_arguments)]
    unsafe fn hand_on(
        &self,
        done: &Done<'_>,
        vals: OutPtr,
        grads: OutPtr,
        comp: usize,
        at: usize,
        out0: usize,
        len: usize,
        live: std::ops::Range<usize>,
    ) {
        assert!(out0 + len <= self.len && at + len <= comp);
        // SAFETY: the caller's promise; the range lies in every component (asserted).
        unsafe {
            let v = std::slice::from_raw_parts(vals.get().add(at), len);
            let mut gs: [&[f64]; MAX_DIM] = [&[]; MAX_DIM];
            for (d, g) in gs.iter_mut().enumerate().take(self.dim) {
                *g = std::slice::from_raw_parts(grads.get().add(d * comp + at), len);
            }
            done(out0, v, &gs[..self.dim], live);
        }
    }

    fn run<const D: usize, const V: bool, const NG: usize, const B: usize, const W: usize>(
        &self,
        needs: &Needs,
        sel: &Selection<'_>,
        vals: OutPtr,
        grads: OutPtr,
        done: Option<&Done<'_>>,
    ) {
        let last = *self.shape.last().unwrap();
        let lines = self.len / last;
        let seg = self.segment;
        let nseg = self.segments_per_line();
        let items = lines * nseg;
        let isa = self.isa;
        // The records of written outputs apply to the full item list only (`dispatch`), each
        // to the calls that write its buffer.
        let record_v = (needs.values && self.written_v.key.is_some()).then_some(&self.written_v.entries[..]);
        let record_g =
            (needs.grad.contains(&true) && self.written_g.key.is_some()).then_some(&self.written_g.entries[..]);
        let work = |line: usize, j0: usize, len: usize, item: Option<usize>| {
            let out0 = line * last + j0;
            let (rv, rg) = (
                record_v.zip(item).map(|(r, s)| &r[s]),
                record_g.zip(item).map(|(r, s)| &r[s]),
            );
            let (a, b) = self.compute_segment::<D, V, NG, B, W>(needs, sel, vals, grads, line, j0, len, isa, rv, rg);
            if let Some(done) = done {
                // SAFETY: this item has just written these outputs, and no other item
                // touches them.
                unsafe { self.hand_on(done, vals, grads, self.len, out0, out0, len, a.min(b) - j0..b - j0) };
            }
        };
        // Cost per item ≈ segment × pairs; keep at least ~2^16 operations per task.
        let min_len = (65536 / (seg * (self.offs.len() + 1))).max(1);
        match self.active {
            None => (0..items).into_par_iter().with_min_len(min_len).for_each(|s| {
                let j0 = (s % nseg) * seg;
                work(s / nseg, j0, seg.min(last - j0), Some(s))
            }),
            Some(k) => self.output_sets[k]
                .par_iter()
                .with_min_len(min_len)
                .for_each(|&(line, j0, len)| work(line, j0, len, None)),
        }
    }

    /// Compute (or, with the skip, zero where the window is empty) the outputs `j0 .. j0 +
    /// len` of `line` by the pair loop. With `written_v` (`written_g`), this item's entry of
    /// the record of kept values (gradients) (see [`DirectEngine::prepare`]).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn compute_segment<const D: usize, const V: bool, const NG: usize, const B: usize, const W: usize>(
        &self,
        needs: &Needs,
        sel: &Selection<'_>,
        vals: OutPtr,
        grads: OutPtr,
        line: usize,
        j0: usize,
        len: usize,
        isa: DirectIsa,
        written_v: Option<&AtomicU64>,
        written_g: Option<&AtomicU64>,
    ) -> (usize, usize) {
        let (a, b) = self.prepare(needs, vals, grads, line, j0, len, written_v, written_g);
        if a >= b {
            return (a, b);
        }
        let last = *self.shape.last().unwrap();
        let (base, n, out0) = (self.line_base(line) + a, b - a, line * last + a);
        #[cfg(target_arch = "x86_64")]
        match isa {
            // SAFETY: `isa` is Avx512 (Avx2) only when those features were detected at
            // run time (`DirectIsa::detect`). The AVX-512 blocks (W) are twice as long (as
            // many vector accumulators); every output's operations are the same.
            DirectIsa::Avx512 => {
                unsafe { segment_avx512::<D, V, NG, W>(self, sel, base, n, out0, vals, grads) };
                return (a, b);
            }
            DirectIsa::Avx2 => {
                unsafe { segment_avx2::<D, V, NG, B>(self, sel, base, n, out0, vals, grads) };
                return (a, b);
            }
            DirectIsa::Scalar => {}
        }
        let _ = isa;
        segment::<D, V, NG, B, false>(self, sel, base, n, out0, vals, grads);
        (a, b)
    }

    /// Of the outputs `j0 .. j0 + len` of `line`, the range `[a, b)` to compute (with the
    /// skip, those whose window holds a non-zero input; `(j0, j0)` when none), after setting
    /// the others to zero. With `written_v` (`written_g`), this item's entry of the record
    /// of kept values (gradients): outputs it says are zero already and stay zero are not
    /// written again, and it is updated to this call's computed range.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn prepare(
        &self,
        needs: &Needs,
        vals: OutPtr,
        grads: OutPtr,
        line: usize,
        j0: usize,
        len: usize,
        written_v: Option<&AtomicU64>,
        written_g: Option<&AtomicU64>,
    ) -> (usize, usize) {
        let last = *self.shape.last().unwrap();
        let (a, b) = self.computed_range(line, j0, len);
        // Of the outputs to zero, those the last call that wrote them computed (the others
        // are zero in the buffers already when the record says so): each record's entry
        // is read and replaced by this call's range.
        let swap_record = |written: Option<&AtomicU64>| match written {
            Some(w) => {
                let v = w.load(Ordering::Relaxed);
                w.store(a as u64 | (b as u64) << 32, Ordering::Relaxed);
                (v as u32 as usize, (v >> 32) as usize)
            }
            None => (0, usize::MAX),
        };
        let (was_v, was_g) = (swap_record(written_v), swap_record(written_g));
        let zero = |from: usize, to: usize| {
            // SAFETY: as in `segment`: this item's output indices only.
            unsafe {
                let (f, t) = (from.max(was_v.0), to.min(was_v.1));
                if needs.values && f < t {
                    std::slice::from_raw_parts_mut(vals.0.add(line * last + f), t - f).fill(0.0);
                }
                let (f, t) = (from.max(was_g.0), to.min(was_g.1));
                for (d, &want) in needs.grad.iter().enumerate() {
                    if want && f < t {
                        let at = d * self.len + line * last + f;
                        std::slice::from_raw_parts_mut(grads.0.add(at), t - f).fill(0.0);
                    }
                }
            }
        };
        zero(j0, a);
        zero(b, j0 + len);
        (a, b)
    }

    /// Of the outputs `j0 .. j0 + len` of `line`, the range `[a, b)` an item computes: with
    /// the skip, those whose window holds a non-zero input (`(j0, j0)` when none), otherwise
    /// all. The others are zero.
    fn computed_range(&self, line: usize, j0: usize, len: usize) -> (usize, usize) {
        let (a, b) = if self.skip_empty {
            self.live_range(line, j0, len)
        } else {
            (j0, j0 + len)
        };
        if a < b {
            (a, b)
        } else {
            (j0, j0)
        }
    }
}

impl DirectEngine {
    /// Keep each record of written outputs (of the values, of the gradients) if this call
    /// writes the same buffer with the same components as the last call that wrote it, over
    /// every item, and the caller keeps its buffers; start a new one (nothing known)
    /// otherwise. A call that does not write a buffer leaves it, and its record, alone.
    fn check_record(&mut self, needs: &Needs, values: &[f64], grad: &[f64]) {
        if !self.keeps_outputs || self.active.is_some() {
            self.written_v.key = None;
            self.written_g.key = None;
            return;
        }
        let items = self.len / *self.shape.last().unwrap() * self.segments_per_line();
        if needs.values {
            self.written_v.check(OutputKey::of(values, 1), items);
        }
        let mask = needs.grad.iter().enumerate().fold(0, |m, (d, &g)| m | (g as u32) << d);
        if mask != 0 {
            self.written_g.check(OutputKey::of(grad, mask), items);
        }
    }

    fn dispatch(
        &mut self,
        src: &dyn Source,
        needs: &Needs,
        values: &mut [f64],
        grad: &mut [f64],
        done: Option<&Done<'_>>,
    ) {
        assert_eq!(src.len(), self.len);
        assert_eq!(needs.grad.len(), self.dim);
        if needs.values || done.is_some() {
            assert_eq!(values.len(), self.len);
        }
        if needs.grad.iter().any(|&g| g) || done.is_some() {
            assert_eq!(grad.len(), self.dim * self.len);
        }
        if needs.count() == 0 {
            if let Some(done) = done {
                super::pieces_then(self.dim, values, grad, done);
            }
            return;
        }
        self.fill_padded(src);
        // The row loop's outputs that only `done` reads go to per-thread scratch: the
        // buffers are then neither written nor streamed through the cache, and their
        // records (of what they hold) stay true.
        let scratch = self.rows2.is_some() && self.hand_on_only && done.is_some() && self.active.is_none();
        if !scratch {
            self.check_record(needs, values, grad);
        }
        let vals = OutPtr(values.as_mut_ptr());
        let grads = OutPtr(grad.as_mut_ptr());
        if let Some(t) = &self.rows2 {
            // 2-D: the row loop, blocks of (AVX-512, AVX2) outputs per request; AVX2 pairs
            // rows for up to two components (for three, 16 ymm registers are too few: single
            // rows in blocks of 12, the loop written out in `rows::block_all_12_avx2`).
            macro_rules! rows {
                ($v:literal, $g0:literal, $g1:literal, $bz:literal, $by:literal, $pair:literal) => {
                    self.run_rows::<$v, $g0, $g1, $bz, $by, $pair>(t, needs, vals, grads, done, scratch)
                };
            }
            match (needs.values, needs.grad[0], needs.grad[1]) {
                (true, true, true) => rows!(true, true, true, 16, 12, false),
                (true, true, false) => rows!(true, true, false, 24, 8, true),
                (true, false, true) => rows!(true, false, true, 24, 8, true),
                (false, true, true) => rows!(false, true, true, 24, 8, true),
                (true, false, false) => rows!(true, false, false, 32, 16, true),
                (false, true, false) => rows!(false, true, false, 32, 16, true),
                (false, false, true) => rows!(false, false, true, 32, 16, true),
                (false, false, false) => unreachable!("nothing requested (returned above)"),
            }
            return;
        }
        // In up to three dimensions, only the needed components are computed (with the
        // gradient weights packed for the needed axes); otherwise every component is, and
        // only the needed ones are written.
        let mut axes_wanted = [0usize; MAX_DIM];
        let mut ng = 0;
        for d in (0..self.dim).filter(|&d| needs.grad[d]) {
            axes_wanted[ng] = d;
            ng += 1;
        }
        let wanted = &axes_wanted[..ng];
        let select = self.dim <= 3 && (!needs.values || ng < self.dim) && self.offs.len() * ng <= PACKED_LIMIT;
        let packed = (select && ng < self.dim).then(|| self.packed_gradient_weights(wanted));
        let g: &[f64] = packed.map_or(&self.g, |k| &self.packed[k].1);
        let mut axes = [None; MAX_DIM];
        if select {
            for (a, &d) in axes.iter_mut().zip(wanted) {
                *a = Some(d);
            }
        } else {
            for (d, a) in axes.iter_mut().enumerate().take(self.dim) {
                *a = needs.grad[d].then_some(d);
            }
        }
        let sel = Selection {
            write_values: needs.values,
            g,
            axes,
        };
        // Blocks of B outputs (W with AVX-512): about six to nine vector accumulators in
        // all, so that the fused multiply-adds of a pair overlap. (3-D with three components:
        // blocks of 12, nine accumulators, 5–7 % faster than 8 on a Zen 3 host,
        // `segment_tuning 5 grad`; 2-D's gradient loop gained nothing from 16 over 12. 2-D
        // with every component: 12 rather than 8, 5–9 % faster at m = 4 … 32 there,
        // `segment_tuning 5`; the AVX-512 length stays the 16 measured on such a host. 3-D
        // with every component stays at 8: 12 was 1.5x slower, its 12 accumulators spill.
        // 3-D with AVX-512, on a Zen 5 host (`segment_tuning 5 grad|value|all`, m = 2, 4, 8):
        // blocks of 32 for up to four components (12–16 of the 32 zmm accumulators; three
        // gradient components 1.22–1.44x faster than 24, all four 1.13–1.17x faster than 16)
        // and of 64 for one from m = 3 (1.2–1.4x at m = 4, 8 against 48; at m = 2 48 stays,
        // 64 took 1.1x its time); 24 and 40, odd numbers of vectors, were
        // slower than both neighbours. The two-component requests take 32 by analogy (not
        // timed on their own). 2-D goes by rows (`run_rows`), not through here.)
        macro_rules! run {
            ($d:literal, $v:literal, $ng:literal, $b:literal, $w:literal) => {
                self.run::<$d, $v, $ng, $b, $w>(needs, &sel, vals, grads, done)
            };
        }
        match (self.dim, select, needs.values, ng) {
            (1, true, false, 1) => run!(1, false, 1, 24, 48),
            (1, true, true, 0) => run!(1, true, 0, 24, 48),
            (2, true, false, 2) => run!(2, false, 2, 12, 24),
            (2, true, true, 1) => run!(2, true, 1, 12, 24),
            (2, true, false, 1) => run!(2, false, 1, 24, 48),
            (2, true, true, 0) => run!(2, true, 0, 24, 48),
            (3, true, false, 3) => run!(3, false, 3, 12, 32),
            (3, true, true, 2) => run!(3, true, 2, 12, 32),
            (3, true, false, 2) => run!(3, false, 2, 12, 32),
            (3, true, true, 1) => run!(3, true, 1, 12, 32),
            (3, true, false, 1) if self.m <= 2 => run!(3, false, 1, 24, 48),
            (3, true, true, 0) if self.m <= 2 => run!(3, true, 0, 24, 48),
            (3, true, false, 1) => run!(3, false, 1, 24, 64),
            (3, true, true, 0) => run!(3, true, 0, 24, 64),
            (1, ..) => run!(1, true, 1, 12, 32),
            (2, ..) => run!(2, true, 2, 12, 16),
            (3, ..) => run!(3, true, 3, 8, 32),
            (4, ..) => run!(4, true, 4, 4, 8),
            (5, ..) => run!(5, true, 5, 4, 8),
            (6, ..) => run!(6, true, 6, 4, 8),
            (7, ..) => run!(7, true, 7, 4, 8),
            (8, ..) => run!(8, true, 8, 4, 8),
            (d, ..) => unreachable!("grid dimension {d} exceeds MAX_DIM"),
        }
    }

    /// The index in `packed` of the gradient weights of the axes `wanted` (in order), packed
    /// `wanted.len()` per pair; made on the first request (a handful at most: one per
    /// distinct request).
    fn packed_gradient_weights(&mut self, wanted: &[usize]) -> usize {
        if let Some(k) = self.packed.iter().position(|(axes, _)| axes[..] == wanted[..]) {
            return k;
        }
        let dim = self.dim;
        let g = self
            .g
            .chunks_exact(dim)
            .flat_map(|pair| wanted.iter().map(move |&d| pair[d]))
            .collect();
        self.packed.push((wanted.to_vec(), g));
        self.packed.len() - 1
    }
}

impl ConvolutionEngine for DirectEngine {
    fn apply(&mut self, rho: &[f64], needs: &Needs, values: &mut [f64], grad: &mut [f64]) {
        self.dispatch(&Stored(rho), needs, values, grad, None);
    }

    fn apply_then(&mut self, rho: &[f64], needs: &Needs, values: &mut [f64], grad: &mut [f64], done: &Done<'_>) {
        self.dispatch(&Stored(rho), needs, values, grad, Some(done));
    }

    fn reads_sources(&self) -> bool {
        true
    }

    fn apply_source_then(
        &mut self,
        src: &dyn Source,
        needs: &Needs,
        values: &mut [f64],
        grad: &mut [f64],
        done: &Done<'_>,
    ) {
        self.dispatch(src, needs, values, grad, Some(done));
    }

    fn name(&self) -> &'static str {
        "direct"
    }

    fn set_skip_empty(&mut self, on: bool) {
        self.skip_empty = on;
    }

    fn set_skip_scale(&mut self, scale: Option<f64>) {
        self.skip_scale = scale;
    }

    fn set_output_sets(&mut self, sets: Vec<Vec<GridBox>>) -> bool {
        self.output_sets = sets.iter().map(|b| self.items_of(b)).collect();
        self.active = None;
        true
    }

    fn hand_on_only(&mut self, on: bool) {
        self.hand_on_only = on;
    }
    fn keep_outputs(&mut self) {
        self.keeps_outputs = true;
    }

    fn select_output_set(&mut self, set: Option<usize>) {
        assert!(set.is_none_or(|k| k < self.output_sets.len()), "no such output set");
        self.active = set;
    }
}

#[cfg(test)]
mod tests {
    /// The maxima of the padded copy, compiled for AVX2 and AVX-512 (where this CPU has
    /// them), are bitwise those of the portable scan: slices of up to 100 values from ±0,
    /// NaN, ±inf, tiny and ordinary numbers.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn wide_maxima_are_the_portable_scans() {
        let mut next = crate::scan::xorshift(0x51a7_e3c0_d2b4_9f61);
        let values = [0.0, -0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e-300, -3.5, 2.0];
        let avx2 = super::fma_available();
        let avx512 = super::DirectIsa::detect() == super::DirectIsa::Avx512;
        for case in 0..20_000 {
            let n = (case % 101) as usize;
            let s: Vec<f64> = (0..n)
                .map(|_| match next() % 8 {
                    0 => values[(next() % values.len() as u64) as usize],
                    1 => ((next() % 2001) as f64 - 1000.0) / 64.0,
                    _ => 0.0,
                })
                .collect();
            let want = crate::scan::max_abs(&s).to_bits();
            // SAFETY: each runs only where its instructions were detected.
            if avx2 {
                assert_eq!(unsafe { super::max_abs_avx2(&s) }.to_bits(), want, "{s:?}");
            }
            if avx512 {
                assert_eq!(unsafe { super::max_abs_avx512(&s) }.to_bits(), want, "{s:?}");
            }
        }
    }
}
