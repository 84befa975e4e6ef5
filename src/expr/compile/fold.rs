//! Per-block folding: before a block of points is evaluated, the ranges of its inputs are
//! pushed through the program by interval arithmetic. An instruction whose range is a
//! single value is not executed (its readers see the value as a scalar), an `if` whose
//! condition is decided for the whole block computes one branch only, and instructions
//! that nothing executed reads any more are skipped.
//!
//! This is what makes a compactly supported source term or exact solution cheap where it
//! vanishes: in `max(0, 1 − 2|x + t|)^6 · (…)` the `max` is exactly 0 on every block with
//! |x + t| > 1/2, so the polynomial after it is never computed there.
//!
//! **Exactness.** The intervals are intervals of floating-point values in IEEE total order
//! (−0 < +0), with finite ends, and they bound the values the *plain* evaluation computes,
//! not the real-number results: every bound is computed by the same floating-point
//! operation as the plain loop, applied to the operands' bounds, and only for operations
//! whose correctly rounded (or exact) result is monotone in each operand — addition,
//! subtraction, multiplication, division by a sign-definite divisor, square root,
//! negation, `abs`, `sign`, `floor`, `ceil`, integer powers up to 8 (the same products as
//! the loops), `min`, `max`, comparisons, logic and `if`. Rounding to nearest is monotone,
//! so if every point's operand lies in the bounds, every point's result lies between the
//! results at the bounds. Other functions (libm's `sin`, `exp`, …) give a range only when
//! every operand is a single value, computed by the very call the loop makes. A range
//! whose two ends are the same bit pattern therefore *is* the value at every point of
//! the block (−0 and +0 included), and the folded evaluation is bitwise equal to the plain
//! one — tested against it on random programs and data, and with the switch off.

use super::{exec, run_bin, run_un, sign, Bin, Op, Program, Src, Un, BLOCK, V};
use crate::expr::{Cmp, Slot};
use crate::fields::Fields;
use std::cell::RefCell;

/// No producing instruction (the operand is an input, a scalar or a precomputed field).
pub(super) const NONE: u32 = u32::MAX;

/// Programs shorter than this are evaluated without the analysis (too little to save).
pub(super) const MIN_INSTRUCTIONS: usize = 4;

/// Analysed blocks in a row that saved nothing, after which a thread analyses only every
/// [`GATE_EVERY`]-th block of that program (until one saves something again).
const GATE_STREAK: u32 = 16;
/// See [`GATE_STREAK`].
const GATE_EVERY: u32 = 4;
/// Programs a thread's gate remembers at once.
const GATE_SLOTS: usize = 8;

thread_local! {
    /// Per thread: (program, analysed blocks in a row that saved nothing, blocks since the
    /// last analysis), most recently used first.
    static GATE: RefCell<[(usize, u32, u32); GATE_SLOTS]> = const { RefCell::new([(0, 0, 0); GATE_SLOTS]) };
}

/// The folding gate. The analysis costs about as much as a few instructions per point, so
/// where it keeps saving nothing (a smooth flux, or the inside of a bump's support) a
/// thread stops analysing most blocks of that program: after [`GATE_STREAK`] fruitless
/// blocks in a row only every [`GATE_EVERY`]-th block is analysed, until one saves
/// something again. `saved: None` asks whether to analyse the next block of program `id`;
/// `Some(s)` reports the outcome of an analysis. Folding is exact, so which blocks are
/// analysed never changes a result.
pub(super) fn gate(id: usize, saved: Option<bool>) -> bool {
    GATE.with(|g| {
        let mut g = g.borrow_mut();
        let k = match g.iter().position(|e| e.0 == id) {
            Some(k) => k,
            None => {
                // Forget the least recently used program.
                g[GATE_SLOTS - 1] = (id, 0, 0);
                GATE_SLOTS - 1
            }
        };
        g[..=k].rotate_right(1);
        let e = &mut g[0];
        match saved {
            Some(true) => {
                e.1 = 0;
                true
            }
            Some(false) => {
                e.1 = e.1.saturating_add(1);
                true
            }
            None if e.1 < GATE_STREAK => true,
            None => {
                e.2 += 1;
                if e.2 >= GATE_EVERY {
                    e.2 = 0;
                    true
                } else {
                    false
                }
            }
        }
    })
}

/// A range of floating-point values in IEEE total order, with finite ends.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Iv {
    lo: f64,
    hi: f64,
}

/// The total-order key of a float (the map `f64::total_cmp` uses); it is an involution.
#[inline(always)]
fn key(x: f64) -> i64 {
    let b = x.to_bits() as i64;
    b ^ ((((b >> 63) as u64) >> 1) as i64)
}

#[inline]
fn tmin(a: f64, b: f64) -> f64 {
    if key(a) <= key(b) {
        a
    } else {
        b
    }
}

#[inline]
fn tmax(a: f64, b: f64) -> f64 {
    if key(a) >= key(b) {
        a
    } else {
        b
    }
}

impl Iv {
    /// The range [lo, hi]; `None` (unknown) if an end is not finite.
    #[inline]
    fn new(lo: f64, hi: f64) -> Option<Iv> {
        (lo.is_finite() && hi.is_finite()).then(|| {
            debug_assert!(key(lo) <= key(hi), "range [{lo}, {hi}] out of order");
            Iv { lo, hi }
        })
    }
    #[inline]
    fn point(c: f64) -> Option<Iv> {
        Iv::new(c, c)
    }
    /// The value, if the range holds exactly one bit pattern.
    #[inline]
    fn constant(self) -> Option<f64> {
        (self.lo.to_bits() == self.hi.to_bits()).then_some(self.lo)
    }
    #[inline]
    fn hull(self, o: Iv) -> Iv {
        Iv {
            lo: tmin(self.lo, o.lo),
            hi: tmax(self.hi, o.hi),
        }
    }
    #[inline]
    fn of4(a: f64, b: f64, c: f64, d: f64) -> Option<Iv> {
        if [a, b, c, d].iter().any(|v| !v.is_finite()) {
            return None;
        }
        Iv::new(tmin(tmin(a, b), tmin(c, d)), tmax(tmax(a, b), tmax(c, d)))
    }
    /// Starts at or above +0 in total order (so no −0 and no negative values).
    #[inline]
    fn nonneg(self) -> bool {
        key(self.lo) >= key(0.0)
    }
    /// Ends at or below −0 in total order.
    #[inline]
    fn nonpos(self) -> bool {
        key(self.hi) <= key(-0.0)
    }
}

/// The ranges of a set of points' coordinates and precomputed fields, for
/// [`Program::constant_outputs_within`]: for points whose values do not change (a grid's
/// stretch), computed once and used at every t.
#[derive(Clone, Debug)]
pub struct SpanBounds {
    x: Vec<Option<Iv>>,
    pre: Vec<Option<Iv>>,
}

impl SpanBounds {
    /// The ranges of every axis of `x` and every field of `pre`.
    pub fn of(x: Fields<'_>, pre: Fields<'_>) -> SpanBounds {
        SpanBounds {
            x: (0..x.dim()).map(|d| range_of(x.axis(d))).collect(),
            pre: (0..pre.dim()).map(|k| range_of(pre.axis(k))).collect(),
        }
    }
}

/// The range of a slice; `None` if it is empty or holds a NaN or an infinity (NaNs sort
/// beyond the infinities in total order, so they show up at an end).
#[inline(always)]
fn range_of(s: &[f64]) -> Option<Iv> {
    if s.is_empty() {
        return None;
    }
    // Numeric minimum and maximum in four lanes (vectorised), and x·0 summed, which is
    // NaN exactly when some value is NaN or infinite.
    let (mut lo, mut hi, mut bad) = ([f64::INFINITY; 4], [f64::NEG_INFINITY; 4], [0.0f64; 4]);
    let mut quads = s.chunks_exact(4);
    for q in &mut quads {
        for k in 0..4 {
            lo[k] = if q[k] < lo[k] { q[k] } else { lo[k] };
            hi[k] = if q[k] > hi[k] { q[k] } else { hi[k] };
            bad[k] += q[k] * 0.0;
        }
    }
    for &x in quads.remainder() {
        lo[0] = if x < lo[0] { x } else { lo[0] };
        hi[0] = if x > hi[0] { x } else { hi[0] };
        bad[0] += x * 0.0;
    }
    if (bad[0] + bad[1] + bad[2] + bad[3]).is_nan() {
        return None;
    }
    let lo = lo[0].min(lo[1]).min(lo[2].min(lo[3]));
    let hi = hi[0].max(hi[1]).max(hi[2].max(hi[3]));
    // The numeric extremes do not tell −0 from +0: an end at zero is −0 in total order if
    // the slice holds a −0 (lower end) or holds no +0 (upper end).
    let has = |z: f64| s.iter().fold(0u64, |acc, x| acc | (x.to_bits() == z.to_bits()) as u64) != 0;
    let lo = if lo == 0.0 {
        if has(-0.0) {
            -0.0
        } else {
            0.0
        }
    } else {
        lo
    };
    let hi = if hi == 0.0 {
        if has(0.0) {
            0.0
        } else {
            -0.0
        }
    } else {
        hi
    };
    Iv::new(lo, hi)
}

#[derive(Clone, Copy, PartialEq)]
enum Tri {
    True,
    False,
    Unknown,
}

#[inline]
fn truth_of(a: Option<Iv>) -> Tri {
    match a {
        Some(a) if a.lo > 0.0 || a.hi < 0.0 => Tri::True,
        Some(a) if a.lo == 0.0 && a.hi == 0.0 => Tri::False,
        _ => Tri::Unknown,
    }
}

/// The range of a 0/1 result (the values are `b as u8 as f64`).
#[inline]
fn of_tri(t: Tri) -> Option<Iv> {
    match t {
        Tri::True => Iv::point(1.0),
        Tri::False => Iv::point(0.0),
        Tri::Unknown => Iv::new(0.0, 1.0),
    }
}

#[inline]
fn tri(t: bool, f: bool) -> Tri {
    if t {
        Tri::True
    } else if f {
        Tri::False
    } else {
        Tri::Unknown
    }
}

#[inline]
fn cmp_tri(c: Cmp, a: Iv, b: Iv) -> Tri {
    // Numeric comparisons (−0 == +0), as the operation itself compares.
    match c {
        Cmp::Lt => tri(a.hi < b.lo, a.lo >= b.hi),
        Cmp::Le => tri(a.hi <= b.lo, a.lo > b.hi),
        Cmp::Gt => tri(a.lo > b.hi, a.hi <= b.lo),
        Cmp::Ge => tri(a.lo >= b.hi, a.hi < b.lo),
        Cmp::Eq => tri(a.lo == a.hi && b.lo == b.hi && a.lo == b.lo, a.hi < b.lo || a.lo > b.hi),
        Cmp::Ne => tri(a.hi < b.lo || a.lo > b.hi, a.lo == a.hi && b.lo == b.hi && a.lo == b.lo),
    }
}

/// The loop's own operation on one value.
#[inline]
fn un1(op: Un, x: f64) -> f64 {
    let mut o = [0.0];
    run_un(op, V::C(x), &mut o);
    o[0]
}

#[inline]
fn bin1(op: Bin, x: f64, y: f64) -> f64 {
    let mut o = [0.0];
    run_bin(op, V::C(x), V::C(y), &mut o);
    o[0]
}

#[inline]
fn un_range(op: Un, a: Option<Iv>) -> Option<Iv> {
    if op == Un::Not {
        return of_tri(match truth_of(a) {
            Tri::True => Tri::False,
            Tri::False => Tri::True,
            Tri::Unknown => Tri::Unknown,
        });
    }
    let a = a?;
    if let Some(c) = a.constant() {
        return Iv::point(un1(op, c));
    }
    match op {
        Un::Neg => Iv::new(-a.hi, -a.lo),
        Un::Abs if a.nonneg() => Some(a),
        Un::Abs if a.nonpos() => Iv::new(-a.hi, -a.lo),
        Un::Abs => Iv::new(0.0, tmax(-a.lo, a.hi)),
        Un::Sign => Iv::new(sign(a.lo), sign(a.hi)),
        Un::Floor | Un::Ceil => Iv::new(un1(op, a.lo), un1(op, a.hi)),
        Un::Sqrt if a.nonneg() => Iv::new(un1(op, a.lo), un1(op, a.hi)),
        Un::PowI(k) if (2..=8).contains(&k) => {
            let (l, h) = (un1(op, a.lo), un1(op, a.hi));
            if k % 2 == 1 || a.nonneg() || a.nonpos() {
                // Monotone on the range (odd powers everywhere, even ones on either side
                // of zero): the ends map to the ends, in one order or the other.
                Iv::new(tmin(l, h), tmax(l, h))
            } else {
                // An even power over a range through zero: from +0 (x·x is never −0) to
                // the larger end's power.
                Iv::new(0.0, tmax(l, h))
            }
        }
        _ => None,
    }
}

#[inline]
fn bin_range(op: Bin, a: Option<Iv>, b: Option<Iv>) -> Option<Iv> {
    match op {
        Bin::And | Bin::Or => {
            let (x, y) = (truth_of(a), truth_of(b));
            let and = op == Bin::And;
            let t = match (x, y) {
                (Tri::False, _) | (_, Tri::False) if and => Tri::False,
                (Tri::True, Tri::True) if and => Tri::True,
                (Tri::True, _) | (_, Tri::True) if !and => Tri::True,
                (Tri::False, Tri::False) if !and => Tri::False,
                _ => Tri::Unknown,
            };
            return of_tri(t);
        }
        _ => {}
    }
    let (a, b) = (a?, b?);
    if let (Some(x), Some(y)) = (a.constant(), b.constant()) {
        return Iv::point(bin1(op, x, y));
    }
    match op {
        Bin::Add => Iv::new(a.lo + b.lo, a.hi + b.hi),
        Bin::Sub => Iv::new(a.lo - b.hi, a.hi - b.lo),
        Bin::Mul => Iv::of4(a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi),
        Bin::Div if b.lo > 0.0 || b.hi < 0.0 => Iv::of4(a.lo / b.lo, a.lo / b.hi, a.hi / b.lo, a.hi / b.hi),
        // max(a, b) is b where b > a, else a; min(a, b) is b where b < a, else a.
        Bin::Max if b.hi <= a.lo => Some(a),
        Bin::Max if b.lo > a.hi => Some(b),
        Bin::Min if b.lo >= a.hi => Some(a),
        Bin::Min if b.hi < a.lo => Some(b),
        Bin::Max | Bin::Min => Some(a.hull(b)),
        Bin::Cmp(c) => of_tri(cmp_tri(c, a, b)),
        _ => None,
    }
}

/// Per-thread working arrays of the analysis.
#[derive(Default)]
pub(super) struct Scratch {
    range: Vec<Option<Iv>>,
    /// For an `if` decided over the block: 1 = the first branch, 2 = the second.
    branch: Vec<u8>,
    need: Vec<bool>,
    reg_const: Vec<Option<f64>>,
    input: Vec<Option<Iv>>,
    pre: Vec<Option<Iv>>,
}

thread_local! {
    static FOLD: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// Run `f` with this thread's working arrays of the analysis.
pub(super) fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    FOLD.with(|cell| f(&mut cell.borrow_mut()))
}

/// For each instruction, the instruction that produced each register operand (or
/// [`NONE`]); and for each output, its producer.
pub(super) fn producers(code: &[super::Instr], outputs: &[Src], n_regs: usize) -> (Vec<[u32; 3]>, Vec<u32>) {
    let mut writer = vec![NONE; n_regs];
    let mut prods = Vec::with_capacity(code.len());
    for (i, ins) in code.iter().enumerate() {
        let p = |s: Src| match s {
            Src::Reg(r) => writer[r as usize],
            _ => NONE,
        };
        prods.push(match ins.op {
            Op::Un(_, a) => [p(a), NONE, NONE],
            Op::Bin(_, a, b) => [p(a), p(b), NONE],
            Op::Select(c, a, b) => [p(c), p(a), p(b)],
        });
        writer[ins.dst as usize] = i as u32;
    }
    let outs = outputs
        .iter()
        .map(|&s| match s {
            Src::Reg(r) => writer[r as usize],
            _ => NONE,
        })
        .collect();
    (prods, outs)
}

impl Program {
    /// The range of every instruction's result (`range`) and the branch an `if` takes over
    /// all points (`branch`: 1, 2, or 0 for both), given the ranges of the inputs and of
    /// the precomputed fields.
    fn forward_ranges(
        &self,
        scalars: &[f64],
        input: &[Option<Iv>],
        pre: &[Option<Iv>],
        range: &mut [Option<Iv>],
        branch: &mut [u8],
    ) {
        for (i, ins) in self.code.iter().enumerate() {
            let prods = self.producers[i];
            let operand = |src: Src, slot: usize| -> Option<Iv> {
                match src {
                    Src::Reg(_) => range[prods[slot] as usize],
                    Src::In(k) => input[k as usize],
                    Src::Sc(k) => Iv::point(scalars[k as usize]),
                    Src::Pre(k) => pre[k as usize],
                }
            };
            let (r, b) = match ins.op {
                Op::Un(op, a) => (un_range(op, operand(a, 0)), 0),
                Op::Bin(op, a, b) => (bin_range(op, operand(a, 0), operand(b, 1)), 0),
                Op::Select(c, a, b) => match truth_of(operand(c, 0)) {
                    Tri::True => (operand(a, 1), 1),
                    Tri::False => (operand(b, 2), 2),
                    Tri::Unknown => match (operand(a, 1), operand(b, 2)) {
                        (Some(x), Some(y)) => (Some(x.hull(y)), 0),
                        _ => (None, 0),
                    },
                },
            };
            range[i] = r;
            branch[i] = b;
        }
    }

    /// Whether every output is one and the same value at all the points of a span, decided
    /// by the analysis a block gets (see the module's exactness argument), for a program
    /// that reads t and coordinates only (and precomputed fields). If so, the values are
    /// written to `out` (one per output) and are bitwise what the evaluation would give at
    /// every point; `false` says nothing (the span must be evaluated). The span may be any
    /// length: the analysis costs one pass over the coordinates and one over the program,
    /// which over thousands of points is far less than evaluating them.
    pub fn constant_outputs(&self, t: f64, x: Fields<'_>, pre: Fields<'_>, out: &mut [f64]) -> bool {
        assert_eq!(out.len(), self.outputs.len(), "one value per output");
        if self.inputs.iter().any(|s| !matches!(s, Slot::X(_))) || pre.dim() < self.n_pre {
            return false;
        }
        let input: Vec<Option<Iv>> = self
            .inputs
            .iter()
            .map(|s| match *s {
                Slot::X(d) => range_of(x.axis(d)),
                _ => None,
            })
            .collect();
        let pres: Vec<Option<Iv>> = (0..self.n_pre).map(|k| range_of(pre.axis(k))).collect();
        self.constant_outputs_of(t, &input, &pres, out)
    }

    /// [`constant_outputs`](Self::constant_outputs) for points whose coordinates and
    /// precomputed fields have the ranges `bounds` ([`SpanBounds::of`] those points): the
    /// same answer, without reading the points again.
    pub fn constant_outputs_within(&self, t: f64, bounds: &SpanBounds, out: &mut [f64]) -> bool {
        assert_eq!(out.len(), self.outputs.len(), "one value per output");
        if self.inputs.iter().any(|s| !matches!(s, Slot::X(_))) || bounds.pre.len() < self.n_pre {
            return false;
        }
        let input: Vec<Option<Iv>> = self
            .inputs
            .iter()
            .map(|s| match *s {
                Slot::X(d) => bounds.x.get(d).copied().flatten(),
                _ => None,
            })
            .collect();
        self.constant_outputs_of(t, &input, &bounds.pre[..self.n_pre], out)
    }

    fn constant_outputs_of(&self, t: f64, input: &[Option<Iv>], pres: &[Option<Iv>], out: &mut [f64]) -> bool {
        let mut scalars = vec![0.0; self.n_scalars];
        self.scalar_table(t, &mut scalars);
        let mut range = vec![None; self.code.len()];
        let mut branch = vec![0u8; self.code.len()];
        self.forward_ranges(&scalars, input, pres, &mut range, &mut branch);
        for (k, (o, &p)) in self.outputs.iter().zip(&self.out_producers).enumerate() {
            let r = match *o {
                Src::Reg(_) if p != NONE => range[p as usize],
                Src::Reg(_) => None,
                Src::In(i) => input[i as usize],
                Src::Sc(i) => Iv::point(scalars[i as usize]),
                Src::Pre(i) => pres[i as usize],
            };
            match r.and_then(Iv::constant) {
                Some(c) => out[k] = c,
                None => return false,
            }
        }
        true
    }

    /// [`run_chunk`](Program::run_chunk) with the per-block analysis: same register
    /// contents for every output register, bitwise. Returns the number of instructions
    /// executed, or `None` without computing anything if that would be `most` or more (the
    /// caller then runs the block whole, natively or interpreted).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run_chunk_folded<'a>(
        &self,
        s: &mut Scratch,
        regs: &mut [f64],
        scalars: &[f64],
        input: &dyn Fn(u32) -> &'a [f64],
        field: &dyn Fn(u32) -> &'a [f64],
        n: usize,
        most: usize,
    ) -> Option<usize> {
        {
            let len = self.code.len();
            s.range.clear();
            s.range.resize(len, None);
            s.branch.clear();
            s.branch.resize(len, 0);
            s.need.clear();
            s.need.resize(len, false);
            s.reg_const.clear();
            s.reg_const.resize(self.n_regs, None);
            s.input.clear();
            s.input
                .extend((0..self.inputs.len() as u32).map(|k| range_of(input(k))));
            s.pre.clear();
            s.pre.extend((0..self.n_pre as u32).map(|k| range_of(field(k))));

            // Forward: the range of every instruction over the block.
            self.forward_ranges(scalars, &s.input, &s.pre, &mut s.range, &mut s.branch);

            // Backward: what the outputs need.
            for &p in &self.out_producers {
                if p != NONE {
                    s.need[p as usize] = true;
                }
            }
            for i in (0..len).rev() {
                if !s.need[i] || s.range[i].and_then(Iv::constant).is_some() {
                    continue;
                }
                let prods = self.producers[i];
                match s.branch[i] {
                    0 => {
                        for p in prods {
                            if p != NONE {
                                s.need[p as usize] = true;
                            }
                        }
                    }
                    b => {
                        let p = prods[b as usize];
                        if p != NONE {
                            s.need[p as usize] = true;
                        }
                    }
                }
            }

            // Leave a block that would execute `most` instructions or more to the caller.
            let to_run = (0..len)
                .filter(|&i| s.need[i] && s.range[i].and_then(Iv::constant).is_none())
                .count();
            if to_run >= most {
                return None;
            }
            // Execute what is needed; folded registers are read as scalars.
            let base = regs.as_mut_ptr();
            assert!(regs.len() >= self.n_regs * BLOCK);
            for (i, ins) in self.code.iter().enumerate() {
                if !s.need[i] {
                    continue;
                }
                if let Some(c) = s.range[i].and_then(Iv::constant) {
                    s.reg_const[ins.dst as usize] = Some(c);
                    continue;
                }
                {
                    let reg_const = &s.reg_const;
                    let get = |src: Src| -> V<'_> {
                        match src {
                            Src::Reg(r) => match reg_const[r as usize] {
                                Some(c) => V::C(c),
                                // SAFETY: as in `run_chunk`: register r lies inside
                                // `regs` and is never the destination of the instruction
                                // reading it.
                                None => V::S(unsafe { std::slice::from_raw_parts(base.add(r as usize * BLOCK), n) }),
                            },
                            Src::In(k) => V::S(input(k)),
                            Src::Sc(k) => V::C(scalars[k as usize]),
                            Src::Pre(k) => V::S(field(k)),
                        }
                    };
                    // SAFETY: see above; `dst` is distinct from every operand register.
                    let out = unsafe { std::slice::from_raw_parts_mut(base.add(ins.dst as usize * BLOCK), n) };
                    match ins.op {
                        Op::Select(_, a, b) if s.branch[i] != 0 => match get(if s.branch[i] == 1 { a } else { b }) {
                            V::S(v) => out.copy_from_slice(v),
                            V::C(c) => out.fill(c),
                        },
                        op => exec(op, get, out),
                    }
                }
                s.reg_const[ins.dst as usize] = None;
            }
            // Output registers hold their values, as after the plain evaluation.
            for o in &self.outputs {
                if let Src::Reg(r) = *o {
                    if let Some(c) = s.reg_const[r as usize] {
                        regs[r as usize * BLOCK..][..n].fill(c);
                    }
                }
            }
            // Exactly the `to_run` instructions counted above were executed.
            Some(to_run)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unkey(k: i64) -> f64 {
        f64::from_bits((k ^ ((((k >> 63) as u64) >> 1) as i64)) as u64)
    }

    #[test]
    fn ranges_of_slices_are_their_ends_in_total_order() {
        let mut rng = Rng(0x853c49e6748fea9b);
        let pool = [-2.0, -1e-300, -0.0, 0.0, 1e-300, 0.5, 3.0];
        for len in [1, 3, 4, 5, 17, 256] {
            for _ in 0..400 {
                let s: Vec<f64> = (0..len)
                    .map(|_| pool[(rng.next() % pool.len() as u64) as usize])
                    .collect();
                let lo = s.iter().copied().reduce(tmin).unwrap();
                let hi = s.iter().copied().reduce(tmax).unwrap();
                let r = range_of(&s).unwrap();
                assert_eq!((r.lo.to_bits(), r.hi.to_bits()), (lo.to_bits(), hi.to_bits()), "{s:?}");
            }
        }
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN] {
            let mut s = vec![1.0; 37];
            s[(rng.next() % 37) as usize] = bad;
            assert_eq!(range_of(&s), None, "{bad}");
        }
        assert_eq!(range_of(&[]), None);
    }

    #[test]
    fn the_gate_reopens_when_blocks_become_foldable() {
        // 40 blocks with nothing constant close the gate; blocks outside the bump's support
        // must still be folded (most of them) once they come, and every value is the plain
        // one.
        let e = crate::expr::parse("max(0, 1 - 2*abs(x))^6 * (35*x^2 + 3) + sin(x)").unwrap();
        let mut p = Program::compile(std::slice::from_ref(&e), 1).unwrap();
        // (The interpreter's gate: native code would run these short blocks whole.)
        p.set_native(false);
        let eval = |lo: f64, fold: bool| {
            let xs: Vec<f64> = (0..BLOCK).map(|i| lo + i as f64 * 1e-4).collect();
            let mut out = vec![0.0; BLOCK];
            let x = crate::fields::Fields::new(&xs, BLOCK, 0, BLOCK);
            p.eval_with(
                0.0,
                x,
                crate::fields::Fields::empty(),
                &[],
                crate::fields::Fields::empty(),
                &mut [&mut out],
                fold,
            );
            out
        };
        for k in 0..40 {
            let lo = -0.4 + 0.01 * k as f64 / 40.0;
            assert_eq!(eval(lo, true), eval(lo, false));
        }
        assert!(
            p.fold_counts().0 == p.fold_counts().1,
            "nothing to fold inside the support"
        );
        let before = p.fold_counts();
        for k in 0..100 {
            let lo = 0.6 + 0.01 * k as f64 / 100.0;
            assert_eq!(eval(lo, true), eval(lo, false));
        }
        let (ex, all) = (p.fold_counts().0 - before.0, p.fold_counts().1 - before.1);
        // sin(x) is all that runs on a folded block.
        assert!(ex * 2 < all, "executed {ex} of {all}");
    }

    /// A small deterministic generator.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
        /// A value between a and b (a ≤ b in total order): either a uniformly random bit
        /// pattern between them (any exponent, subnormals and both zeros included) or a
        /// point of the straight line between them.
        fn between(&mut self, a: f64, b: f64) -> f64 {
            let (ka, kb) = (key(a), key(b));
            let r = self.next();
            if r & 1 == 0 {
                // The keys span up to 2^64 values: count in i128.
                let span = kb as i128 - ka as i128 + 1;
                let off = (r as i128) % span;
                unkey((ka as i128 + off) as i64)
            } else {
                let s = (r >> 11) as f64 / (1u64 << 53) as f64;
                let v = a + (b - a) * s;
                tmin(tmax(v, a), b)
            }
        }
    }

    fn ranges() -> Vec<Iv> {
        let ends = [
            -3.0, -1.0, -0.5, -1e-300, -5e-324, -0.0, 0.0, 5e-324, 1e-300, 0.25, 0.5, 1.0, 2.5, 7.0,
        ];
        let mut out = Vec::new();
        for &a in &ends {
            for &b in &ends {
                if key(a) <= key(b) {
                    out.push(Iv { lo: a, hi: b });
                }
            }
        }
        out
    }

    fn samples(r: Iv, rng: &mut Rng) -> Vec<f64> {
        let mut v = vec![r.lo, r.hi];
        for z in [-0.0, 0.0] {
            if key(r.lo) <= key(z) && key(z) <= key(r.hi) {
                v.push(z);
            }
        }
        for _ in 0..6 {
            v.push(rng.between(r.lo, r.hi));
        }
        v
    }

    fn inside(v: f64, r: Option<Iv>) -> bool {
        match r {
            None => true,
            Some(r) => !v.is_nan() && key(r.lo) <= key(v) && key(v) <= key(r.hi),
        }
    }

    #[test]
    fn unary_ranges_hold_every_value_the_loop_computes() {
        let mut rng = Rng(0x2545f4914f6cdd1d);
        let ops = [
            Un::Neg,
            Un::Not,
            Un::Abs,
            Un::Sign,
            Un::Floor,
            Un::Ceil,
            Un::Sqrt,
            Un::Sin,
            Un::Exp,
            Un::PowI(2),
            Un::PowI(3),
            Un::PowI(4),
            Un::PowI(5),
            Un::PowI(6),
            Un::PowI(7),
            Un::PowI(8),
            Un::PowI(-1),
            Un::PowI(11),
        ];
        let mut known = 0;
        for r in ranges() {
            let xs = samples(r, &mut rng);
            for op in ops {
                let range = un_range(op, Some(r));
                known += range.is_some() as usize;
                for &x in &xs {
                    let v = un1(op, x);
                    assert!(
                        inside(v, range),
                        "{op:?} of {x:e} in [{:e}, {:e}] = {v:e}, outside {range:?}",
                        r.lo,
                        r.hi
                    );
                }
            }
        }
        // Not vacuous: most ranges are known.
        assert!(known > 1000, "{known}");
    }

    #[test]
    fn binary_ranges_hold_every_value_the_loop_computes() {
        let mut rng = Rng(0x9e3779b97f4a7c15);
        let ops = [
            Bin::Add,
            Bin::Sub,
            Bin::Mul,
            Bin::Div,
            Bin::Min,
            Bin::Max,
            Bin::Pow,
            Bin::And,
            Bin::Or,
            Bin::Cmp(Cmp::Lt),
            Bin::Cmp(Cmp::Le),
            Bin::Cmp(Cmp::Gt),
            Bin::Cmp(Cmp::Ge),
            Bin::Cmp(Cmp::Eq),
            Bin::Cmp(Cmp::Ne),
        ];
        let rs = ranges();
        let mut known = 0;
        for &a in &rs {
            for &b in &rs {
                let (xs, ys) = (samples(a, &mut rng), samples(b, &mut rng));
                for op in ops {
                    let range = bin_range(op, Some(a), Some(b));
                    known += range.is_some() as usize;
                    for &x in &xs {
                        for &y in &ys {
                            let v = bin1(op, x, y);
                            assert!(
                                inside(v, range),
                                "{op:?}({x:e}, {y:e}) = {v:e} with ranges [{:e}, {:e}], [{:e}, {:e}]: outside {range:?}",
                                a.lo,
                                a.hi,
                                b.lo,
                                b.hi
                            );
                        }
                    }
                }
            }
        }
        assert!(known > 10000, "{known}");
    }

    #[test]
    fn a_compact_bump_costs_nothing_outside_its_support() {
        // ψ(s) = max(0, 1 − 2|s|)^6 (35 s² + 3) vanishes for |s| ≥ 1/2: on a block there the
        // output is the constant +0 and no instruction runs; on a block inside the support
        // everything runs. The values are the plain ones on every block.
        let e = crate::expr::parse("max(0, 1 - 2*abs(x + t))^6 * (35*(x + t)^2 + 3)").unwrap();
        let mut p = Program::compile(std::slice::from_ref(&e), 1).unwrap();
        // (The interpreter's folding: with native code this call-free program is not analysed.)
        p.set_native(false);
        for (lo, expect_folded) in [(0.6, true), (0.4, false), (-1.2, true)] {
            let xs: Vec<f64> = (0..BLOCK).map(|i| lo + i as f64 * 1e-4).collect();
            let x = crate::fields::Fields::new(&xs, xs.len(), 0, xs.len());
            let (mut a, mut b) = (vec![1.0; BLOCK], vec![1.0; BLOCK]);
            let before = p.fold_counts();
            p.eval_with(
                0.05,
                x,
                crate::fields::Fields::empty(),
                &[],
                crate::fields::Fields::empty(),
                &mut [&mut a],
                true,
            );
            let after = p.fold_counts();
            p.eval_with(
                0.05,
                x,
                crate::fields::Fields::empty(),
                &[],
                crate::fields::Fields::empty(),
                &mut [&mut b],
                false,
            );
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            let executed = after.0 - before.0;
            if expect_folded {
                assert_eq!(executed, 0, "block from {lo}");
                assert!(a.iter().all(|v| v.to_bits() == 0), "block from {lo}");
            } else {
                assert_eq!(executed, p.instructions() as u64, "block from {lo}");
            }
        }
    }
}
