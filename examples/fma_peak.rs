//! This machine's peak of fused multiply-adds: independent chains of 512-bit (zmm), 256-bit
//! (ymm) and scalar FMAs, on one thread and on every core at once. The figure the speed
//! issue's "% of peak" is quoted against (an FMA counted as one floating-point operation).
//!
//!     cargo run --release --example fma_peak
//!
//! Each chain is a dependent sequence a = a·b + c; with 12 chains per thread the FMA units'
//! latency (4 cycles) is hidden behind their throughput. AVX-512 and AVX2 are used only if
//! the CPU reports them (`is_x86_feature_detected!`).

use std::time::Instant;

const CHAINS: usize = 12;
const ITERS: u64 = 50_000_000;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn zmm(iters: u64) -> f64 {
    use std::arch::x86_64::*;
    let b = _mm512_set1_pd(0.999_999_9);
    let c = _mm512_set1_pd(1e-9);
    let mut a = [_mm512_set1_pd(1.0); CHAINS];
    for _ in 0..iters {
        for x in a.iter_mut() {
            *x = _mm512_fmadd_pd(*x, b, c);
        }
    }
    let mut s = 0.0;
    for x in a {
        s += _mm512_reduce_add_pd(x);
    }
    s
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn ymm(iters: u64) -> f64 {
    use std::arch::x86_64::*;
    let b = _mm256_set1_pd(0.999_999_9);
    let c = _mm256_set1_pd(1e-9);
    let mut a = [_mm256_set1_pd(1.0); CHAINS];
    for _ in 0..iters {
        for x in a.iter_mut() {
            *x = _mm256_fmadd_pd(*x, b, c);
        }
    }
    let mut out = [0.0; 4];
    let mut s = 0.0;
    for x in a {
        _mm256_storeu_pd(out.as_mut_ptr(), x);
        s += out.iter().sum::<f64>();
    }
    s
}

/// Scalar FMAs (vfmadd…sd: the target feature makes `mul_add` one instruction rather than a
/// call to libm's software fma).
#[cfg_attr(target_arch = "x86_64", target_feature(enable = "fma"))]
unsafe fn scalar(iters: u64) -> f64 {
    let mut a = [1.0f64; CHAINS];
    for _ in 0..iters {
        for x in a.iter_mut() {
            *x = x.mul_add(0.999_999_9, 1e-9);
        }
    }
    a.iter().sum()
}

/// FMAs per second (lanes counted) of `f` on `threads` threads at once, and a checksum.
fn rate(threads: usize, lanes: usize, iters: u64, f: fn(u64) -> f64) -> (f64, f64) {
    let start = Instant::now();
    let sums: Vec<f64> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads).map(|_| s.spawn(move || f(iters))).collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let secs = start.elapsed().as_secs_f64();
    let fmas = (threads * CHAINS * lanes) as f64 * iters as f64;
    (fmas / secs, sums.iter().sum())
}

/// (name, lanes per FMA, iterations, the chains).
type Kind = (&'static str, usize, u64, fn(u64) -> f64);

fn main() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut kinds: Vec<Kind> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("fma") {
            kinds.push(("scalar", 1, ITERS, |n| unsafe { scalar(n) }));
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            kinds.push(("ymm (AVX2)", 4, ITERS, |n| unsafe { ymm(n) }));
        }
        if std::is_x86_feature_detected!("avx512f") {
            kinds.push(("zmm (AVX-512)", 8, ITERS, |n| unsafe { zmm(n) }));
        }
    }
    println!("{CHAINS} independent FMA chains per thread; G FMA/s (lanes counted), best of 5");
    for (name, lanes, iters, f) in kinds {
        for threads in [1, cores] {
            let best = (0..5)
                .map(|_| rate(threads, lanes, iters, f))
                .fold((0.0f64, 0.0), |b, r| if r.0 > b.0 { r } else { b });
            println!(
                "  {name:<14} {threads} thread(s): {:7.2} G FMA/s   (checksum {:.3e})",
                best.0 / 1e9,
                best.1
            );
        }
    }
}
