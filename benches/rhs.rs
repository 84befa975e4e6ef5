//! Criterion benches: the machine's multiply-add peak (an FMA micro-kernel), the convolution
//! engines per dimension and stencil half-width m, and one RK4 step of the series-A problem
//! from the problem file and from hand-written Rust.
//!
//!     cargo bench --bench rhs
//!     cargo bench --bench rhs -- engines/1d     (a subset)
//!     cargo bench --bench rhs -- csv            (snapshot text: a 769² grid, two columns)
//!     cargo bench --bench rhs -- small_stencils (reproducing stencils against memory traffic)
//!
//! Throughput is reported in multiply-adds ("elements"): for the engines (n + 1) per (k, −k)
//! pair and grid point, the direct sum's count, so the FFT figures are direct-equivalent.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use kpde::grid::Grid;
use kpde::kernel::Kernel;
use kpde::problem::benchmarks::{burgers, kernel, Series};
use kpde::rhs::SemiDiscrete;
use kpde::stencil::{ConvolutionEngine, DirectEngine, DirectIsa, FftEngine, Needs, Stencil};
use std::hint::black_box;
use std::time::Duration;

/// 16 independent FMA chains of 4 lanes: enough to cover the FMA latency on two ports.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_kernel(iters: usize, seed: f64) -> f64 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_pd(1.000000001);
    let b = _mm256_set1_pd(seed * 1e-9);
    let mut acc = [_mm256_set1_pd(seed); 16];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_pd(*x, a, b);
        }
    }
    let mut s = _mm256_setzero_pd();
    for x in acc {
        s = _mm256_add_pd(s, x);
    }
    let mut out = [0.0; 4];
    _mm256_storeu_pd(out.as_mut_ptr(), s);
    out.iter().sum()
}

fn peak(c: &mut Criterion) {
    let mut g = c.benchmark_group("peak");
    let iters = 1 << 16;
    // Multiply-adds per call: iters × 16 chains × 4 lanes.
    g.throughput(Throughput::Elements((iters * 64) as u64));
    #[cfg(target_arch = "x86_64")]
    if kpde::stencil::fma_available() {
        g.bench_function("fma_one_core", |b| {
            // SAFETY: AVX2 and FMA were detected.
            b.iter(|| unsafe { fma_kernel(black_box(iters), black_box(1.0)) })
        });
    }
    g.finish();
}

fn state(grid: &Grid) -> Vec<f64> {
    let mut x = vec![0.0; grid.dim()];
    (0..grid.len())
        .map(|i| {
            grid.point(i, &mut x);
            let r2: f64 = x.iter().map(|v| v * v).sum();
            (1.0 - r2).max(0.0).powi(3) + 0.1 * (7.0 * x[0]).sin()
        })
        .collect()
}

fn engines(c: &mut Criterion) {
    let cases: &[(usize, f64, &[usize])] = &[
        (1, 2f64.powi(-14), &[2, 8, 32, 128, 512, 1024]),
        (2, 2f64.powi(-8), &[2, 4, 8, 16, 32, 64]),
        (3, 2f64.powi(-5), &[2, 4, 8]),
    ];
    for &(dim, h, ms) in cases {
        let mut g = c.benchmark_group(format!("engines/{dim}d"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2));
        let grid = Grid::new(&vec![-1.0; dim], &vec![1.0; dim], h).unwrap();
        let rho = state(&grid);
        let kernel = Kernel::wendland(dim, 2, 4).unwrap();
        let n = grid.len();
        for &m in ms {
            // Half-width m: offsets with |k| h < ε, so ε slightly above m·h.
            let eps = (m as f64 + 0.5) * h;
            let st = Stencil::new(&kernel, h, eps);
            let work = n as u64 * st.pairs() as u64 * (dim as u64 + 1);
            g.throughput(Throughput::Elements(work));
            let needs = Needs::all(dim);
            let mut v = vec![0.0; n];
            let mut gr = vec![0.0; dim * n];
            let direct_ok = work < 4_000_000_000;
            if direct_ok {
                let mut e = DirectEngine::new(&grid, &st);
                g.bench_with_input(BenchmarkId::new("direct", m), &m, |b, _| {
                    b.iter(|| e.apply(black_box(&rho), &needs, &mut v, &mut gr))
                });
                // The AVX2 path beside the AVX-512 one (where this CPU has both).
                if e.isa() == DirectIsa::Avx512 && e.set_isa(DirectIsa::Avx2) == DirectIsa::Avx2 {
                    g.bench_with_input(BenchmarkId::new("direct-avx2", m), &m, |b, _| {
                        b.iter(|| e.apply(black_box(&rho), &needs, &mut v, &mut gr))
                    });
                }
            }
            let mut f = FftEngine::new(&grid, &st);
            g.bench_with_input(BenchmarkId::new("fft", m), &m, |b, _| {
                b.iter(|| f.apply(black_box(&rho), &needs, &mut v, &mut gr))
            });
        }
        g.finish();
    }
}

fn rk4_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("rk4_step_series_a");
    g.sample_size(20).measurement_time(Duration::from_secs(3));
    let (h, eps) = (2f64.powi(-12), 2f64.powi(-7));
    let native = burgers(Series::A);
    let file = kpde::problem::load::load_file(
        "problems/burgers.kpde".as_ref(),
        &kpde::problem::load::Overrides::default(),
    )
    .unwrap();
    for (name, problem) in [("native", &native), ("file", &file.problem)] {
        let grid = problem.grid(h).unwrap();
        let mut semi = SemiDiscrete::new(grid.clone(), &kernel(Series::A), eps, problem.flux.clone());
        let y0: Vec<f64> = (0..grid.len())
            .map(|i| problem.initial.at(0.0, &[grid.coord(0, i)]))
            .collect();
        let mut it = kpde::integrate::Integrator::new(kpde::integrate::Tableau::rk4(), 0.0, y0);
        it.step(&mut semi, 1e-4);
        g.bench_function(name, |b| b.iter(|| it.step(&mut semi, 1e-4)));
    }
    g.finish();
}

/// Per-block folding of compiled programs, on and off: the series-A flux and exact solution
/// on 2¹⁴ + 1 points at t = 0.1 (compact support: about half the blocks lie outside it),
/// a smooth flux with nothing to fold (the analysis' overhead), and one RK4 step.
fn fold(c: &mut Criterion) {
    use kpde::expr::{parse, Program, Simd};
    use kpde::rhs::Fields;
    let mut g = c.benchmark_group("fold");
    g.sample_size(30).measurement_time(Duration::from_secs(3));
    let file = kpde::problem::load::load_file(
        "problems/burgers.kpde".as_ref(),
        &kpde::problem::load::Overrides::default(),
    )
    .unwrap();
    let grid = file.problem.grid(2f64.powi(-14)).unwrap();
    let n = grid.len();
    let xs: Vec<f64> = (0..n).map(|i| grid.coord(0, i)).collect();
    let t = 0.1;
    let exact = file.problem.exact.clone().unwrap();
    let rho: Vec<f64> = xs.iter().map(|&x| exact.at(t, &[x])).collect();
    let rho_x: Vec<f64> = xs
        .windows(2)
        .map(|w| (exact.at(t, &[w[1]]) - exact.at(t, &[w[0]])) / (w[1] - w[0]))
        .chain([0.0])
        .collect();
    let f = Program::compile(std::slice::from_ref(&file.flux.expr), 1).unwrap();
    let smooth = Program::compile(&[parse("sin(3*x)*rho_x + rho^2*cos(t*x) - exp(-x^2)*rho").unwrap()], 1).unwrap();
    let mut out = vec![0.0; n];
    let x = Fields::new(&xs, n, 0, n);
    let gr = Fields::new(&rho_x, n, 0, n);
    g.throughput(Throughput::Elements(n as u64));
    for on in [true, false] {
        let tag = if on { "on" } else { "off" };
        g.bench_function(format!("burgers_f/{tag}"), |b| {
            b.iter(|| f.eval_with(t, x, Fields::empty(), black_box(&rho), gr, &mut [&mut out], on))
        });
        g.bench_function(format!("burgers_exact/{tag}"), |b| {
            b.iter(|| exact.eval_block_with(black_box(t), x, &mut out, on))
        });
        g.bench_function(format!("smooth_f/{tag}"), |b| {
            b.iter(|| smooth.eval_with(t, x, Fields::empty(), black_box(&rho), gr, &mut [&mut out], on))
        });
    }
    // The five ways to run a program's blocks (same values, bitwise): native AVX-512 or AVX2
    // code (for programs without library calls: series A's f, not `smooth_f`; each where the
    // CPU has it), native code from Cranelift, the interpreter compiled for AVX-512, the
    // interpreter of the baseline build.
    use kpde::expr::Backend;
    for (tag, native, simd) in [
        ("native-avx512", Some(Backend::Avx512), Simd::detect()),
        ("native-avx2", Some(Backend::Avx2), Simd::detect()),
        ("native-cranelift", Some(Backend::Cranelift), Simd::detect()),
        ("interp-avx512", None, Simd::Avx512),
        ("interp-baseline", None, Simd::Baseline),
    ] {
        let (mut f, mut smooth) = (f.clone(), smooth.clone());
        if native.is_some_and(|b| !f.set_backend(b))
            || f.set_native(native.is_some()) != native.is_some()
            || f.set_simd(simd) != simd
        {
            continue; // not on this machine
        }
        if let Some(b) = native {
            smooth.set_backend(b);
        }
        smooth.set_native(native.is_some());
        smooth.set_simd(simd);
        for on in [true, false] {
            let tag = format!("{tag}/{}", if on { "fold" } else { "nofold" });
            g.bench_function(format!("burgers_f/{tag}"), |b| {
                b.iter(|| f.eval_with(t, x, Fields::empty(), black_box(&rho), gr, &mut [&mut out], on))
            });
            g.bench_function(format!("smooth_f/{tag}"), |b| {
                b.iter(|| smooth.eval_with(t, x, Fields::empty(), black_box(&rho), gr, &mut [&mut out], on))
            });
        }
    }
    let (h, eps) = (2f64.powi(-14), 2f64.powi(-9));
    let grid = file.problem.grid(h).unwrap();
    let mut semi = SemiDiscrete::new(grid.clone(), &kernel(Series::A), eps, file.problem.flux.clone());
    let y0: Vec<f64> = (0..grid.len())
        .map(|i| file.problem.initial.at(0.0, &[grid.coord(0, i)]))
        .collect();
    let mut it = kpde::integrate::Integrator::new(kpde::integrate::Tableau::rk4(), 0.0, y0);
    for on in [true, false] {
        semi.set_fold(on);
        it.step(&mut semi, 1e-5);
        g.bench_function(format!("rk4_step_h2-14/{}", if on { "on" } else { "off" }), |b| {
            b.iter(|| it.step(&mut semi, 1e-5))
        });
    }
    g.finish();
}

/// The CSV text of a snapshot (what `kpde run` writes at every `[output] every`): the
/// transport_rotation_2d quarter turn's grid, h = 2⁻⁸, with two columns of values.
fn csv(c: &mut Criterion) {
    let grid = Grid::new(&[-1.5, -1.5], &[1.5, 1.5], 2f64.powi(-8)).unwrap();
    let a = state(&grid);
    let b: Vec<f64> = a.iter().map(|v| v * 1e-3 - 1e-9).collect();
    let mut g = c.benchmark_group("csv");
    g.throughput(Throughput::Elements(grid.len() as u64));
    g.sample_size(20);
    g.bench_function("grid_csv_769x769_2cols", |bch| {
        bch.iter(|| kpde::output::grid_csv(black_box(&grid), &[("rho", &a), ("recon", &b)]).len())
    });
    g.finish();
}

/// The small stencils of reproducing kernels (issue 43): with 7 taps in 1-D and 25–69 in 2-D
/// the direct engine reads and writes more bytes per multiply-add than with the plain
/// kernel's 63–193 taps. Each engine call is timed beside a plain copy of the state into one
/// output buffer (`stream/copy`: 16 bytes per point, read and written once), the least
/// traffic any convolution of that grid can have, and beside the same call computing the
/// gradient alone (the common case of Hamilton–Jacobi and transport fluxes). Throughput in
/// grid points per second.
fn small_stencils(c: &mut Criterion) {
    // (dim, h, the (P, eps/h) of the stencils).
    type Case = (usize, f64, &'static [(usize, f64)]);
    let cases: &[Case] = &[
        (1, 2f64.powi(-21), &[(6, 4.0), (8, 5.0)]),
        (2, 2f64.powi(-10), &[(5, 3.0), (6, 3.2), (8, 4.5)]),
    ];
    for &(dim, h, configs) in cases {
        let mut g = c.benchmark_group(format!("small_stencils/{dim}d"));
        g.sample_size(10)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(2));
        let grid = Grid::new(&vec![-1.0; dim], &vec![1.0; dim], h).unwrap();
        let rho = state(&grid);
        let n = grid.len();
        g.throughput(Throughput::Elements(n as u64));
        let mut v = vec![0.0; n];
        let mut gr = vec![0.0; dim * n];
        g.bench_function("stream/copy", |b| b.iter(|| v.copy_from_slice(black_box(&rho))));
        let kernel = Kernel::wendland(dim, 2, 4).unwrap();
        for &(p, ratio) in configs {
            let st = Stencil::build(&kernel, h, ratio * h, p).unwrap();
            let name = format!("P{p}_r{ratio}_{}taps", st.taps());
            let mut e = DirectEngine::new(&grid, &st);
            let all = Needs::all(dim);
            let grad = Needs {
                values: false,
                grad: vec![true; dim],
            };
            let isas: &[DirectIsa] = &[DirectIsa::Avx512, DirectIsa::Avx2];
            for &isa in isas {
                if e.set_isa(isa) != isa {
                    continue;
                }
                let tag = format!("{isa:?}").to_lowercase();
                g.bench_function(format!("direct-{tag}/all/{name}"), |b| {
                    b.iter(|| e.apply(black_box(&rho), &all, &mut v, &mut gr))
                });
                g.bench_function(format!("direct-{tag}/grad/{name}"), |b| {
                    b.iter(|| e.apply(black_box(&rho), &grad, &mut v, &mut gr))
                });
            }
        }
        g.finish();
    }
}

criterion_group!(benches, peak, engines, rk4_step, fold, csv, small_stencils);
criterion_main!(benches);
