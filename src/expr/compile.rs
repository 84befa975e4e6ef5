//! Compiling lowered expressions into block programs.
//!
//! A [`Program`] is a straight-line list of vector instructions over registers of
//! [`BLOCK`] values: the expression DAG is walked once per chunk of grid points, and each
//! instruction is a tight loop over the chunk that the compiler vectorises. Identical
//! sub-expressions are computed once (hash-consing), registers are reused after their last
//! use (so the working set stays in cache), and sub-expressions that depend only on `t` and
//! constants are evaluated once per call rather than once per point.
//!
//! Semantics are exactly those of the tree-walking [`eval`](super::eval) — the same
//! operations in the same order, so results are bitwise equal (tested) — except that `if`
//! computes both branches and selects (values identical). Literal integer powers `u^k` with
//! |k| ≤ 16 are repeated multiplication in both.

use super::eval::sign;
use super::names::{slot_of, Slot};
use super::{Cmp, Expr};
use crate::fields::Fields;
use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// An expression the block compiler cannot take (the loader has already refused most such
/// expressions with a better message; these are what is left).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompileError {
    /// A name that is not t, a coordinate, rho or a gradient component.
    #[error("'{0}' is not a problem variable")]
    NotAVariable(String),
    /// A one-argument built-in called with another number of arguments.
    #[error("{0} takes one argument")]
    OneArgument(String),
    /// A call of an unknown function or with the wrong number of arguments.
    #[error("cannot compile a call of '{name}' with {arguments} argument(s)")]
    Call {
        /// The function.
        name: String,
        /// The arguments given.
        arguments: usize,
    },
}

mod fold;
pub use fold::SpanBounds;
mod jit;
mod ymm;
mod zmm;

pub use crate::fields::BLOCK;

/// Largest integer exponent evaluated by repeated multiplication.
const MAX_POWI: i32 = 16;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Un {
    Neg,
    Not,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Exp,
    Ln,
    Log10,
    Sqrt,
    Cbrt,
    Abs,
    Sign,
    Floor,
    Ceil,
    PowI(i32),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Bin {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
    Atan2,
    Min,
    Max,
    Cmp(Cmp),
    And,
    Or,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Node {
    Const(u64),
    Input(Slot),
    Un(Un, u32),
    Bin(Bin, u32, u32),
    Select(u32, u32, u32),
}

#[inline(always)]
fn truth(x: f64) -> bool {
    x != 0.0 && !x.is_nan()
}

#[inline(always)]
fn un(op: Un, a: f64) -> f64 {
    match op {
        Un::Neg => -a,
        Un::Not => (!truth(a)) as u8 as f64,
        Un::Sin => a.sin(),
        Un::Cos => a.cos(),
        Un::Tan => a.tan(),
        Un::Asin => a.asin(),
        Un::Acos => a.acos(),
        Un::Atan => a.atan(),
        Un::Sinh => a.sinh(),
        Un::Cosh => a.cosh(),
        Un::Tanh => a.tanh(),
        Un::Exp => a.exp(),
        Un::Ln => a.ln(),
        Un::Log10 => a.log10(),
        Un::Sqrt => a.sqrt(),
        Un::Cbrt => a.cbrt(),
        Un::Abs => a.abs(),
        Un::Sign => sign(a),
        Un::Floor => a.floor(),
        Un::Ceil => a.ceil(),
        Un::PowI(k) => a.powi(k),
    }
}

#[inline(always)]
fn bin(op: Bin, a: f64, b: f64) -> f64 {
    match op {
        Bin::Add => a + b,
        Bin::Sub => a - b,
        Bin::Mul => a * b,
        Bin::Div => a / b,
        Bin::Pow => a.powf(b),
        Bin::Atan2 => a.atan2(b),
        Bin::Min => {
            if b < a || b.is_nan() {
                b
            } else {
                a
            }
        }
        Bin::Max => {
            if b > a || b.is_nan() {
                b
            } else {
                a
            }
        }
        Bin::Cmp(c) => {
            let t = match c {
                Cmp::Lt => a < b,
                Cmp::Le => a <= b,
                Cmp::Gt => a > b,
                Cmp::Ge => a >= b,
                Cmp::Eq => a == b,
                Cmp::Ne => a != b,
            };
            t as u8 as f64
        }
        Bin::And => (truth(a) && truth(b)) as u8 as f64,
        Bin::Or => (truth(a) || truth(b)) as u8 as f64,
    }
}

/// An instruction operand.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Src {
    /// A vector register.
    Reg(u32),
    /// An input field (index into the program's input list).
    In(u32),
    /// A scalar (index into the per-call scalar table: t, constants, uniform values).
    Sc(u32),
    /// A precomputed per-point field (a hoisted sub-expression of the coordinates).
    Pre(u32),
}

#[derive(Clone, Copy, Debug)]
enum Op {
    Un(Un, Src),
    Bin(Bin, Src, Src),
    Select(Src, Src, Src),
}

#[derive(Clone, Copy, Debug)]
struct Instr {
    op: Op,
    dst: u32,
}

/// A compiled set of expressions evaluated together over blocks of points.
#[derive(Clone, Debug)]
pub struct Program {
    dim: usize,
    /// Slots read as vectors, in input order.
    inputs: Vec<Slot>,
    /// Scalar table layout: [t, constants…, uniform results…].
    constants: Vec<f64>,
    /// Uniform (t-only) computations: (op over scalar indices, destination scalar index).
    uniform: Vec<(Op, u32)>,
    n_scalars: usize,
    code: Vec<Instr>,
    n_regs: usize,
    outputs: Vec<Src>,
    uses_t: bool,
    /// Number of precomputed fields read ([`Src::Pre`]).
    n_pre: usize,
    /// For the per-block folding ([`fold`]): the producing instruction of each register
    /// operand, and of each output.
    producers: Vec<[u32; 3]>,
    out_producers: Vec<u32>,
    /// Over the blocks evaluated with folding on (shared by clones): instructions executed
    /// and instructions in the code. (Its address also names the program in the per-thread
    /// gate of [`fold::gate`].)
    fold_counts: Arc<[AtomicU64; 2]>,
    /// The instruction set of the block loops.
    simd: Simd,
    /// The program as native code (`None` where it could not be compiled), shared by clones.
    native: Option<Arc<jit::Native>>,
    /// The code generator of `native`.
    backend: Option<Backend>,
    /// Whether blocks run the native code (where it exists) rather than the interpreter.
    use_native: bool,
    /// Whether the per-block folding analysis runs before native code ([`NATIVE_FOLD_CALLS`]).
    native_fold: bool,
}

/// Native code runs a block of arithmetic faster than the folding analysis of it (measured:
/// the analysis of the series-A flux, 70 instructions, costs about 1.5 native evaluations
/// of the block, so folding its blocks outside the bump's support lost time); a library call
/// (`sin`, `exp`, …) costs a hundred times an arithmetic instruction natively. So with native
/// code, blocks are analysed only for programs with at least one call per this many
/// instructions, where folding can save more than it costs.
const NATIVE_FOLD_CALLS: usize = 64;

/// Most inputs, precomputed fields or outputs a program may have to be compiled to native
/// code (their pointers are passed in arrays of this size on the stack).
const MAX_NATIVE_PTRS: usize = 32;

/// A folded block is interpreted only if it executes less than this share (numerator,
/// denominator) of the program; otherwise the native code runs it whole. Per instruction
/// and point the native code was measured 1.2× faster than the AVX-512 interpreter and
/// 1.8× faster than the baseline one (BENCHMARKS.md, issue 18).
const FOLD_SHARE_AVX512: (usize, usize) = (4, 5);
const FOLD_SHARE_BASELINE: (usize, usize) = (1, 2);
/// Points from which a call of a program of t and the coordinates is first analysed as a
/// whole span ([`Program::constant_span`]).
const CONSTANT_SPAN: usize = 1024;

/// Which code generator made a [`Program`]'s native code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// Cranelift (the `jit` module): any program, two points at a time.
    Cranelift,
    /// Assembled AVX-512 code (the `zmm` module): programs without library calls on a CPU
    /// with AVX-512 F/DQ and BMI2, eight points at a time.
    Avx512,
    /// Assembled AVX2 code (the `ymm` module): the same programs on a CPU with AVX2 but
    /// without AVX-512, four points at a time.
    Avx2,
}

/// The instruction set a [`Program`]'s block loops are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    /// The crate's build target (SSE2 on a default x86-64 build).
    Baseline,
    /// AVX-512 (F, DQ, VL, BW) with AVX2, chosen at run time.
    Avx512,
}

impl Simd {
    /// The widest set this CPU runs.
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512dq")
                && std::is_x86_feature_detected!("avx512vl")
                && std::is_x86_feature_detected!("avx512bw")
                && std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma")
            {
                return Simd::Avx512;
            }
        }
        Simd::Baseline
    }
}

/// A program split for hoisting: sub-expressions of the coordinates alone (and constants)
/// computed once per grid point by `pre`, read by `main` as precomputed fields; and, if f
/// reads ρ or ∇ρ, its sub-expressions of t and x alone ([`Timed`]).
#[derive(Clone, Debug)]
pub struct Hoisted {
    /// The program of the flux, reading `pre`'s outputs.
    pub main: Program,
    /// The program of the hoisted sub-expressions (one output per precomputed field; none
    /// if only timed parts were found).
    pub pre: Program,
    /// The sub-expressions of t and the coordinates (no ρ, no ∇ρ), if any are worth it.
    pub timed: Option<Timed>,
}

/// The parts of a flux that depend on t and x but not on ρ or ∇ρ (a source term, a
/// time-dependent velocity): a caller that evaluates f several times at the same t (the
/// Runge–Kutta stages 2 and 3 of RK4 share t + dt/2, and the last stage of a step is the
/// first of the next) computes them once per distinct t and passes them in.
#[derive(Clone, Debug)]
pub struct Timed {
    /// The flux reading, as precomputed fields, first the outputs of [`Hoisted::pre`], then
    /// those of `fields`.
    pub main: Program,
    /// The timed sub-expressions (one output each), reading [`Hoisted::pre`]'s outputs as
    /// its precomputed fields.
    pub fields: Program,
}

/// Keep the `keep` costliest of the nodes `v` (in their original order).
fn keep_costliest(v: &mut Vec<u32>, cost: &[u32], keep: usize) {
    if v.len() > keep {
        v.sort_by_key(|&i| std::cmp::Reverse(cost[i as usize]));
        v.truncate(keep);
        v.sort_unstable();
    }
}

/// Work (in rough instruction costs) below which a sub-expression of x is not worth a
/// precomputed field (reading the field costs about as much as one cheap instruction).
const HOIST_MIN_COST: u32 = 3;

struct Builder {
    dim: usize,
    nodes: Vec<Node>,
    memo: HashMap<Node, u32>,
    /// Expression nodes already built (a shared sub-expression is walked once; its
    /// address is stable while the expressions being compiled are borrowed).
    built: HashMap<*const Expr, u32>,
}

impl Builder {
    fn intern(&mut self, n: Node) -> u32 {
        if let Some(&i) = self.memo.get(&n) {
            return i;
        }
        let i = self.nodes.len() as u32;
        self.nodes.push(n);
        self.memo.insert(n, i);
        i
    }
    fn constant(&mut self, v: f64) -> u32 {
        self.intern(Node::Const(v.to_bits()))
    }
    fn un(&mut self, op: Un, a: u32) -> u32 {
        self.intern(Node::Un(op, a))
    }
    fn bin(&mut self, op: Bin, a: u32, b: u32) -> u32 {
        // Commutative operations in a canonical order, so a*b and b*a are shared.
        let (a, b) = match op {
            Bin::Add | Bin::Mul if b < a => (b, a),
            _ => (a, b),
        };
        self.intern(Node::Bin(op, a, b))
    }

    fn build(&mut self, e: &Expr) -> Result<u32, CompileError> {
        if let Some(&i) = self.built.get(&(e as *const Expr)) {
            return Ok(i);
        }
        let i = self.build_node(e)?;
        self.built.insert(e as *const Expr, i);
        Ok(i)
    }

    fn build_node(&mut self, e: &Expr) -> Result<u32, CompileError> {
        Ok(match e {
            Expr::Num(v) => self.constant(*v),
            Expr::Var(name) => {
                let slot = slot_of(name, self.dim).ok_or_else(|| CompileError::NotAVariable(name.clone()))?;
                self.intern(Node::Input(slot))
            }
            Expr::Neg(a) => {
                let a = self.build(a)?;
                self.un(Un::Neg, a)
            }
            Expr::Not(a) => {
                let a = self.build(a)?;
                self.un(Un::Not, a)
            }
            Expr::Pow(x, y) => {
                let base = self.build(x)?;
                match **y {
                    Expr::Num(k) if k.fract() == 0.0 && k.abs() <= MAX_POWI as f64 => {
                        let k = k as i32;
                        match k {
                            0 => self.constant(1.0),
                            1 => base,
                            _ => self.un(Un::PowI(k), base),
                        }
                    }
                    _ => {
                        let y = self.build(y)?;
                        self.bin(Bin::Pow, base, y)
                    }
                }
            }
            Expr::Add(x, y)
            | Expr::Sub(x, y)
            | Expr::Mul(x, y)
            | Expr::Div(x, y)
            | Expr::Cmp(_, x, y)
            | Expr::And(x, y)
            | Expr::Or(x, y) => {
                let op = match e {
                    Expr::Add(..) => Bin::Add,
                    Expr::Sub(..) => Bin::Sub,
                    Expr::Mul(..) => Bin::Mul,
                    Expr::Div(..) => Bin::Div,
                    Expr::Cmp(c, ..) => Bin::Cmp(*c),
                    Expr::And(..) => Bin::And,
                    _ => Bin::Or,
                };
                let a = self.build(x)?;
                let b = self.build(y)?;
                self.bin(op, a, b)
            }
            Expr::Call(f, args) => {
                let ids = args.iter().map(|a| self.build(a)).collect::<Result<Vec<_>, _>>()?;
                let one = |op: Un, s: &mut Self| -> Result<u32, CompileError> {
                    match ids.as_slice() {
                        [a] => Ok(s.un(op, *a)),
                        _ => Err(CompileError::OneArgument(f.clone())),
                    }
                };
                match f.as_str() {
                    "sin" => one(Un::Sin, self)?,
                    "cos" => one(Un::Cos, self)?,
                    "tan" => one(Un::Tan, self)?,
                    "asin" => one(Un::Asin, self)?,
                    "acos" => one(Un::Acos, self)?,
                    "atan" => one(Un::Atan, self)?,
                    "sinh" => one(Un::Sinh, self)?,
                    "cosh" => one(Un::Cosh, self)?,
                    "tanh" => one(Un::Tanh, self)?,
                    "exp" => one(Un::Exp, self)?,
                    "ln" => one(Un::Ln, self)?,
                    "log10" => one(Un::Log10, self)?,
                    "sqrt" => one(Un::Sqrt, self)?,
                    "cbrt" => one(Un::Cbrt, self)?,
                    "abs" => one(Un::Abs, self)?,
                    "sign" => one(Un::Sign, self)?,
                    "floor" => one(Un::Floor, self)?,
                    "ceil" => one(Un::Ceil, self)?,
                    "atan2" if ids.len() == 2 => self.bin(Bin::Atan2, ids[0], ids[1]),
                    "min" | "max" if ids.len() >= 2 => {
                        let op = if f == "min" { Bin::Min } else { Bin::Max };
                        let mut acc = ids[0];
                        for &i in &ids[1..] {
                            // Not commutative under NaN: keep the order.
                            acc = self.intern(Node::Bin(op, acc, i));
                        }
                        acc
                    }
                    "norm" if !ids.is_empty() => {
                        // Same order of operations as the evaluator: ((a² + b²) + c²)…
                        let mut acc = self.bin(Bin::Mul, ids[0], ids[0]);
                        for &i in &ids[1..] {
                            let sq = self.bin(Bin::Mul, i, i);
                            acc = self.intern(Node::Bin(Bin::Add, acc, sq));
                        }
                        self.un(Un::Sqrt, acc)
                    }
                    "if" if ids.len() == 3 => self.intern(Node::Select(ids[0], ids[1], ids[2])),
                    other => {
                        return Err(CompileError::Call {
                            name: other.to_string(),
                            arguments: ids.len(),
                        })
                    }
                }
            }
        })
    }
}

impl Program {
    /// Compile lowered expressions (only problem variables, numbers and built-ins) for a
    /// problem of dimension `dim`.
    pub fn compile(exprs: &[Expr], dim: usize) -> Result<Program, CompileError> {
        let (nodes, roots) = Self::nodes(exprs, dim)?;
        Ok(Self::from_nodes(dim, &nodes, &roots, &[]))
    }

    /// [`compile`](Self::compile), with the maximal sub-expressions that depend on the
    /// coordinates alone (and cost at least a few instructions) moved into a second program
    /// evaluated once per grid point, and the maximal sub-expressions of t and x that f's
    /// parts reading ρ or ∇ρ use split off as [`Timed`] fields. `None` if there is nothing
    /// worth hoisting. The main programs' results are bitwise those of the plain one: the
    /// hoisted values are computed by the same operations, only earlier.
    pub fn compile_hoisted(exprs: &[Expr], dim: usize) -> Result<Option<Hoisted>, CompileError> {
        let (nodes, roots) = Self::nodes(exprs, dim)?;
        let mut live = vec![false; nodes.len()];
        for &r in &roots {
            live[r as usize] = true;
        }
        for i in (0..nodes.len()).rev() {
            if live[i] {
                for c in children(&nodes[i]) {
                    live[c as usize] = true;
                }
            }
        }
        // Per node: free of ρ and ∇ρ, reading t, reading a coordinate; spatial (the
        // coordinates and constants alone) is free of ρ and ∇ρ without t. Cost: the
        // instructions of the sub-expression (shared parts counted once per use).
        let mut rho_free = vec![false; nodes.len()];
        let mut reads_t = vec![false; nodes.len()];
        let mut reads_x = vec![false; nodes.len()];
        let mut cost = vec![0u32; nodes.len()];
        for (i, n) in nodes.iter().enumerate() {
            let kids = children(n);
            rho_free[i] = match n {
                Node::Const(_) | Node::Input(Slot::X(_)) | Node::Input(Slot::T) => true,
                Node::Input(_) => false,
                _ => kids.iter().all(|&c| rho_free[c as usize]),
            };
            reads_t[i] = matches!(n, Node::Input(Slot::T)) || kids.iter().any(|&c| reads_t[c as usize]);
            reads_x[i] = matches!(n, Node::Input(Slot::X(_))) || kids.iter().any(|&c| reads_x[c as usize]);
            let own: u32 = match n {
                Node::Const(_) | Node::Input(_) => 0,
                Node::Un(op, _) => match op {
                    Un::Neg | Un::Not | Un::Abs | Un::Sign | Un::Floor | Un::Ceil | Un::PowI(_) => 1,
                    _ => 10,
                },
                Node::Bin(op, ..) => match op {
                    Bin::Pow | Bin::Atan2 => 10,
                    Bin::Div => 4,
                    _ => 1,
                },
                Node::Select(..) => 1,
            };
            cost[i] = kids.iter().fold(own, |acc, &c| acc.saturating_add(cost[c as usize]));
        }
        let spatial: Vec<bool> = (0..nodes.len()).map(|i| rho_free[i] && !reads_t[i]).collect();
        // The nodes used by a root or by a live node outside the class `inside`.
        let wanted_by_others = |inside: &[bool]| {
            let mut wanted = vec![false; nodes.len()];
            for &r in &roots {
                wanted[r as usize] = true;
            }
            for (i, n) in nodes.iter().enumerate() {
                if live[i] && !inside[i] {
                    for c in children(n) {
                        wanted[c as usize] = true;
                    }
                }
            }
            wanted
        };
        let wanted_outside = wanted_by_others(&spatial);
        let worth = |i: usize| cost[i] >= HOIST_MIN_COST && !matches!(nodes[i], Node::Const(_) | Node::Input(_));
        let mut hoisted: Vec<u32> = (0..nodes.len())
            .filter(|&i| live[i] && spatial[i] && wanted_outside[i] && worth(i))
            .map(|i| i as u32)
            .collect();
        // Fields travel as `Fields` (at most MAX_DIM of them): keep the costliest.
        keep_costliest(&mut hoisted, &cost, crate::fields::MAX_DIM);

        // Timed: free of ρ and ∇ρ, reading both t and a coordinate, and wanted by a node
        // that reads ρ or ∇ρ (the maximal such sub-expressions).
        let wanted_by_rho = wanted_by_others(&rho_free);
        let mut timed: Vec<u32> = (0..nodes.len())
            .filter(|&i| live[i] && rho_free[i] && reads_t[i] && reads_x[i] && wanted_by_rho[i] && worth(i))
            .map(|i| i as u32)
            .collect();
        // A timed root (f free of ρ and ∇ρ altogether) gains nothing from the cache over
        // computing it: only parts of an f that reads ρ or ∇ρ are cached.
        timed.retain(|&i| !roots.contains(&i));
        keep_costliest(&mut timed, &cost, crate::fields::MAX_DIM.saturating_sub(hoisted.len()));

        if hoisted.is_empty() && timed.is_empty() {
            return Ok(None);
        }
        let timed = (!timed.is_empty()).then(|| {
            let all: Vec<u32> = hoisted.iter().chain(&timed).copied().collect();
            Timed {
                main: Self::from_nodes(dim, &nodes, &roots, &all),
                fields: Self::from_nodes(dim, &nodes, &timed, &hoisted),
            }
        });
        Ok(Some(Hoisted {
            main: Self::from_nodes(dim, &nodes, &roots, &hoisted),
            pre: Self::from_nodes(dim, &nodes, &hoisted, &[]),
            timed,
        }))
    }

    /// The expression DAG of `exprs` and its roots.
    fn nodes(exprs: &[Expr], dim: usize) -> Result<(Vec<Node>, Vec<u32>), CompileError> {
        let mut b = Builder {
            dim,
            nodes: Vec::new(),
            memo: HashMap::new(),
            built: HashMap::new(),
        };
        let roots = exprs.iter().map(|e| b.build(e)).collect::<Result<Vec<_>, _>>()?;
        Ok((b.nodes, roots))
    }

    /// The program computing `roots` of `nodes`, reading the nodes `pre` as precomputed
    /// fields (in that order) instead of computing them.
    fn from_nodes(dim: usize, nodes: &[Node], roots: &[u32], pre: &[u32]) -> Program {
        let mut src: Vec<Option<Src>> = vec![None; nodes.len()];
        for (k, &i) in pre.iter().enumerate() {
            src[i as usize] = Some(Src::Pre(k as u32));
        }
        // Reachability (not through precomputed nodes) and classification: constant,
        // uniform (t and constants), varying.
        let mut live = vec![false; nodes.len()];
        for &r in roots {
            live[r as usize] = true;
        }
        for i in (0..nodes.len()).rev() {
            if live[i] && src[i].is_none() {
                for c in children(&nodes[i]) {
                    live[c as usize] = true;
                }
            }
        }
        let mut varying = vec![false; nodes.len()];
        let mut uses_t = false;
        for (i, n) in nodes.iter().enumerate() {
            varying[i] = match n {
                _ if src[i].is_some() => true,
                Node::Const(_) => false,
                Node::Input(Slot::T) => {
                    uses_t |= live[i];
                    false
                }
                Node::Input(_) => true,
                _ => children(n).iter().any(|&c| varying[c as usize]),
            };
        }

        // Scalars: t, then constants, then uniform computations.
        let mut inputs: Vec<Slot> = Vec::new();
        let mut constants = Vec::new();
        let mut n_scalars = 1usize;
        for (i, n) in nodes.iter().enumerate() {
            if !live[i] || src[i].is_some() {
                continue;
            }
            match n {
                Node::Const(bits) => {
                    src[i] = Some(Src::Sc(n_scalars as u32));
                    constants.push(f64::from_bits(*bits));
                    n_scalars += 1;
                }
                Node::Input(Slot::T) => src[i] = Some(Src::Sc(0)),
                Node::Input(slot) => {
                    let k = match inputs.iter().position(|s| s == slot) {
                        Some(k) => k,
                        None => {
                            inputs.push(*slot);
                            inputs.len() - 1
                        }
                    };
                    src[i] = Some(Src::In(k as u32));
                }
                _ => {}
            }
        }
        let mut uniform = Vec::new();
        for (i, n) in nodes.iter().enumerate() {
            if live[i] && !varying[i] && src[i].is_none() {
                let op = op_of(n, &src);
                let dst = n_scalars as u32;
                n_scalars += 1;
                uniform.push((op, dst));
                src[i] = Some(Src::Sc(dst));
            }
        }

        // Vector code with register reuse after the last use.
        let order: Vec<usize> = (0..nodes.len()).filter(|&i| live[i] && src[i].is_none()).collect();
        let mut last_use = vec![0usize; nodes.len()];
        for (pos, &i) in order.iter().enumerate() {
            for c in children(&nodes[i]) {
                last_use[c as usize] = pos;
            }
        }
        for &r in roots {
            last_use[r as usize] = usize::MAX;
        }
        let mut free: Vec<u32> = Vec::new();
        let mut n_regs = 0u32;
        let mut code = Vec::with_capacity(order.len());
        for (pos, &i) in order.iter().enumerate() {
            let op = op_of(&nodes[i], &src);
            let dst = free.pop().unwrap_or_else(|| {
                n_regs += 1;
                n_regs - 1
            });
            code.push(Instr { op, dst });
            src[i] = Some(Src::Reg(dst));
            let mut kids = children(&nodes[i]);
            kids.sort_unstable();
            kids.dedup();
            for c in kids {
                if last_use[c as usize] == pos {
                    if let Some(Src::Reg(r)) = src[c as usize] {
                        free.push(r);
                    }
                }
            }
        }
        let outputs: Vec<Src> = roots
            .iter()
            .map(|&r| src[r as usize].expect("every root is placed"))
            .collect();
        let (producers, out_producers) = fold::producers(&code, &outputs, n_regs as usize);
        let calls = code.iter().filter(|i| jit::is_call(&i.op)).count();
        let native_fold = calls * NATIVE_FOLD_CALLS >= code.len();
        let (native, backend) = [Backend::Avx512, Backend::Avx2, Backend::Cranelift]
            .into_iter()
            .find_map(|b| native_code(b, &code, &outputs, inputs.len(), pre.len(), n_regs as usize).map(|n| (n, b)))
            .unzip();
        Program {
            dim,
            inputs,
            constants,
            uniform,
            n_scalars,
            code,
            n_regs: n_regs as usize,
            outputs,
            uses_t,
            n_pre: pre.len(),
            producers,
            out_producers,
            fold_counts: Arc::new([AtomicU64::new(0), AtomicU64::new(0)]),
            simd: Simd::detect(),
            use_native: native.is_some(),
            native,
            backend,
            native_fold,
        }
    }

    /// Over the blocks evaluated so far with folding: (instructions executed, instructions
    /// a plain evaluation executes).
    pub fn fold_counts(&self) -> (u64, u64) {
        // (Blocks the gate passed count as executed in full.)
        (
            self.fold_counts[0].load(Ordering::Relaxed),
            self.fold_counts[1].load(Ordering::Relaxed),
        )
    }

    /// The program's name in the per-thread folding gate.
    fn fold_id(&self) -> usize {
        Arc::as_ptr(&self.fold_counts) as *const u8 as usize
    }

    /// Number of precomputed fields the program reads.
    pub fn precomputed(&self) -> usize {
        self.n_pre
    }

    /// Number of outputs.
    pub fn outputs(&self) -> usize {
        self.outputs.len()
    }

    /// The variables the program reads (excluding t).
    pub fn inputs(&self) -> &[Slot] {
        &self.inputs
    }

    /// Whether the program reads t.
    pub fn uses_t(&self) -> bool {
        self.uses_t
    }

    /// Number of vector instructions per chunk.
    pub fn instructions(&self) -> usize {
        self.code.len()
    }

    /// Number of vector registers.
    pub fn registers(&self) -> usize {
        self.n_regs
    }

    /// Evaluate every output over `len` points: `outs[k][p]` for output k at point p. The
    /// inputs are the coordinates `x`, the values `rho` and the gradient `grad` (each may
    /// be empty if the program does not read it).
    pub fn eval(&self, t: f64, x: Fields<'_>, rho: &[f64], grad: Fields<'_>, outs: &mut [&mut [f64]]) {
        self.eval_pre(t, x, Fields::empty(), rho, grad, outs);
    }

    /// [`eval`](Self::eval) of a program that reads precomputed fields (the main program
    /// of [`Hoisted`]): `pre.axis(k)` holds field k at the same points as `x`.
    pub fn eval_pre(
        &self,
        t: f64,
        x: Fields<'_>,
        pre: Fields<'_>,
        rho: &[f64],
        grad: Fields<'_>,
        outs: &mut [&mut [f64]],
    ) {
        self.eval_with(t, x, pre, rho, grad, outs, true);
    }

    /// [`eval_pre`](Self::eval_pre), choosing whether blocks are folded: with `fold`, the
    /// ranges of each block's inputs are carried through the program first and what is
    /// constant over the block, or not needed, is not computed (see the `fold` module;
    /// results are bitwise the same either way).
    ///
    /// On x86-64 CPUs with AVX-512 (detected at run time) the same code runs compiled for
    /// 512-bit vectors; the operations and their order are the same (no contraction into
    /// fused multiply-adds, the same library calls), so the values are bitwise those of the
    /// baseline build ([`set_simd`](Self::set_simd) chooses, for tests).
    #[allow(clippy::too_many_arguments)]
    pub fn eval_with(
        &self,
        t: f64,
        x: Fields<'_>,
        pre: Fields<'_>,
        rho: &[f64],
        grad: Fields<'_>,
        outs: &mut [&mut [f64]],
        fold: bool,
    ) {
        self.eval_with_bounds(t, x, pre, rho, grad, outs, fold, None);
    }

    /// [`eval_with`](Self::eval_with) given, optionally, the ranges of `x` and `pre`
    /// ([`SpanBounds::of`] them, kept by a caller that evaluates the same points at many t),
    /// so that the analysis of a long span for one constant value need not read them
    /// again. The values are the same.
    #[allow(clippy::too_many_arguments)]
    pub fn eval_with_bounds(
        &self,
        t: f64,
        x: Fields<'_>,
        pre: Fields<'_>,
        rho: &[f64],
        grad: Fields<'_>,
        outs: &mut [&mut [f64]],
        fold: bool,
        bounds: Option<&SpanBounds>,
    ) {
        let fold = fold && self.code.len() >= fold::MIN_INSTRUCTIONS;
        assert!(
            pre.dim() >= self.n_pre,
            "the program reads {} precomputed fields, {} given",
            self.n_pre,
            pre.dim()
        );
        assert_eq!(
            outs.len(),
            self.outputs.len(),
            "one output slice per compiled expression"
        );
        let len = outs.first().map_or(0, |o| o.len());
        assert!(outs.iter().all(|o| o.len() == len));
        if fold && len >= CONSTANT_SPAN && self.constant_span(t, x, pre, bounds, outs) {
            self.fold_counts[1].fetch_add((len.div_ceil(BLOCK) * self.code.len()) as u64, Ordering::Relaxed);
            return;
        }
        let (executed, blocks) = SCRATCH.with(|cell| {
            let mut scratch = cell.borrow_mut();
            let need = self.n_regs * BLOCK + self.n_scalars;
            if scratch.len() < need {
                scratch.resize(need, 0.0);
            }
            let (regs, scalars) = scratch.split_at_mut(self.n_regs * BLOCK);
            let scalars = &mut scalars[..self.n_scalars];
            self.scalar_table(t, scalars);
            let scalars = &*scalars;
            fold::with_scratch(|fs| {
                let io = BlockIo {
                    x,
                    pre,
                    rho,
                    grad,
                    len,
                    fold,
                };
                #[cfg(target_arch = "x86_64")]
                if self.simd == Simd::Avx512 {
                    // SAFETY: `simd` is Avx512 only if this CPU has those features
                    // (`set_simd` and `Simd::detect` check).
                    return unsafe { self.blocks_avx512(regs, scalars, fs, &io, outs) };
                }
                self.blocks(regs, scalars, fs, &io, outs)
            })
        });
        if blocks > 0 {
            self.fold_counts[0].fetch_add(executed, Ordering::Relaxed);
            self.fold_counts[1].fetch_add(blocks * self.code.len() as u64, Ordering::Relaxed);
        }
    }

    /// For a long span of a program of t and the coordinates: if the analysis of the whole
    /// span ([`constant_outputs`](Self::constant_outputs)) proves every output one value,
    /// fill `outs` with those values (bitwise what the evaluation gives) and return true.
    /// A bump's exact solution is zero on the part of the box outside its support, where
    /// this replaces the evaluation of thousands of points by one pass over their
    /// coordinates; native code has no per-block folding of call-free programs to find it.
    /// Where spans keep being fruitless, the folding gate makes most of them skip the
    /// analysis (as it does for blocks).
    fn constant_span(
        &self,
        t: f64,
        x: Fields<'_>,
        pre: Fields<'_>,
        bounds: Option<&SpanBounds>,
        outs: &mut [&mut [f64]],
    ) -> bool {
        if !self.inputs.iter().all(|s| matches!(s, Slot::X(_))) {
            return false;
        }
        // Its own gate entry (the block folding's is the id itself; Arc addresses are even).
        let id = self.fold_id() | 1;
        if !fold::gate(id, None) {
            return false;
        }
        let mut vals = [0.0; MAX_NATIVE_PTRS];
        let hit = outs.len() <= vals.len()
            && match bounds {
                Some(b) => self.constant_outputs_within(t, b, &mut vals[..outs.len()]),
                None => self.constant_outputs(t, x, pre, &mut vals[..outs.len()]),
            };
        fold::gate(id, Some(hit));
        if hit {
            for (o, &v) in outs.iter_mut().zip(&vals) {
                o.fill(v);
            }
        }
        hit
    }

    /// Fill `scalars` (length `n_scalars`) with the scalar table at time t: t, the
    /// constants, then the uniform (t-only) results.
    fn scalar_table(&self, t: f64, scalars: &mut [f64]) {
        scalars[0] = t;
        scalars[1..=self.constants.len()].copy_from_slice(&self.constants);
        for (op, dst) in &self.uniform {
            let s = |x: Src| match x {
                Src::Sc(k) => scalars[k as usize],
                _ => unreachable!("uniform operations read scalars only"),
            };
            let v = match *op {
                Op::Un(u, a) => un(u, s(a)),
                Op::Bin(o, a, b) => bin(o, s(a), s(b)),
                Op::Select(c, a, b) => {
                    if truth(s(c)) {
                        s(a)
                    } else {
                        s(b)
                    }
                }
            };
            scalars[*dst as usize] = v;
        }
    }

    /// The instruction set the block loops run with.
    pub fn simd(&self) -> Simd {
        self.simd
    }

    /// Run the block loops with `simd` if this CPU has it (else the baseline); returns the
    /// set chosen. For tests comparing the builds, and for benchmarks.
    pub fn set_simd(&mut self, simd: Simd) -> Simd {
        self.simd = if simd == Simd::Avx512 {
            Simd::detect()
        } else {
            Simd::Baseline
        };
        self.simd
    }

    /// Whether the blocks run as native code (see the `jit` module).
    pub fn native(&self) -> bool {
        self.use_native
    }

    /// Run the blocks as native code (if the program could be compiled to it: returns
    /// whether it runs natively now) or through the interpreter. Values are bitwise the
    /// same; for tests and benchmarks.
    pub fn set_native(&mut self, on: bool) -> bool {
        self.use_native = on && self.native.is_some();
        self.use_native
    }

    /// Whether the AVX-512 back end covers this program ([`Backend::Avx512`]: no library
    /// calls, and the registers fit), whether or not this CPU runs it.
    pub fn avx512_covers(&self) -> bool {
        zmm::covers(&self.code, self.inputs.len(), self.n_pre, self.n_regs)
    }

    /// Whether the AVX2 back end covers this program ([`Backend::Avx2`]: no library calls,
    /// and not too many values), whether or not this CPU runs it.
    pub fn avx2_covers(&self) -> bool {
        ymm::covers(&self.code, self.inputs.len(), self.n_pre, self.n_regs)
    }

    /// The code generator of the program's native code (`None`: it has none).
    pub fn backend(&self) -> Option<Backend> {
        self.backend
    }

    /// Compile the native code with `backend` instead (if it covers the program and this
    /// machine: returns whether the program now has native code of that back end). Values
    /// are bitwise the same; for tests and benchmarks.
    pub fn set_backend(&mut self, backend: Backend) -> bool {
        if self.backend != Some(backend) {
            let n_inputs = self.inputs.len();
            match native_code(backend, &self.code, &self.outputs, n_inputs, self.n_pre, self.n_regs) {
                Some(n) => {
                    self.native = Some(n);
                    self.backend = Some(backend);
                    self.use_native = true;
                }
                None => return false,
            }
        }
        true
    }

    /// [`blocks`](Self::blocks) compiled for AVX-512.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx512bw,avx2,fma")]
    unsafe fn blocks_avx512(
        &self,
        regs: &mut [f64],
        scalars: &[f64],
        fs: &mut fold::Scratch,
        io: &BlockIo<'_>,
        outs: &mut [&mut [f64]],
    ) -> (u64, u64) {
        self.blocks(regs, scalars, fs, io, outs)
    }

    /// Run the program over every block of `io`'s points into `outs`; returns (instructions
    /// executed, blocks) of the folded blocks.
    #[inline(always)]
    fn blocks(
        &self,
        regs: &mut [f64],
        scalars: &[f64],
        fs: &mut fold::Scratch,
        io: &BlockIo<'_>,
        outs: &mut [&mut [f64]],
    ) -> (u64, u64) {
        let BlockIo {
            x,
            pre,
            rho,
            grad,
            len,
            fold,
        } = *io;
        // With native code, only programs that make library calls are analysed (the other
        // blocks count as executed in full).
        let analyse = fold && (self.native_fold || !self.use_native);
        let (mut executed, mut blocks) = (0u64, 0u64);
        let mut start = 0;
        while start < len {
            let n = BLOCK.min(len - start);
            let input = |k: u32| -> &[f64] {
                match self.inputs[k as usize] {
                    Slot::X(d) => &x.axis(d)[start..start + n],
                    Slot::Rho => &rho[start..start + n],
                    Slot::Grad(d) => &grad.axis(d)[start..start + n],
                    Slot::T => unreachable!("t is a scalar"),
                }
            };
            let field = |k: u32| -> &[f64] { &pre.axis(k as usize)[start..start + n] };
            let native = self.native.as_deref().filter(|_| self.use_native);
            // Interpreted with folding (Some(instructions executed)), or to be run whole.
            let folded = if analyse && fold::gate(self.fold_id(), None) {
                let (a, b) = match (native, self.simd) {
                    (None, _) => (1, 1),
                    (Some(_), Simd::Avx512) => FOLD_SHARE_AVX512,
                    (Some(_), Simd::Baseline) => FOLD_SHARE_BASELINE,
                };
                let most = (self.code.len() * a).div_ceil(b);
                let ran = self.run_chunk_folded(fs, regs, scalars, &input, &field, n, most);
                fold::gate(self.fold_id(), Some(ran.is_some_and(|r| r < most)));
                ran
            } else {
                None
            };
            if fold {
                executed += folded.unwrap_or(self.code.len()) as u64;
                blocks += 1;
            }
            if folded.is_none() {
                if let Some(native) = native {
                    let mut ins = [std::ptr::null::<f64>(); MAX_NATIVE_PTRS];
                    let mut pres = [std::ptr::null::<f64>(); MAX_NATIVE_PTRS];
                    let mut dsts = [std::ptr::null_mut::<f64>(); MAX_NATIVE_PTRS];
                    for (k, p) in ins.iter_mut().enumerate().take(self.inputs.len()) {
                        *p = input(k as u32).as_ptr();
                    }
                    for (k, p) in pres.iter_mut().enumerate().take(self.n_pre) {
                        *p = field(k as u32).as_ptr();
                    }
                    for (p, out) in dsts.iter_mut().zip(outs.iter_mut()) {
                        *p = out[start..start + n].as_mut_ptr();
                    }
                    // SAFETY: every pointer is the start of a slice of n values (inputs,
                    // fields: shared; outputs: distinct mutable slices, so no overlap), and
                    // `scalars` is this program's scalar table.
                    unsafe { native.run(n, &ins, &pres, scalars, &dsts) };
                    start += n;
                    continue;
                }
                self.run_chunk(regs, scalars, &input, &field, n);
            }
            for (o, out) in self.outputs.iter().zip(outs.iter_mut()) {
                let dst = &mut out[start..start + n];
                match *o {
                    Src::Reg(r) => dst.copy_from_slice(&regs[r as usize * BLOCK..][..n]),
                    Src::In(k) => dst.copy_from_slice(input(k)),
                    Src::Sc(k) => dst.fill(scalars[k as usize]),
                    Src::Pre(k) => dst.copy_from_slice(field(k)),
                }
            }
            start += n;
        }
        (executed, blocks)
    }

    /// Evaluate a single-output program at one point (slow path, for diagnostics).
    pub fn eval_point(&self, t: f64, x: &[f64], rho: f64, grad: &[f64]) -> Vec<f64> {
        let dim = self.dim;
        let mut xs = vec![0.0; dim.max(1)];
        xs[..x.len()].copy_from_slice(x);
        let mut gs = vec![0.0; dim.max(1)];
        gs[..grad.len()].copy_from_slice(grad);
        let mut outs = vec![vec![0.0; 1]; self.outputs.len()];
        let mut refs: Vec<&mut [f64]> = outs.iter_mut().map(|v| v.as_mut_slice()).collect();
        self.eval(
            t,
            Fields::new(&xs, 1, 0, 1),
            &[rho],
            Fields::new(&gs, 1, 0, 1),
            &mut refs,
        );
        outs.into_iter().map(|v| v[0]).collect()
    }

    #[inline(always)]
    fn run_chunk<'a>(
        &self,
        regs: &mut [f64],
        scalars: &[f64],
        input: &dyn Fn(u32) -> &'a [f64],
        field: &dyn Fn(u32) -> &'a [f64],
        n: usize,
    ) {
        let base = regs.as_mut_ptr();
        assert!(regs.len() >= self.n_regs * BLOCK);
        for ins in &self.code {
            let get = |s: Src| -> V<'_> {
                match s {
                    // SAFETY: register r occupies [r·BLOCK, r·BLOCK + n) inside `regs`
                    // (checked above); the destination register of an instruction is never
                    // one of its operands (it is allocated before they are released), so
                    // this shared view does not overlap the mutable one below.
                    Src::Reg(r) => V::S(unsafe { std::slice::from_raw_parts(base.add(r as usize * BLOCK), n) }),
                    Src::In(k) => V::S(input(k)),
                    Src::Sc(k) => V::C(scalars[k as usize]),
                    Src::Pre(k) => V::S(field(k)),
                }
            };
            // SAFETY: see above; `dst` is distinct from every operand register.
            let out = unsafe { std::slice::from_raw_parts_mut(base.add(ins.dst as usize * BLOCK), n) };
            exec(ins.op, get, out);
        }
    }
}

/// What [`Program::blocks`] reads: the inputs and the number of points.
#[derive(Clone, Copy)]
struct BlockIo<'a> {
    x: Fields<'a>,
    pre: Fields<'a>,
    rho: &'a [f64],
    grad: Fields<'a>,
    len: usize,
    fold: bool,
}

/// Compute one instruction's operation into `out`, reading its operands through `get`.
#[inline(always)]
fn exec<'v>(op: Op, get: impl Fn(Src) -> V<'v>, out: &mut [f64]) {
    match op {
        Op::Un(op, a) => run_un(op, get(a), out),
        Op::Bin(op, a, b) => run_bin(op, get(a), get(b), out),
        Op::Select(c, a, b) => select(get(c), get(a), get(b), out),
    }
}

/// `out = if c { a } else { b }` elementwise, one loop per kind of operand (so the loops
/// vectorise).
#[inline(always)]
fn select(c: V<'_>, a: V<'_>, b: V<'_>, out: &mut [f64]) {
    match c {
        V::C(c) => match if truth(c) { a } else { b } {
            V::S(v) => out.copy_from_slice(v),
            V::C(v) => out.fill(v),
        },
        V::S(c) => match (a, b) {
            (V::S(a), V::S(b)) => {
                for (((o, &c), &x), &y) in out.iter_mut().zip(c).zip(a).zip(b) {
                    *o = if truth(c) { x } else { y };
                }
            }
            (V::S(a), V::C(y)) => {
                for ((o, &c), &x) in out.iter_mut().zip(c).zip(a) {
                    *o = if truth(c) { x } else { y };
                }
            }
            (V::C(x), V::S(b)) => {
                for ((o, &c), &y) in out.iter_mut().zip(c).zip(b) {
                    *o = if truth(c) { x } else { y };
                }
            }
            (V::C(x), V::C(y)) => {
                for (o, &c) in out.iter_mut().zip(c) {
                    *o = if truth(c) { x } else { y };
                }
            }
        },
    }
}

thread_local! {
    static SCRATCH: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
}

#[derive(Clone, Copy)]
enum V<'a> {
    S(&'a [f64]),
    C(f64),
}

fn children(n: &Node) -> Vec<u32> {
    match *n {
        Node::Const(_) | Node::Input(_) => vec![],
        Node::Un(_, a) => vec![a],
        Node::Bin(_, a, b) => vec![a, b],
        Node::Select(c, a, b) => vec![c, a, b],
    }
}

fn op_of(n: &Node, src: &[Option<Src>]) -> Op {
    let s = |i: u32| src[i as usize].expect("operands are placed before their users");
    match *n {
        Node::Un(op, a) => Op::Un(op, s(a)),
        Node::Bin(op, a, b) => Op::Bin(op, s(a), s(b)),
        Node::Select(c, a, b) => Op::Select(s(c), s(a), s(b)),
        Node::Const(_) | Node::Input(_) => unreachable!("leaves are not instructions"),
    }
}

macro_rules! map1 {
    ($a:expr, $out:expr, |$x:ident| $body:expr) => {
        match $a {
            V::S(a) => {
                for (o, &$x) in $out.iter_mut().zip(a) {
                    *o = $body;
                }
            }
            V::C($x) => {
                let v = $body;
                $out.fill(v);
            }
        }
    };
}

macro_rules! map2 {
    ($a:expr, $b:expr, $out:expr, |$x:ident, $y:ident| $body:expr) => {
        match ($a, $b) {
            (V::S(a), V::S(b)) => {
                for ((o, &$x), &$y) in $out.iter_mut().zip(a).zip(b) {
                    *o = $body;
                }
            }
            (V::S(a), V::C($y)) => {
                for (o, &$x) in $out.iter_mut().zip(a) {
                    *o = $body;
                }
            }
            (V::C($x), V::S(b)) => {
                for (o, &$y) in $out.iter_mut().zip(b) {
                    *o = $body;
                }
            }
            (V::C($x), V::C($y)) => {
                let v = $body;
                $out.fill(v);
            }
        }
    };
}

#[inline(always)]
fn run_un(op: Un, a: V<'_>, out: &mut [f64]) {
    // The common cheap operations get their own loops (vectorised); the rest call libm.
    match op {
        Un::Neg => map1!(a, out, |x| -x),
        Un::Abs => map1!(a, out, |x| x.abs()),
        Un::Sqrt => map1!(a, out, |x| x.sqrt()),
        Un::Sign => map1!(a, out, |x| sign(x)),
        // Small integer powers as explicit products (powi with a run-time exponent is a
        // library call per element). The products are those of LLVM's own expansion of
        // powi by squaring, so the values are identical to `x.powi(k)`.
        Un::PowI(-1) => map1!(a, out, |x| 1.0 / x),
        Un::PowI(-2) => map1!(a, out, |x| 1.0 / (x * x)),
        Un::PowI(2) => map1!(a, out, |x| x * x),
        Un::PowI(3) => map1!(a, out, |x| x * x * x),
        Un::PowI(4) => map1!(a, out, |x| {
            let x2 = x * x;
            x2 * x2
        }),
        Un::PowI(5) => map1!(a, out, |x| {
            let x2 = x * x;
            x * (x2 * x2)
        }),
        Un::PowI(6) => map1!(a, out, |x| {
            let x2 = x * x;
            x2 * (x2 * x2)
        }),
        Un::PowI(7) => map1!(a, out, |x| {
            let x2 = x * x;
            x * x2 * (x2 * x2)
        }),
        Un::PowI(8) => map1!(a, out, |x| {
            let x2 = x * x;
            let x4 = x2 * x2;
            x4 * x4
        }),
        Un::PowI(k) => map1!(a, out, |x| x.powi(k)),
        _ => map1!(a, out, |x| un(op, x)),
    }
}

#[inline(always)]
fn run_bin(op: Bin, a: V<'_>, b: V<'_>, out: &mut [f64]) {
    match op {
        Bin::Add => map2!(a, b, out, |x, y| x + y),
        Bin::Sub => map2!(a, b, out, |x, y| x - y),
        Bin::Mul => map2!(a, b, out, |x, y| x * y),
        Bin::Div => map2!(a, b, out, |x, y| x / y),
        Bin::Min => map2!(a, b, out, |x, y| if y < x || y.is_nan() { y } else { x }),
        Bin::Max => map2!(a, b, out, |x, y| if y > x || y.is_nan() { y } else { x }),
        // Comparisons and logic without a per-element match on the operation (so the
        // loops vectorise); the values are those of `bin`.
        Bin::Cmp(Cmp::Lt) => map2!(a, b, out, |x, y| (x < y) as u8 as f64),
        Bin::Cmp(Cmp::Le) => map2!(a, b, out, |x, y| (x <= y) as u8 as f64),
        Bin::Cmp(Cmp::Gt) => map2!(a, b, out, |x, y| (x > y) as u8 as f64),
        Bin::Cmp(Cmp::Ge) => map2!(a, b, out, |x, y| (x >= y) as u8 as f64),
        Bin::Cmp(Cmp::Eq) => map2!(a, b, out, |x, y| (x == y) as u8 as f64),
        Bin::Cmp(Cmp::Ne) => map2!(a, b, out, |x, y| (x != y) as u8 as f64),
        Bin::And => map2!(a, b, out, |x, y| (truth(x) & truth(y)) as u8 as f64),
        Bin::Or => map2!(a, b, out, |x, y| (truth(x) | truth(y)) as u8 as f64),
        _ => map2!(a, b, out, |x, y| bin(op, x, y)),
    }
}

/// A program's native code by `backend`, if that back end covers it here.
fn native_code(
    backend: Backend,
    code: &[Instr],
    outputs: &[Src],
    n_inputs: usize,
    n_pre: usize,
    n_regs: usize,
) -> Option<Arc<jit::Native>> {
    if [n_inputs, n_pre, outputs.len()].iter().any(|&k| k > MAX_NATIVE_PTRS) {
        return None;
    }
    match backend {
        Backend::Avx512 => zmm::compile(code, outputs, n_inputs, n_pre, n_regs),
        Backend::Avx2 => ymm::compile(code, outputs, n_inputs, n_pre, n_regs),
        Backend::Cranelift => jit::compile(code, outputs, n_inputs, n_pre, n_regs),
    }
    .map(Arc::new)
}

#[cfg(test)]
mod tests {
    use super::super::{eval, parse};
    use super::*;

    #[test]
    fn min_and_max_propagate_nan_in_either_position() {
        for s in [
            "min(x, sqrt(-1 - x^2))",
            "min(sqrt(-1 - x^2), x)",
            "max(x, ln(-1 - x^2))",
            "max(ln(-1 - x^2), x, 2)",
        ] {
            let p = Program::compile(&[parse(s).unwrap()], 1).unwrap();
            assert!(p.eval_point(0.0, &[0.5], 0.0, &[0.0])[0].is_nan(), "{s}");
        }
    }

    #[test]
    fn small_integer_powers_equal_powi() {
        let mut state = 0x9e3779b97f4a7c15u64;
        let xs: Vec<f64> = (0..1000)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64 * 6.0 - 3.0
            })
            .collect();
        for k in -3..=9 {
            let mut out = vec![0.0; xs.len()];
            run_un(Un::PowI(k), V::S(&xs), &mut out);
            for (x, o) in xs.iter().zip(&out) {
                assert_eq!(o.to_bits(), x.powi(k).to_bits(), "{x}^{k}");
            }
        }
    }

    #[test]
    fn shares_subexpressions_and_hoists_t() {
        let e = parse("sin(x)*sin(x) + cos(t)*x + sin(x)").unwrap();
        let p = Program::compile(std::slice::from_ref(&e), 1).unwrap();
        // sin(x), sin·sin, cos(t)*x, two additions: cos(t) is a scalar.
        assert_eq!(p.instructions(), 5);
        assert!(p.uses_t());
        let xs: Vec<f64> = (0..600).map(|i| i as f64 * 0.01 - 3.0).collect();
        let mut out = vec![0.0; xs.len()];
        p.eval(
            0.3,
            Fields::new(&xs, xs.len(), 0, xs.len()),
            &[],
            Fields::new(&[], 0, 0, 0),
            &mut [&mut out],
        );
        for (x, o) in xs.iter().zip(&out) {
            let want = eval(&e, &|n| if n == "x" { Some(*x) } else { Some(0.3) }, &|_, _| None).unwrap();
            assert_eq!(*o, want);
        }
    }
}
