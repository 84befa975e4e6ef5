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

/// Model units of the FFT engine for padded length `l` (points) and `outputs` convolutions:
/// one forward and one inverse transform per output, plus the pointwise products.
pub fn fft_units(l: f64, outputs: usize) -> f64 {
    let outputs = outputs.max(1) as f64;
    (1.0 + outputs) * 2.5 * l * l.log2() + outputs * l
}
