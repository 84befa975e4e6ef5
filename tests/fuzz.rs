//! Random-input fuzzing of the problem-file loader and of the expression pipeline
//! (parse → lower → simplify → diff → compile → evaluate), as ignored tests run by name for a
//! set time. This is the stand-in for `cargo fuzz`, which needs a nightly toolchain that this
//! project's machines do not have (see README, "Fuzzing").
//!
//!     FUZZ_SECONDS=600 cargo test --release --test fuzz -- --ignored --nocapture
//!
//! Inputs come from a seeded generator (the seed is printed, so a failure can be replayed
//! with FUZZ_SEED): grammar-built expressions and problem files, then byte-level mutations
//! (insert, delete, duplicate, swap, replace with TOML/expression tokens). What must hold:
//! nothing panics; a loader error is a `LoadError` with a message; an expression that
//! compiles evaluates, compiled, to exactly what the tree-walker gives (bitwise; NaN for NaN).

use kpde::expr::{diff, eval, parse, Allowed, Definitions, Program};
use kpde::problem::load::{load_str, Overrides};
use kpde::rhs::Fields;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn pick<'a>(&mut self, v: &[&'a str]) -> &'a str {
        v[self.below(v.len())]
    }
}

const ATOMS: &[&str] = &[
    "x", "y", "t", "rho", "rho_x", "rho_y", "1", "0", "2.5", "9/16", "pi", "e", "a", "-1",
];
const FUNCS: &[&str] = &[
    "sin", "cos", "exp", "ln", "sqrt", "abs", "sign", "tanh", "atan", "floor", "cbrt",
];
const TOKENS: &[&str] = &[
    "(", ")", ",", "+", "-", "*", "/", "^", "<", ">=", "==", "&&", "||", "!", "if(", "max(", "min(", "norm(", "diff(",
    "g(", "x", "rho_z", "1e308", "1e-320", "0", "NaN", "\"", "=", "[", "]", "\n", "#", "dim", "[pde]", "f = ", "2^-12",
    ".", "e", "∂", "\u{0}",
];

fn expr(r: &mut Rng, depth: usize) -> String {
    if depth == 0 || r.below(4) == 0 {
        return r.pick(ATOMS).to_string();
    }
    match r.below(9) {
        0 => format!("{} + {}", expr(r, depth - 1), expr(r, depth - 1)),
        1 => format!("({}) * {}", expr(r, depth - 1), expr(r, depth - 1)),
        2 => format!("{} / ({})", expr(r, depth - 1), expr(r, depth - 1)),
        3 => format!("({})^{}", expr(r, depth - 1), r.pick(&["2", "3", "-1", "0.5", "x"])),
        4 => format!("{}({})", r.pick(FUNCS), expr(r, depth - 1)),
        5 => format!(
            "if({} < {}, {}, {})",
            expr(r, 1),
            expr(r, 1),
            expr(r, depth - 1),
            expr(r, depth - 1)
        ),
        6 => format!("max({}, {}, {})", expr(r, depth - 1), expr(r, 1), expr(r, 1)),
        7 => format!("g({}, {})", expr(r, depth - 1), expr(r, 1)),
        _ => format!("diff({}, {})", expr(r, depth - 1), r.pick(&["x", "rho", "rho_x", "t"])),
    }
}

fn mutate(r: &mut Rng, s: &str) -> String {
    let mut b: Vec<char> = s.chars().collect();
    for _ in 0..1 + r.below(4) {
        let i = r.below(b.len() + 1);
        match r.below(5) {
            0 if !b.is_empty() => {
                b.remove(i.min(b.len() - 1));
            }
            1 => {
                let tok: Vec<char> = r.pick(TOKENS).chars().collect();
                for (k, c) in tok.into_iter().enumerate() {
                    b.insert((i + k).min(b.len()), c);
                }
            }
            2 if b.len() > 2 => {
                let j = r.below(b.len());
                let k = i.min(b.len() - 1);
                b.swap(j, k);
            }
            3 if !b.is_empty() => {
                let j = r.below(b.len());
                let len = r.below(8).min(b.len() - j);
                let piece: Vec<char> = b[j..j + len].to_vec();
                for (k, c) in piece.into_iter().enumerate() {
                    b.insert((i + k).min(b.len()), c);
                }
            }
            _ => {}
        }
    }
    b.into_iter().collect()
}

fn budget() -> (Duration, u64) {
    let secs = std::env::var("FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let seed = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
                | 1
        });
    (Duration::from_secs(secs), seed)
}

const BASE: &str = r#"title = "fuzz"
dim = 2
[pde]
f = "0.5*rho_x - a*rho_y + g(x, t)"
initial = "max(0, 1 - (x^2 + y^2)/0.25)^5"
exact = "max(0, 1 - ((x - 0.5*t)^2 + (y + a*t)^2)/0.25)^5"
[params]
a = 0.25
[functions]
"g(u, v)" = "0*u*v"
[domain]
lower = [-1, -1]
upper = [1, 1]
t_end = 0.1
[discretisation]
h = "2^-4"
eps = "2^-2"
[time]
cfl = 0.8
"#;

#[test]
#[ignore]
fn fuzz_problem_loader() {
    let (time, seed) = budget();
    println!("fuzz_problem_loader: seed {seed}, {} s", time.as_secs());
    let mut r = Rng(seed);
    let start = Instant::now();
    let (mut n, mut ok) = (0u64, 0u64);
    while start.elapsed() < time {
        let mut text = BASE.to_string();
        for _ in 0..1 + r.below(3) {
            text = mutate(&mut r, &text);
        }
        if r.below(3) == 0 {
            // Replace an expression by a random one.
            text = text.replacen("0.5*rho_x - a*rho_y + g(x, t)", &expr(&mut r, 4), 1);
        }
        let res = catch_unwind(AssertUnwindSafe(|| load_str(&text, "fuzz.kpde", &Overrides::default())));
        match res {
            Err(_) => panic!("the loader panicked on (seed {seed}, case {n}):\n{text}"),
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => assert!(!e.message.is_empty(), "empty message ({e:?}) for:\n{text}"),
        }
        n += 1;
    }
    println!("fuzz_problem_loader: {n} inputs, {ok} loaded, no panic");
}

#[test]
#[ignore]
fn fuzz_expression_pipeline() {
    let (time, seed) = budget();
    println!("fuzz_expression_pipeline: seed {seed}, {} s", time.as_secs());
    let mut r = Rng(seed);
    let mut defs = Definitions::new(2);
    defs.add_param("a", 0.75).unwrap();
    defs.add_helper("g(u, v)", "u*v - sin(u) + max(u, v)^2").unwrap();
    defs.check_helpers().unwrap();
    let pts: Vec<[f64; 6]> = (0..40)
        .map(|_| {
            let mut v = [0.0; 6];
            for x in v.iter_mut() {
                *x = (r.next() >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0;
            }
            v
        })
        .collect();
    let start = Instant::now();
    let (mut n, mut compiled) = (0u64, 0u64);
    while start.elapsed() < time {
        let mut text = expr(&mut r, 5);
        if r.below(2) == 0 {
            text = mutate(&mut r, &text);
        }
        if let Ok(trace) = std::env::var("FUZZ_TRACE") {
            std::fs::write(trace, &text).unwrap();
        }
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            let Ok(e) = parse(&text) else { return None };
            let Ok(low) = defs.lower(&e, Allowed::FLUX) else {
                return None;
            };
            let d = diff(&low, "x");
            let prog = Program::compile(&[low.clone(), d.clone()], 2).ok()?;
            Some((low, d, prog))
        }));
        let Ok(res) = outcome else {
            panic!("the expression pipeline panicked on (seed {seed}, case {n}): {text}")
        };
        if let Some((low, d, prog)) = res {
            compiled += 1;
            let np = pts.len();
            let col = |k: usize| pts.iter().map(|p| p[k]).collect::<Vec<_>>();
            let xs = [col(1), col(2)].concat();
            let rho = col(3);
            let gr = [col(4), col(5)].concat();
            let t = 0.3;
            let mut o1 = vec![0.0; np];
            let mut o2 = vec![0.0; np];
            prog.eval(
                t,
                Fields::new(&xs, np, 0, np),
                &rho,
                Fields::new(&gr, np, 0, np),
                &mut [&mut o1, &mut o2],
            );
            for (p, (a, b)) in pts.iter().zip(o1.iter().zip(&o2)) {
                let vars = |name: &str| match name {
                    "t" => Some(t),
                    "x" => Some(p[1]),
                    "y" => Some(p[2]),
                    "rho" => Some(p[3]),
                    "rho_x" => Some(p[4]),
                    "rho_y" => Some(p[5]),
                    _ => None,
                };
                for (got, e) in [(*a, &low), (*b, &d)] {
                    let want = eval(e, &vars, &|_, _| None).unwrap();
                    // Bitwise: the compiled code performs the tree's operations in its order.
                    let same = (got.is_nan() && want.is_nan()) || got.to_bits() == want.to_bits();
                    assert!(
                        same,
                        "seed {seed} case {n}: {text}\n→ {e}\ncompiled {got} vs tree {want} at {p:?}"
                    );
                }
            }
        }
        n += 1;
    }
    println!("fuzz_expression_pipeline: {n} inputs, {compiled} compiled and checked, no panic, no mismatch");
}
