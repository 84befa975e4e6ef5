//! AVX2 native code for a [`Program`](super::Program) without library calls: four points
//! per iteration in 256-bit registers, for CPUs without AVX-512.
//!
//! The same idea as the `zmm` module, which it mirrors instruction for instruction, with
//! what AVX2 lacks done another way:
//! - 16 vector registers instead of 32: the program's registers and its loaded inputs get
//!   the ten free ymm registers by how often they are used, and the rest live in 32-byte
//!   stack slots (loaded into a scratch register to be read, stored after being written);
//! - no mask registers: comparisons give all-ones lanes in a ymm register, blends are
//!   `vblendvpd`, booleans are that mask AND 1.0;
//! - no embedded broadcasts: the constant pool holds each constant four times;
//! - no masked moves by k registers: the main loop runs whole groups of four points, and a
//!   last group of one to three uses `vmaskmovpd` (lanes past the end read as zero and are
//!   not written).
//!
//! The operations are the interpreter's, one for one, in the same order, without fused
//! multiply-adds, so the values are bitwise the interpreter's (tested with the other back
//! ends on random programs and on every problem file).

use super::jit::Native;
use super::zmm::{power_products, pred};
use super::{Bin, Cmp, Instr, Op, Src, Un};
use iced_x86::code_asm::*;

/// Whether this CPU runs the code assembled here.
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The constant pool's vectors (offsets in values; four lanes each).
const ZERO: usize = 0;
const ONE: usize = 4;
const MINUS_ONE: usize = 8;
const SIGN_BIT: usize = 12;
const ABS_MASK: usize = 16;
/// Lane numbers 0, 1, 2, 3 as integers (for the last group's lane mask).
const IOTA: usize = 20;

/// The pool itself (bit patterns), kept alive by the [`Native`] that reads it.
fn pool() -> Box<[u64]> {
    let mut p = Vec::with_capacity(24);
    for v in [0.0f64, 1.0, -1.0] {
        p.extend([v.to_bits(); 4]);
    }
    p.extend([0x8000_0000_0000_0000; 4]);
    p.extend([0x7fff_ffff_ffff_ffff; 4]);
    p.extend([0, 1, 2, 3]);
    p.into_boxed_slice()
}

/// ymm registers reserved: scratch for the operands of an instruction (S, also the result
/// of one whose home is a stack slot), two temporaries for powers and comparison masks (T),
/// and the last group's lane mask (LANE).
const S: [usize; 3] = [15, 14, 13];
const T: [usize; 2] = [12, 11];
const LANE: usize = 10;
/// Homes in registers: ymm0 … ymm9.
const FREE: usize = 10;
/// Values (program registers, inputs, fields) at most: the rest of a larger program's
/// values would all live on the stack, which this does not try.
const MAX_VALUES: usize = 64;

const YMM: [AsmRegisterYmm; 16] = [
    ymm0, ymm1, ymm2, ymm3, ymm4, ymm5, ymm6, ymm7, ymm8, ymm9, ymm10, ymm11, ymm12, ymm13, ymm14, ymm15,
];

/// Where a value lives during an iteration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Home {
    Reg(usize),
    /// Stack slot k, at [rsp + 32k].
    Slot(usize),
}

/// Compile `code` with its `outputs` to AVX2 code, or `None` (not this CPU, a library call,
/// too many values, or the assembler refused).
pub(super) fn compile(code: &[Instr], outputs: &[Src], n_inputs: usize, n_pre: usize, n_regs: usize) -> Option<Native> {
    if !available() || !covers(code, n_inputs, n_pre, n_regs) {
        return None;
    }
    let pool = pool();
    let homes = homes(code, outputs, n_inputs, n_pre, n_regs);
    let slots = homes.iter().filter(|h| matches!(h, Home::Slot(_))).count();
    let mut g = Gen {
        a: CodeAssembler::new(64).ok()?,
        n_regs,
        n_inputs,
        homes,
        slots,
        loaded: vec![false; n_inputs + n_pre],
        tail: false,
        pool: pool.as_ptr() as u64,
    };
    g.function(code, outputs).ok()?;
    Native::from_machine_code(g.a, pool)
}

/// Whether the code here would cover a program (on a CPU that has the instructions): no
/// library calls, and not too many values.
pub(super) fn covers(code: &[Instr], n_inputs: usize, n_pre: usize, n_regs: usize) -> bool {
    code.iter().all(|i| super::zmm::supported(&i.op)) && n_regs + n_inputs + n_pre <= MAX_VALUES
}

/// Homes of the values (program registers, then inputs, then fields): the [`FREE`] most
/// used in registers (ties to the lower number), the others in stack slots.
fn homes(code: &[Instr], outputs: &[Src], n_inputs: usize, n_pre: usize, n_regs: usize) -> Vec<Home> {
    let n = n_regs + n_inputs + n_pre;
    let mut uses = vec![0usize; n];
    let mut count = |s: Src| match s {
        Src::Reg(r) => uses[r as usize] += 1,
        Src::In(k) => uses[n_regs + k as usize] += 1,
        Src::Pre(k) => uses[n_regs + n_inputs + k as usize] += 1,
        Src::Sc(_) => {}
    };
    for i in code {
        match i.op {
            Op::Bin(_, a, b) => {
                count(a);
                count(b);
            }
            Op::Un(_, a) => count(a),
            Op::Select(c, a, b) => {
                count(c);
                count(a);
                count(b);
            }
        }
    }
    for &o in outputs {
        count(o);
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&x, &y| uses[y].cmp(&uses[x]).then(x.cmp(&y)));
    let mut homes = vec![Home::Reg(0); n];
    let mut slot = 0;
    for (rank, &v) in order.iter().enumerate() {
        homes[v] = if rank < FREE {
            Home::Reg(rank)
        } else {
            slot += 1;
            Home::Slot(slot - 1)
        };
    }
    homes
}

struct Gen {
    a: CodeAssembler,
    n_regs: usize,
    n_inputs: usize,
    homes: Vec<Home>,
    slots: usize,
    /// Inputs (then fields) already loaded in this group.
    loaded: Vec<bool>,
    /// Whether the body being emitted is the last group's (masked loads and stores).
    tail: bool,
    pool: u64,
}

// Registers of the calling convention (System V): n, inputs, fields, scalars, outputs.
// r9 is the point index, r10 and rax scratch, r11 the constant pool, rbp the frame.
type R = Result<(), IcedError>;

impl Gen {
    fn function(&mut self, code: &[Instr], outputs: &[Src]) -> R {
        let mut top = self.a.create_label();
        let mut rest = self.a.create_label();
        let mut done = self.a.create_label();
        self.a.push(rbp)?;
        self.a.mov(rbp, rsp)?;
        self.a.and(rsp, -32)?;
        if self.slots > 0 {
            self.a.sub(rsp, 32 * self.slots as i32)?;
        }
        self.a.mov(r11, self.pool)?;
        self.a.xor(r9d, r9d)?;
        // Whole groups of four while at least four points remain.
        self.a.set_label(&mut top)?;
        self.a.lea(r10, qword_ptr(r9 + 4))?;
        self.a.cmp(r10, rdi)?;
        self.a.ja(rest)?;
        self.tail = false;
        self.body(code, outputs)?;
        self.a.add(r9, 4)?;
        self.a.jmp(top)?;
        // One to three points left: lanes below n − i.
        self.a.set_label(&mut rest)?;
        self.a.cmp(r9, rdi)?;
        self.a.jae(done)?;
        self.a.mov(r10, rdi)?;
        self.a.sub(r10, r9)?;
        let lane = YMM[LANE];
        self.a.vmovq(xmm(LANE), r10)?;
        self.a.vpbroadcastq(lane, xmm(LANE))?;
        self.a.vpcmpgtq(lane, lane, ymmword_ptr(r11 + 8 * IOTA as i32))?;
        self.tail = true;
        self.body(code, outputs)?;
        self.a.set_label(&mut done)?;
        self.a.mov(rsp, rbp)?;
        self.a.pop(rbp)?;
        self.a.vzeroupper()?;
        self.a.ret()?;
        Ok(())
    }

    fn body(&mut self, code: &[Instr], outputs: &[Src]) -> R {
        self.loaded.iter_mut().for_each(|l| *l = false);
        for ins in code {
            self.instr(ins)?;
        }
        for (k, &o) in outputs.iter().enumerate() {
            let v = self.read(o, 0)?;
            self.a.mov(rax, qword_ptr(r8 + 8 * k as i32))?;
            if self.tail {
                self.a.vmaskmovpd(ymmword_ptr(rax + r9 * 8), YMM[LANE], YMM[v])?;
            } else {
                self.a.vmovupd(ymmword_ptr(rax + r9 * 8), YMM[v])?;
            }
        }
        Ok(())
    }

    fn slot(k: usize) -> AsmMemoryOperand {
        ymmword_ptr(rsp + 32 * k as i32)
    }

    /// The register holding operand `s` (position `pos` of its instruction): its home
    /// register, or scratch S[pos] loaded from its slot; an input or field is loaded from
    /// its array on first use in the group (into its home); a scalar is broadcast into S[pos].
    fn read(&mut self, s: Src, pos: usize) -> Result<usize, IcedError> {
        let (value, input) = match s {
            Src::Reg(r) => (r as usize, None),
            Src::In(k) => (self.n_regs + k as usize, Some((k as usize, rsi))),
            Src::Pre(k) => (
                self.n_regs + self.n_inputs + k as usize,
                Some((self.n_inputs + k as usize, rdx)),
            ),
            Src::Sc(k) => {
                self.a.vbroadcastsd(YMM[S[pos]], qword_ptr(rcx + 8 * k as i32))?;
                return Ok(S[pos]);
            }
        };
        let home = self.homes[value];
        if let Some((slot, table)) = input {
            if !self.loaded[slot] {
                let k = match s {
                    Src::In(k) | Src::Pre(k) => k as i32,
                    _ => unreachable!(),
                };
                let into = match home {
                    Home::Reg(r) => r,
                    Home::Slot(_) => S[pos],
                };
                self.a.mov(rax, qword_ptr(table + 8 * k))?;
                if self.tail {
                    self.a.vmaskmovpd(YMM[into], YMM[LANE], ymmword_ptr(rax + r9 * 8))?;
                } else {
                    self.a.vmovupd(YMM[into], ymmword_ptr(rax + r9 * 8))?;
                }
                if let Home::Slot(q) = home {
                    self.a.vmovupd(Self::slot(q), YMM[into])?;
                }
                self.loaded[slot] = true;
                return Ok(into);
            }
        }
        Ok(match home {
            Home::Reg(r) => r,
            Home::Slot(q) => {
                self.a.vmovupd(YMM[S[pos]], Self::slot(q))?;
                S[pos]
            }
        })
    }

    /// The register an instruction writes program register `d` through: its home, or S[0]
    /// (stored to the slot by [`write`](Self::write)).
    fn dest(&self, d: usize) -> usize {
        match self.homes[d] {
            Home::Reg(r) => r,
            Home::Slot(_) => S[0],
        }
    }

    fn write(&mut self, d: usize) -> R {
        if let Home::Slot(q) = self.homes[d] {
            self.a.vmovupd(Self::slot(q), YMM[S[0]])?;
        }
        Ok(())
    }

    /// Constant vector `which` of the pool as a memory operand.
    fn constant(&self, which: usize) -> AsmMemoryOperand {
        ymmword_ptr(r11 + 8 * which as i32)
    }

    /// T[t] = all-ones where x != 0 and x is not NaN (the interpreter's truth of a value).
    fn truth(&mut self, t: usize, x: usize) -> R {
        let zero = self.constant(ZERO);
        self.a.vcmppd(YMM[T[t]], YMM[x], zero, pred::NEQ_O)
    }

    /// d = 1.0 where the mask T[t] is set, else 0.0.
    fn boolean(&mut self, d: usize, t: usize) -> R {
        let one = self.constant(ONE);
        self.a.vandpd(YMM[d], YMM[T[t]], one)
    }

    fn instr(&mut self, ins: &Instr) -> R {
        let dst = ins.dst as usize;
        match ins.op {
            Op::Bin(op, a, b) => {
                let x = self.read(a, 0)?;
                let y = self.read(b, 1)?;
                let d = self.dest(dst);
                let (dz, zx, zy) = (YMM[d], YMM[x], YMM[y]);
                match op {
                    Bin::Add => self.a.vaddpd(dz, zx, zy)?,
                    Bin::Sub => self.a.vsubpd(dz, zx, zy)?,
                    Bin::Mul => self.a.vmulpd(dz, zx, zy)?,
                    Bin::Div => self.a.vdivpd(dz, zx, zy)?,
                    // y if y < x (y > x for max) or y is NaN, else x.
                    Bin::Min | Bin::Max => {
                        let p = if op == Bin::Min { pred::LT } else { pred::GT };
                        let (t0, t1) = (YMM[T[0]], YMM[T[1]]);
                        self.a.vcmppd(t0, zy, zx, p)?;
                        self.a.vcmppd(t1, zy, zy, pred::UNORD)?;
                        self.a.vorpd(t0, t0, t1)?;
                        self.a.vblendvpd(dz, zx, zy, t0)?;
                    }
                    Bin::Cmp(c) => {
                        let p = match c {
                            Cmp::Lt => pred::LT,
                            Cmp::Le => pred::LE,
                            Cmp::Gt => pred::GT,
                            Cmp::Ge => pred::GE,
                            Cmp::Eq => pred::EQ,
                            Cmp::Ne => pred::NEQ_U,
                        };
                        self.a.vcmppd(YMM[T[0]], zx, zy, p)?;
                        self.boolean(d, 0)?;
                    }
                    Bin::And | Bin::Or => {
                        self.truth(0, x)?;
                        self.truth(1, y)?;
                        let (t0, t1) = (YMM[T[0]], YMM[T[1]]);
                        if op == Bin::And {
                            self.a.vandpd(t0, t0, t1)?;
                        } else {
                            self.a.vorpd(t0, t0, t1)?;
                        }
                        self.boolean(d, 0)?;
                    }
                    Bin::Pow | Bin::Atan2 => unreachable!("library calls are not compiled here"),
                }
            }
            Op::Select(c, a, e) => {
                let c = self.read(c, 0)?;
                self.truth(0, c)?;
                let x = self.read(a, 1)?;
                let y = self.read(e, 2)?;
                let d = self.dest(dst);
                // mask ? x : y
                self.a.vblendvpd(YMM[d], YMM[y], YMM[x], YMM[T[0]])?;
            }
            Op::Un(op, a) => {
                let x = self.read(a, 0)?;
                let d = self.dest(dst);
                let (dz, zx) = (YMM[d], YMM[x]);
                let (t0, t1) = (YMM[T[0]], YMM[T[1]]);
                match op {
                    Un::Neg => {
                        let m = self.constant(SIGN_BIT);
                        self.a.vxorpd(dz, zx, m)?;
                    }
                    Un::Abs => {
                        let m = self.constant(ABS_MASK);
                        self.a.vandpd(dz, zx, m)?;
                    }
                    Un::Sqrt => self.a.vsqrtpd(dz, zx)?,
                    Un::Not => {
                        let zero = self.constant(ZERO);
                        self.a.vcmppd(t0, zx, zero, pred::EQ_U)?;
                        self.boolean(d, 0)?;
                    }
                    // 1 if x > 0, −1 if x < 0, else x·0 (±0, or NaN). The masks first: the
                    // result may overwrite x's register.
                    Un::Sign => {
                        let zero = self.constant(ZERO);
                        self.a.vcmppd(t0, zx, zero, pred::LT)?;
                        let zero = self.constant(ZERO);
                        self.a.vcmppd(t1, zx, zero, pred::GT)?;
                        let zero = self.constant(ZERO);
                        self.a.vmulpd(dz, zx, zero)?;
                        let m1 = self.constant(MINUS_ONE);
                        self.a.vblendvpd(dz, dz, m1, t0)?;
                        let one = self.constant(ONE);
                        self.a.vblendvpd(dz, dz, one, t1)?;
                    }
                    // The products of the interpreter's expansion of small powers.
                    Un::PowI(-1) => {
                        let one = self.constant(ONE);
                        self.a.vmovupd(t0, one)?;
                        self.a.vdivpd(dz, t0, zx)?;
                    }
                    Un::PowI(-2) => {
                        self.a.vmulpd(t1, zx, zx)?;
                        let one = self.constant(ONE);
                        self.a.vmovupd(t0, one)?;
                        self.a.vdivpd(dz, t0, t1)?;
                    }
                    Un::PowI(k @ 2..=8) => {
                        let regs = [zx, t0, t1, dz];
                        for &(d, a, b) in power_products(k) {
                            self.a.vmulpd(d.of(regs), a.of(regs), b.of(regs))?;
                        }
                    }
                    _ => unreachable!("library calls are not compiled here"),
                }
            }
        }
        self.write(dst)
    }
}

/// xmm register `k` (the low half of ymm `k`).
fn xmm(k: usize) -> AsmRegisterXmm {
    const XMM: [AsmRegisterXmm; 16] = [
        xmm0, xmm1, xmm2, xmm3, xmm4, xmm5, xmm6, xmm7, xmm8, xmm9, xmm10, xmm11, xmm12, xmm13, xmm14, xmm15,
    ];
    XMM[k]
}
