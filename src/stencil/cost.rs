//! The cost model behind the automatic engine choice: model units of work for the direct
//! sum and for the FFT, and the ratio that makes them comparable.
//!
//! The direct engine does (n + 1) multiply-adds per (k, −k) pair and point (it computes
//! every output of a block together); the FFT does one forward and one inverse transform
//! per needed output, about 2.5·L·log₂L operations each for L padded points, plus the
//! products. One number turns the two counts into comparable costs: a direct multiply-add's
//! cost relative to an FFT operation. It depends on the machine (vector width, caches); the
//! front ends hand in a measured value (`kpde calibrate`) or [`BUILT_IN`].

/// Cost of a direct multiply-add relative to one FFT operation on the development machine
/// (vectorised and cache-resident).
pub const BUILT_IN: f64 = 1.0 / 3.0;

/// Model units of the direct engine: (n + 1) multiply-adds per pair and point.
pub fn direct_units(points: usize, pairs: usize, dim: usize) -> f64 {
    points as f64 * pairs as f64 * (dim + 1) as f64
}

/// The transform length the model charges for an axis of `n` points and stencil half-width
/// `m`: a zero axis is padded to the next fast size ≥ n + 2m; a periodic axis is transformed
/// at exactly n points, which may be awkward. A length with a prime factor above 7 is
/// charged as rustfft's fallback for such sizes (Bluestein's algorithm: three transforms of
/// a fast size ≥ 2n − 1), a rough estimate that keeps a long, prime periodic axis from
/// looking cheap.
pub fn fft_length(n: usize, m: usize, periodic: bool) -> f64 {
    if periodic && super::fast_size(n) != n {
        3.0 * super::fast_size(2 * n - 1) as f64
    } else {
        super::fft::whole_length(n, m, periodic) as f64
    }
}

/// Model units of the FFT engine for padded length `l` (points) and `outputs` convolutions:
/// one forward and one inverse transform per output, plus the pointwise products.
pub fn fft_units(l: f64, outputs: usize) -> f64 {
    let outputs = outputs.max(1) as f64;
    (1.0 + outputs) * 2.5 * l * l.log2() + outputs * l
}

/// Model units of the FFT engine on a grid of `shape` (axis d periodic where `periodic(d)`)
/// for half-width `m` and `outputs` convolutions: the whole grid's transform, or in 1-D on
/// a line longer than one piece ([`super::piece_length`]), the pieces' transforms.
pub fn fft_grid_units(shape: &[usize], periodic: impl Fn(usize) -> bool, m: usize, outputs: usize) -> f64 {
    if let [n] = *shape {
        if let Some((p, count)) = super::fft::piece_layout(n, m, periodic(0)) {
            return count as f64 * fft_units(p as f64, outputs);
        }
    }
    let l: f64 = (0..shape.len()).map(|d| fft_length(shape[d], m, periodic(d))).product();
    fft_units(l, outputs)
}
