//! AVX-512 native code for a [`Program`](super::Program) without library calls: eight
//! points per iteration in 512-bit registers.
//!
//! Cranelift (the `jit` module) lowers vectors of at most 128 bits on x86-64, two points at
//! a time. On a machine with AVX-512 (F and DQ; BMI2 for the lane mask) a call-free program
//! is instead assembled here, with iced-x86's assembler, into one loop whose body is the
//! instruction list with every program register in a zmm register of the same number.
//! Each iteration handles eight points; the last one masks off the lanes past the block's
//! end (masked loads read nothing there, masked stores write nothing).
//!
//! The operations are the interpreter's, one for one: the same IEEE additions,
//! multiplications, divisions and square roots in the same order, no fused multiply-adds,
//! the same comparisons (ordered, except `!=`), `min`/`max` as "b if b < a or b is NaN,
//! else a", `sign` as 1, −1 or x·0, the same products for small integer powers, negation and
//! `abs` as the sign-bit operations they are. So the values are bitwise the interpreter's
//! (tested with the other back ends on random programs). A program this does not cover —
//! one with a library call (`sin`, `exp`, `^` with a non-integer exponent, …) or more
//! registers than fit — gets no code here and runs on Cranelift's.

use super::jit::Native;
use super::{Bin, Cmp, Instr, Op, Src, Un};
use iced_x86::code_asm::*;

/// Whether this CPU runs the code assembled here.
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("bmi2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The constant pool's entries (offsets in the pool, in values).
const ZERO: usize = 0;
const ONE: usize = 1;
const MINUS_ONE: usize = 2;
const SIGN_BIT: usize = 3;
const ABS_MASK: usize = 4;

/// The pool itself (bit patterns), kept alive by the [`Native`] that reads it.
pub(super) fn pool() -> Box<[u64]> {
    Box::new([
        0.0f64.to_bits(),
        1.0f64.to_bits(),
        (-1.0f64).to_bits(),
        0x8000_0000_0000_0000,
        0x7fff_ffff_ffff_ffff,
        0,
        0,
        0,
    ]) as Box<[u64]>
}

/// zmm registers reserved as scratch: one per operand of an instruction (S) and two for
/// the intermediate products of powers (T).
const S: [usize; 3] = [31, 30, 29];
const T: [usize; 2] = [28, 27];
/// Program registers and loaded inputs share zmm0 … zmm26.
const FREE: usize = 27;

const ZMM: [AsmRegisterZmm; 32] = [
    zmm0, zmm1, zmm2, zmm3, zmm4, zmm5, zmm6, zmm7, zmm8, zmm9, zmm10, zmm11, zmm12, zmm13, zmm14, zmm15, zmm16, zmm17,
    zmm18, zmm19, zmm20, zmm21, zmm22, zmm23, zmm24, zmm25, zmm26, zmm27, zmm28, zmm29, zmm30, zmm31,
];

/// `vcmppd` predicates (the quiet/signalling distinction only concerns exception flags,
/// which are masked); the `ymm` module's too.
pub(super) mod pred {
    pub const EQ: i32 = 0x00; // ordered ==
    pub const LT: i32 = 0x01; // ordered <
    pub const LE: i32 = 0x02; // ordered <=
    pub const UNORD: i32 = 0x03; // either NaN
    pub const NEQ_U: i32 = 0x04; // != (true for NaN, as Rust's)
    pub const EQ_U: i32 = 0x08; // == or NaN
    pub const NEQ_O: i32 = 0x0c; // ordered != (x != 0 and not NaN)
    pub const GE: i32 = 0x0d; // ordered >=
    pub const GT: i32 = 0x0e; // ordered >
}

/// Compile `code` with its `outputs` to AVX-512 code, or `None` (not this CPU, a library
/// call, too many registers, or the assembler refused).
pub(super) fn compile(code: &[Instr], outputs: &[Src], n_inputs: usize, n_pre: usize, n_regs: usize) -> Option<Native> {
    // Every input and field read gets a register of its own after the program's.
    if !available() || !covers(code, n_inputs, n_pre, n_regs) {
        return None;
    }
    let pool = pool();
    let mut g = Gen {
        a: CodeAssembler::new(64).ok()?,
        n_regs,
        n_inputs,
        loaded: vec![false; n_inputs + n_pre],
        pool: pool.as_ptr() as u64,
    };
    g.body(code, outputs).ok()?;
    Native::from_machine_code(g.a, pool)
}

/// Whether the code here would cover a program (on a CPU that has the instructions): no
/// library calls, and its registers, inputs and fields fit.
pub(super) fn covers(code: &[Instr], n_inputs: usize, n_pre: usize, n_regs: usize) -> bool {
    code.iter().all(|i| supported(&i.op)) && n_regs + n_inputs + n_pre <= FREE
}

/// Whether the code here computes `op` (everything but library calls).
pub(super) fn supported(op: &Op) -> bool {
    match *op {
        Op::Un(Un::PowI(k), _) => matches!(k, -2 | -1 | 2..=8),
        Op::Un(u, _) => matches!(u, Un::Neg | Un::Not | Un::Sqrt | Un::Abs | Un::Sign),
        Op::Bin(b, _, _) => !matches!(b, Bin::Pow | Bin::Atan2),
        Op::Select(..) => true,
    }
}

struct Gen {
    a: CodeAssembler,
    n_regs: usize,
    n_inputs: usize,
    /// Inputs (then fields) already loaded in this iteration.
    loaded: Vec<bool>,
    pool: u64,
}

// Registers of the calling convention (System V): n, inputs, fields, scalars, outputs.
// r9 is the point index, r10 and rax scratch, r11 the constant pool.
type R = Result<(), IcedError>;

impl Gen {
    fn body(&mut self, code: &[Instr], outputs: &[Src]) -> R {
        let mut top = self.a.create_label();
        let mut done = self.a.create_label();
        self.a.mov(r11, self.pool)?;
        self.a.xor(r9d, r9d)?;
        self.a.set_label(&mut top)?;
        self.a.cmp(r9, rdi)?;
        self.a.jae(done)?;
        // k1: the lanes of this iteration, min(n − i, 8) of them.
        self.a.mov(r10, rdi)?;
        self.a.sub(r10, r9)?;
        self.a.mov(eax, 8)?;
        self.a.cmp(r10, rax)?;
        self.a.cmova(r10, rax)?;
        self.a.mov(eax, 1)?;
        self.a.shlx(eax, eax, r10d)?;
        self.a.dec(eax)?;
        self.a.kmovb(k1, eax)?;
        self.loaded.iter_mut().for_each(|l| *l = false);
        for ins in code {
            self.instr(ins)?;
        }
        for (k, &o) in outputs.iter().enumerate() {
            let v = self.operand(o, 0)?;
            self.a.mov(rax, qword_ptr(r8 + 8 * k as i32))?;
            self.a.vmovupd(zmmword_ptr(rax + r9 * 8).k1(), ZMM[v])?;
        }
        self.a.add(r9, 8)?;
        self.a.jmp(top)?;
        self.a.set_label(&mut done)?;
        self.a.vzeroupper()?;
        self.a.ret()?;
        Ok(())
    }

    /// The zmm register holding operand `s` (position `pos` of its instruction): a program
    /// register, an input or field (loaded on first use in the iteration, lanes past the end
    /// zero), or a scalar broadcast into that position's scratch register.
    fn operand(&mut self, s: Src, pos: usize) -> Result<usize, IcedError> {
        Ok(match s {
            Src::Reg(r) => r as usize,
            Src::In(k) | Src::Pre(k) => {
                let (slot, table) = match s {
                    Src::In(_) => (k as usize, rsi),
                    _ => (self.n_inputs + k as usize, rdx),
                };
                let z = self.n_regs + slot;
                if !self.loaded[slot] {
                    self.a.mov(rax, qword_ptr(table + 8 * k as i32))?;
                    self.a.vmovupd(ZMM[z].k1().z(), zmmword_ptr(rax + r9 * 8))?;
                    self.loaded[slot] = true;
                }
                z
            }
            Src::Sc(k) => {
                self.a.vbroadcastsd(ZMM[S[pos]], qword_ptr(rcx + 8 * k as i32))?;
                S[pos]
            }
        })
    }

    /// Constant `which` of the pool as a broadcast operand of an arithmetic instruction.
    fn constant(&self, which: usize) -> AsmMemoryOperand {
        qword_bcst(r11 + 8 * which as i32)
    }

    /// Constant `which` as the plain 64-bit source of `vbroadcastsd`.
    fn scalar(&self, which: usize) -> AsmMemoryOperand {
        qword_ptr(r11 + 8 * which as i32)
    }

    fn cmp(&mut self, k: AsmRegisterK, x: usize, y: usize, p: i32) -> R {
        self.a.vcmppd(k, ZMM[x], ZMM[y], p)
    }

    /// k = x != 0 && x is not NaN (the interpreter's truth of a value).
    fn truth(&mut self, k: AsmRegisterK, x: usize) -> R {
        let zero = self.constant(ZERO);
        self.a.vcmppd(k, ZMM[x], zero, pred::NEQ_O)
    }

    /// d = 1.0 where k, else 0.0.
    fn boolean(&mut self, d: usize, k: u8) -> R {
        let one = self.scalar(ONE);
        self.a.vbroadcastsd(masked(ZMM[d], k).z(), one)
    }

    fn instr(&mut self, ins: &Instr) -> R {
        let d = ins.dst as usize;
        let dz = ZMM[d];
        match ins.op {
            Op::Bin(op, a, b) => {
                let x = self.operand(a, 0)?;
                let y = self.operand(b, 1)?;
                let (zx, zy) = (ZMM[x], ZMM[y]);
                match op {
                    Bin::Add => self.a.vaddpd(dz, zx, zy)?,
                    Bin::Sub => self.a.vsubpd(dz, zx, zy)?,
                    Bin::Mul => self.a.vmulpd(dz, zx, zy)?,
                    Bin::Div => self.a.vdivpd(dz, zx, zy)?,
                    // b if b < a (b > a for max) or b is NaN, else a.
                    Bin::Min | Bin::Max => {
                        let p = if op == Bin::Min { pred::LT } else { pred::GT };
                        self.cmp(k2, y, x, p)?;
                        self.cmp(k3, y, y, pred::UNORD)?;
                        self.a.korb(k2, k2, k3)?;
                        self.a.vblendmpd(dz.k2(), zx, zy)?;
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
                        self.cmp(k2, x, y, p)?;
                        self.boolean(d, 2)?;
                    }
                    Bin::And | Bin::Or => {
                        self.truth(k2, x)?;
                        self.truth(k3, y)?;
                        if op == Bin::And {
                            self.a.kandb(k2, k2, k3)?;
                        } else {
                            self.a.korb(k2, k2, k3)?;
                        }
                        self.boolean(d, 2)?;
                    }
                    Bin::Pow | Bin::Atan2 => unreachable!("library calls are not compiled here"),
                }
            }
            Op::Select(c, a, e) => {
                let c = self.operand(c, 0)?;
                let x = self.operand(a, 1)?;
                let y = self.operand(e, 2)?;
                self.truth(k2, c)?;
                // k2 ? x : y
                self.a.vblendmpd(dz.k2(), ZMM[y], ZMM[x])?;
            }
            Op::Un(op, a) => {
                let x = self.operand(a, 0)?;
                let zx = ZMM[x];
                let (t0, t1) = (ZMM[T[0]], ZMM[T[1]]);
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
                        self.a.vcmppd(k2, zx, zero, pred::EQ_U)?;
                        self.boolean(d, 2)?;
                    }
                    // 1 if x > 0, −1 if x < 0, else x·0 (±0, or NaN).
                    Un::Sign => {
                        let zero = self.constant(ZERO);
                        self.a.vcmppd(k2, zx, zero, pred::LT)?;
                        let zero = self.constant(ZERO);
                        self.a.vcmppd(k3, zx, zero, pred::GT)?;
                        let zero = self.constant(ZERO);
                        self.a.vmulpd(dz, zx, zero)?;
                        let m1 = self.scalar(MINUS_ONE);
                        self.a.vbroadcastsd(dz.k2(), m1)?;
                        let one = self.scalar(ONE);
                        self.a.vbroadcastsd(dz.k3(), one)?;
                    }
                    // The products of the interpreter's expansion of small powers.
                    Un::PowI(-1) => {
                        let one = self.scalar(ONE);
                        self.a.vbroadcastsd(t0, one)?;
                        self.a.vdivpd(dz, t0, zx)?;
                    }
                    Un::PowI(-2) => {
                        self.a.vmulpd(t1, zx, zx)?;
                        let one = self.scalar(ONE);
                        self.a.vbroadcastsd(t0, one)?;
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
        Ok(())
    }
}

/// An operand of a step of [`power_products`]: the base x, two temporaries, the result.
#[derive(Clone, Copy)]
pub(super) enum Pw {
    X,
    T0,
    T1,
    D,
}

impl Pw {
    /// The register of this operand among `[x, t0, t1, d]`.
    pub(super) fn of<R: Copy>(self, [x, t0, t1, d]: [R; 4]) -> R {
        match self {
            Pw::X => x,
            Pw::T0 => t0,
            Pw::T1 => t1,
            Pw::D => d,
        }
    }
}

/// The interpreter's expansion of x^k for k = 2 … 8 as products `d = a · b`, in its order
/// (the same roundings), for the back ends that emit them one multiplication each.
pub(super) fn power_products(k: i32) -> &'static [(Pw, Pw, Pw)] {
    use Pw::*;
    match k {
        2 => &[(D, X, X)],
        3 => &[(T0, X, X), (D, T0, X)],
        4 => &[(T0, X, X), (D, T0, T0)],
        5 => &[(T0, X, X), (T1, T0, T0), (D, X, T1)],
        6 => &[(T0, X, X), (T1, T0, T0), (D, T0, T1)],
        // x², x³, x⁴, then x³·x⁴.
        7 => &[(T0, X, X), (T1, X, T0), (T0, T0, T0), (D, T1, T0)],
        8 => &[(T0, X, X), (T1, T0, T0), (D, T1, T1)],
        _ => &[],
    }
}

/// `z` written under mask register `k` (2 or 3; 1 is the lane mask).
fn masked(z: AsmRegisterZmm, k: u8) -> AsmRegisterZmm {
    match k {
        2 => z.k2(),
        3 => z.k3(),
        _ => unreachable!("only k2 and k3 hold comparison results"),
    }
}
