//! Native code for a [`Program`]: its instruction list compiled by Cranelift into one loop
//! over the points of a block, with every intermediate value in a machine register.
//!
//! The block interpreter of `compile` stores each instruction's result to memory and reads
//! it back for the next one; here the whole program is one loop body, two points per
//! iteration (128-bit vectors, the widest Cranelift lowers on x86-64) and a one-point loop
//! for an odd remainder. The operations, their operands and their order are exactly the
//! interpreter's — no contraction into fused multiply-adds, the same comparisons for `min`,
//! `max`, `sign` and `if`, the same products for small integer powers, and the other
//! functions (`sin`, `exp`, `^` with a non-integer exponent, …) called through the very
//! functions the interpreter uses — so the values are bitwise equal (tested against the
//! interpreter, which stays the oracle and the fallback where Cranelift does not run).

use super::{bin, un, Bin, Cmp, Instr, Op, Src, Un};
use cranelift_codegen::entity::packed_option::ReservedValue;
use cranelift_codegen::ir::condcodes::{FloatCC, IntCC};
use cranelift_codegen::ir::{types, AbiParam, Endianness, InstBuilder, MemFlags, Signature, Type, Value};
use cranelift_codegen::settings::{self, Configurable};
use cranelift_frontend::{FunctionBuilder, FunctionBuilderContext};
use cranelift_jit::{JITBuilder, JITModule};
use cranelift_module::{Linkage, Module};
use std::collections::HashMap;

/// The compiled loop: `(n, inputs, precomputed, scalars, outputs)`, each pointer an array
/// of base pointers (already offset to the block's first point), `n` points.
type Entry = unsafe extern "C" fn(u64, *const *const f64, *const *const f64, *const f64, *const *mut f64);

/// A program's native code, and what owns its memory: Cranelift's module, or (for the
/// AVX-512 code of the `zmm` module) a mapping of our own and the constants it reads.
pub(super) struct Native {
    entry: Entry,
    module: Option<JITModule>,
    _region: Option<Region>,
}

/// Executable memory holding assembled machine code, unmapped on drop.
struct Region {
    ptr: *mut libc::c_void,
    len: usize,
    /// The constant pool the code reads by absolute address.
    _pool: Box<[u64]>,
}

impl Drop for Region {
    fn drop(&mut self) {
        // SAFETY: `ptr` and `len` are exactly what mmap returned and was asked for; the
        // entry point into it is dropped with it (it is never handed out).
        unsafe { libc::munmap(self.ptr, self.len) };
    }
}

// SAFETY: the module is only kept to own the code's memory (freed on drop); after
// `finalize_definitions` the code is immutable and the entry point is a plain function
// that touches only the memory its arguments point to, so it may be called from any thread.
unsafe impl Send for Native {}
unsafe impl Sync for Native {}

impl std::fmt::Debug for Native {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Native { .. }")
    }
}

impl Drop for Native {
    fn drop(&mut self) {
        if let Some(m) = self.module.take() {
            // SAFETY: the entry point is dropped with `self`; no other reference to the
            // code exists (it is never handed out).
            unsafe { m.free_memory() };
        }
    }
}

impl Native {
    /// Native code from an assembler holding a function with the signature of [`Entry`]:
    /// mapped writable, assembled at its address, then made executable (never both).
    /// `None` if the assembler or the system refuses.
    pub(super) fn from_machine_code(mut a: iced_x86::code_asm::CodeAssembler, pool: Box<[u64]>) -> Option<Native> {
        let len = a.assemble(0).ok()?.len();
        // SAFETY: a fresh private anonymous mapping (no file, no address hint); checked below.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_PRIVATE | libc::MAP_ANONYMOUS,
                -1,
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return None;
        }
        let region = Region { ptr, len, _pool: pool };
        let bytes = a.assemble(ptr as u64).ok()?;
        if bytes.len() != len {
            return None;
        }
        // SAFETY: the mapping is `len` bytes, writable, and nothing else refers to it yet;
        // afterwards it becomes read-only and executable.
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), ptr as *mut u8, len);
            if libc::mprotect(ptr, len, libc::PROT_READ | libc::PROT_EXEC) != 0 {
                return None;
            }
        }
        // SAFETY: the code is a complete function with the signature of `Entry` (the
        // assembler's caller builds it so), now executable at `ptr`.
        let entry: Entry = unsafe { std::mem::transmute::<*mut libc::c_void, Entry>(ptr) };
        Some(Native {
            entry,
            module: None,
            _region: Some(region),
        })
    }

    /// Run the compiled loop over `n` points.
    ///
    /// # Safety
    /// Every pointer in `inputs`, `pre` and `outs` must be valid for `n` values (reads,
    /// resp. writes), the output ranges must not overlap the inputs, and `scalars` must
    /// hold the program's scalar table.
    pub(super) unsafe fn run(
        &self,
        n: usize,
        inputs: &[*const f64],
        pre: &[*const f64],
        scalars: &[f64],
        outs: &[*mut f64],
    ) {
        (self.entry)(n as u64, inputs.as_ptr(), pre.as_ptr(), scalars.as_ptr(), outs.as_ptr())
    }
}

macro_rules! unary_calls {
    ($($name:ident => $op:expr),* $(,)?) => {
        $(extern "C" fn $name(x: f64) -> f64 {
            un($op, x)
        })*
    };
}

unary_calls!(
    c_sin => Un::Sin, c_cos => Un::Cos, c_tan => Un::Tan, c_asin => Un::Asin,
    c_acos => Un::Acos, c_atan => Un::Atan, c_sinh => Un::Sinh, c_cosh => Un::Cosh,
    c_tanh => Un::Tanh, c_exp => Un::Exp, c_ln => Un::Ln, c_log10 => Un::Log10,
    c_cbrt => Un::Cbrt, c_floor => Un::Floor, c_ceil => Un::Ceil,
);

extern "C" fn c_pow(x: f64, y: f64) -> f64 {
    bin(Bin::Pow, x, y)
}

extern "C" fn c_atan2(x: f64, y: f64) -> f64 {
    bin(Bin::Atan2, x, y)
}

extern "C" fn c_powi(x: f64, k: f64) -> f64 {
    un(Un::PowI(k as i32), x)
}

/// Whether the native code computes `op` by a library call (not open-coded).
pub(super) fn is_call(op: &Op) -> bool {
    match *op {
        Op::Un(Un::PowI(k), _) => !matches!(k, -2 | -1 | 2..=8),
        Op::Un(u, _) => unary_call(u).is_some(),
        Op::Bin(b, _, _) => matches!(b, Bin::Pow | Bin::Atan2),
        Op::Select(..) => false,
    }
}

/// The library function an operation calls, if it is not open-coded.
fn unary_call(op: Un) -> Option<extern "C" fn(f64) -> f64> {
    Some(match op {
        Un::Sin => c_sin,
        Un::Cos => c_cos,
        Un::Tan => c_tan,
        Un::Asin => c_asin,
        Un::Acos => c_acos,
        Un::Atan => c_atan,
        Un::Sinh => c_sinh,
        Un::Cosh => c_cosh,
        Un::Tanh => c_tanh,
        Un::Exp => c_exp,
        Un::Ln => c_ln,
        Un::Log10 => c_log10,
        Un::Cbrt => c_cbrt,
        Un::Floor => c_floor,
        Un::Ceil => c_ceil,
        _ => return None,
    })
}

/// Compile `code` (with the program's outputs) to native code; `None` where Cranelift has
/// no back end for this machine or fails (the interpreter is used then).
pub(super) fn compile(code: &[Instr], outputs: &[Src], n_inputs: usize, n_pre: usize, n_regs: usize) -> Option<Native> {
    let mut flags = settings::builder();
    flags.set("opt_level", "speed").ok()?;
    let isa = cranelift_native::builder()
        .ok()?
        .finish(settings::Flags::new(flags))
        .ok()?;
    let mut module = JITModule::new(JITBuilder::with_isa(isa, cranelift_module::default_libcall_names()));
    let ptr = module.target_config().pointer_type();
    let mut ctx = module.make_context();
    let mut fctx = FunctionBuilderContext::new();
    let sig = &mut ctx.func.signature;
    sig.params.push(AbiParam::new(types::I64));
    for _ in 0..4 {
        sig.params.push(AbiParam::new(ptr));
    }
    let id = module
        .declare_function("block", Linkage::Local, &ctx.func.signature)
        .ok()?;
    let mut sig1 = module.make_signature();
    sig1.params.push(AbiParam::new(types::F64));
    sig1.returns.push(AbiParam::new(types::F64));
    let mut sig2 = sig1.clone();
    sig2.params.push(AbiParam::new(types::F64));
    Gen {
        b: FunctionBuilder::new(&mut ctx.func, &mut fctx),
        ptr,
        sig1,
        sig2,
        code,
        outputs,
        n_inputs,
        n_pre,
        n_regs,
        ins: Vec::new(),
        pre: Vec::new(),
        outs: Vec::new(),
        // (The scalar table's pointer is a function parameter, set in `body`.)
        scalars: Value::reserved_value(),
    }
    .body();
    module.define_function(id, &mut ctx).ok()?;
    module.clear_context(&mut ctx);
    module.finalize_definitions().ok()?;
    let f = module.get_finalized_function(id);
    // SAFETY: the function was built with exactly the signature of `Entry`.
    let entry: Entry = unsafe { std::mem::transmute::<*const u8, Entry>(f) };
    Some(Native {
        entry,
        module: Some(module),
        _region: None,
    })
}

/// The code generator of one program.
struct Gen<'a> {
    b: FunctionBuilder<'a>,
    ptr: Type,
    sig1: Signature,
    sig2: Signature,
    code: &'a [Instr],
    outputs: &'a [Src],
    n_inputs: usize,
    n_pre: usize,
    n_regs: usize,
    /// Base pointers of the inputs, precomputed fields and outputs (loaded on entry).
    ins: Vec<Value>,
    pre: Vec<Value>,
    outs: Vec<Value>,
    scalars: Value,
}

impl Gen<'_> {
    fn flags() -> MemFlags {
        MemFlags::new().with_notrap()
    }

    fn body(mut self) {
        let entry = self.b.create_block();
        self.b.append_block_params_for_function_params(entry);
        self.b.switch_to_block(entry);
        let p = self.b.block_params(entry).to_vec();
        let (n, ins, pre, scalars, outs) = (p[0], p[1], p[2], p[3], p[4]);
        self.scalars = scalars;
        let step = self.ptr.bytes() as i32;
        let fl = Self::flags();
        self.ins = (0..self.n_inputs)
            .map(|k| self.b.ins().load(self.ptr, fl, ins, k as i32 * step))
            .collect();
        self.pre = (0..self.n_pre)
            .map(|k| self.b.ins().load(self.ptr, fl, pre, k as i32 * step))
            .collect();
        self.outs = (0..self.outputs.len())
            .map(|k| self.b.ins().load(self.ptr, fl, outs, k as i32 * step))
            .collect();
        // Pairs of points, then one point if n is odd.
        let pairs = self.b.ins().band_imm(n, !1i64);
        let zero = self.b.ins().iconst(types::I64, 0);
        let after_pairs = self.counted_loop(types::F64X2, zero, pairs, 2);
        self.counted_loop(types::F64, after_pairs, n, 1);
        self.b.ins().return_(&[]);
        self.b.seal_all_blocks();
        self.b.finalize();
    }

    /// `for i in (from..to).step_by(width)`: the program on `width` points at i. Returns the
    /// value of `to` (for chaining), in the block after the loop.
    fn counted_loop(&mut self, ty: Type, from: Value, to: Value, width: i64) -> Value {
        let head = self.b.create_block();
        self.b.append_block_param(head, types::I64);
        let body = self.b.create_block();
        let exit = self.b.create_block();
        self.b.ins().jump(head, &[from.into()]);
        self.b.switch_to_block(head);
        let i = self.b.block_params(head)[0];
        let more = self.b.ins().icmp(IntCC::UnsignedLessThan, i, to);
        self.b.ins().brif(more, body, &[], exit, &[]);
        self.b.switch_to_block(body);
        self.points(ty, i);
        let next = self.b.ins().iadd_imm(i, width);
        self.b.ins().jump(head, &[next.into()]);
        self.b.switch_to_block(exit);
        to
    }

    fn splat(&mut self, ty: Type, x: f64) -> Value {
        let c = self.b.ins().f64const(x);
        if ty == types::F64 {
            c
        } else {
            self.b.ins().splat(ty, c)
        }
    }

    fn address(&mut self, base: Value, i: Value) -> Value {
        let off = self.b.ins().ishl_imm(i, 3);
        self.b.ins().iadd(base, off)
    }

    /// The program's body for the points at index `i` (`ty` is F64 or F64X2).
    fn points(&mut self, ty: Type, i: Value) {
        let fl = Self::flags();
        let mut regs: Vec<Option<Value>> = vec![None; self.n_regs];
        let mut loaded: HashMap<(bool, u32), Value> = HashMap::new();
        let mut scal: HashMap<u32, Value> = HashMap::new();
        let mut get = |g: &mut Self, s: Src, regs: &[Option<Value>]| -> Value {
            match s {
                Src::Reg(r) => regs[r as usize].expect("registers are written before they are read"),
                Src::In(k) | Src::Pre(k) => {
                    let pre = matches!(s, Src::Pre(_));
                    *loaded.entry((pre, k)).or_insert_with(|| {
                        let base = if pre { g.pre[k as usize] } else { g.ins[k as usize] };
                        let a = g.address(base, i);
                        g.b.ins().load(ty, fl, a, 0)
                    })
                }
                Src::Sc(k) => *scal.entry(k).or_insert_with(|| {
                    // (Read-only: the load, and its splat, may be hoisted out of the loop.)
                    let v = g.b.ins().load(types::F64, fl.with_readonly(), g.scalars, k as i32 * 8);
                    if ty == types::F64 {
                        v
                    } else {
                        g.b.ins().splat(ty, v)
                    }
                }),
            }
        };
        for ins in self.code {
            let v = match ins.op {
                Op::Un(op, a) => {
                    let a = get(self, a, &regs);
                    self.unary(ty, op, a)
                }
                Op::Bin(op, a, c) => {
                    let a = get(self, a, &regs);
                    let c = get(self, c, &regs);
                    self.binary(ty, op, a, c)
                }
                Op::Select(c, a, e) => {
                    let c = get(self, c, &regs);
                    let a = get(self, a, &regs);
                    let e = get(self, e, &regs);
                    let m = self.truth(ty, c);
                    self.select(ty, m, a, e)
                }
            };
            regs[ins.dst as usize] = Some(v);
        }
        for (k, &o) in self.outputs.iter().enumerate() {
            let v = get(self, o, &regs);
            let a = self.address(self.outs[k], i);
            self.b.ins().store(fl, v, a, 0);
        }
    }

    /// A comparison result (i8 for F64, a lane mask for F64X2).
    fn cmp(&mut self, cc: FloatCC, a: Value, b: Value) -> Value {
        self.b.ins().fcmp(cc, a, b)
    }

    /// `x != 0 && !x.is_nan()`, as a mask (two comparisons: Cranelift does not lower the
    /// ordered "not equal" on x86-64 vectors).
    fn truth(&mut self, ty: Type, x: Value) -> Value {
        let z = self.splat(ty, 0.0);
        let ne = self.cmp(FloatCC::NotEqual, x, z);
        let ordered = self.cmp(FloatCC::Ordered, x, x);
        self.b.ins().band(ne, ordered)
    }

    fn select(&mut self, ty: Type, m: Value, a: Value, b: Value) -> Value {
        if ty == types::F64 {
            self.b.ins().select(m, a, b)
        } else {
            let m = self
                .b
                .ins()
                .bitcast(ty, MemFlags::new().with_endianness(Endianness::Little), m);
            self.b.ins().bitselect(m, a, b)
        }
    }

    /// A mask as 1.0 (true) or 0.0.
    fn boolean(&mut self, ty: Type, m: Value) -> Value {
        let (one, zero) = (self.splat(ty, 1.0), self.splat(ty, 0.0));
        self.select(ty, m, one, zero)
    }

    /// Call `f` on every lane.
    fn call(&mut self, ty: Type, f: *const u8, args: &[Value]) -> Value {
        let sig = if args.len() == 1 {
            self.sig1.clone()
        } else {
            self.sig2.clone()
        };
        let sr = self.b.import_signature(sig);
        let fp = self.b.ins().iconst(self.ptr, f as usize as i64);
        if ty == types::F64 {
            let c = self.b.ins().call_indirect(sr, fp, args);
            return self.b.inst_results(c)[0];
        }
        let mut lanes = Vec::new();
        for lane in 0..2u8 {
            let xs: Vec<Value> = args.iter().map(|&a| self.b.ins().extractlane(a, lane)).collect();
            let c = self.b.ins().call_indirect(sr, fp, &xs);
            lanes.push(self.b.inst_results(c)[0]);
        }
        let v = self.b.ins().splat(ty, lanes[0]);
        self.b.ins().insertlane(v, lanes[1], 1)
    }

    fn unary(&mut self, ty: Type, op: Un, x: Value) -> Value {
        match op {
            Un::Neg => self.b.ins().fneg(x),
            Un::Abs => self.b.ins().fabs(x),
            Un::Sqrt => self.b.ins().sqrt(x),
            Un::Not => {
                let t = self.truth(ty, x);
                let (zero, one) = (self.splat(ty, 0.0), self.splat(ty, 1.0));
                self.select(ty, t, zero, one)
            }
            Un::Sign => {
                // 1 if x > 0, −1 if x < 0, else x·0 (±0, or NaN).
                let z = self.splat(ty, 0.0);
                let xz = self.b.ins().fmul(x, z);
                let lt = self.cmp(FloatCC::LessThan, x, z);
                let m1 = self.splat(ty, -1.0);
                let s = self.select(ty, lt, m1, xz);
                let gt = self.cmp(FloatCC::GreaterThan, x, z);
                let p1 = self.splat(ty, 1.0);
                self.select(ty, gt, p1, s)
            }
            // The products of `run_un` (those of powi's expansion by squaring).
            Un::PowI(-1) => {
                let one = self.splat(ty, 1.0);
                self.b.ins().fdiv(one, x)
            }
            Un::PowI(-2) => {
                let one = self.splat(ty, 1.0);
                let x2 = self.b.ins().fmul(x, x);
                self.b.ins().fdiv(one, x2)
            }
            Un::PowI(2) => self.b.ins().fmul(x, x),
            Un::PowI(3) => {
                let x2 = self.b.ins().fmul(x, x);
                self.b.ins().fmul(x2, x)
            }
            Un::PowI(4) => {
                let x2 = self.b.ins().fmul(x, x);
                self.b.ins().fmul(x2, x2)
            }
            Un::PowI(5) => {
                let x2 = self.b.ins().fmul(x, x);
                let x4 = self.b.ins().fmul(x2, x2);
                self.b.ins().fmul(x, x4)
            }
            Un::PowI(6) => {
                let x2 = self.b.ins().fmul(x, x);
                let x4 = self.b.ins().fmul(x2, x2);
                self.b.ins().fmul(x2, x4)
            }
            Un::PowI(7) => {
                let x2 = self.b.ins().fmul(x, x);
                let x3 = self.b.ins().fmul(x, x2);
                let x4 = self.b.ins().fmul(x2, x2);
                self.b.ins().fmul(x3, x4)
            }
            Un::PowI(8) => {
                let x2 = self.b.ins().fmul(x, x);
                let x4 = self.b.ins().fmul(x2, x2);
                self.b.ins().fmul(x4, x4)
            }
            Un::PowI(k) => {
                let kv = self.splat(ty, k as f64);
                self.call(ty, c_powi as *const u8, &[x, kv])
            }
            op => {
                let f = unary_call(op).expect("every other unary operation is a library call");
                self.call(ty, f as *const u8, &[x])
            }
        }
    }

    fn binary(&mut self, ty: Type, op: Bin, x: Value, y: Value) -> Value {
        match op {
            Bin::Add => self.b.ins().fadd(x, y),
            Bin::Sub => self.b.ins().fsub(x, y),
            Bin::Mul => self.b.ins().fmul(x, y),
            Bin::Div => self.b.ins().fdiv(x, y),
            Bin::Pow => self.call(ty, c_pow as *const u8, &[x, y]),
            Bin::Atan2 => self.call(ty, c_atan2 as *const u8, &[x, y]),
            // `if y < x || y.is_nan() { y } else { x }`, and the same with > for max.
            Bin::Min | Bin::Max => {
                let cc = if op == Bin::Min {
                    FloatCC::LessThan
                } else {
                    FloatCC::GreaterThan
                };
                let c1 = self.cmp(cc, y, x);
                let c2 = self.cmp(FloatCC::Unordered, y, y);
                let m = self.b.ins().bor(c1, c2);
                self.select(ty, m, y, x)
            }
            Bin::Cmp(c) => {
                let cc = match c {
                    Cmp::Lt => FloatCC::LessThan,
                    Cmp::Le => FloatCC::LessThanOrEqual,
                    Cmp::Gt => FloatCC::GreaterThan,
                    Cmp::Ge => FloatCC::GreaterThanOrEqual,
                    Cmp::Eq => FloatCC::Equal,
                    Cmp::Ne => FloatCC::NotEqual,
                };
                let m = self.cmp(cc, x, y);
                self.boolean(ty, m)
            }
            Bin::And | Bin::Or => {
                let (a, b) = (self.truth(ty, x), self.truth(ty, y));
                let m = if op == Bin::And {
                    self.b.ins().band(a, b)
                } else {
                    self.b.ins().bor(a, b)
                };
                self.boolean(ty, m)
            }
        }
    }
}
