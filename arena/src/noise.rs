//! The LiDAR's Gaussian range noise, one draw per beam, by inverse transform
//! sampling from a table:
//!
//! ```text
//! k                               one u32 from the car's own generator
//! j = min(k, !k),  x = j + 1/2    u' = x / 2^32 = min(u, 1 - u) < 1/2
//! bin i = x's f32 exponent and top 7 mantissa bits     (128 bins an octave)
//! f     = x's other 16 mantissa bits, in [0, 1)        (where x is in bin i)
//! z = c0[i] + c1[i] f             ~ Phi^-1(u'), negated where k >= 2^31
//! e = sigma * z
//! ```
//!
//! The table holds a line a bin, fitted once (on first use) to
//! [`normal_quantile`], Acklam's rational approximation in f64 (relative
//! error below 1.15e-9): the chord of the bin, moved by half its gap to
//! the curve at the bin's middle. Bins equal in `log x` follow the
//! quantile's steepening into the tails, so one line a bin is accurate
//! everywhere: within 2.1e-6 relative of the f64 quantile (at u near 0.3,
//! the widest bins), within 6.1e-7 beyond 1.96 sigma, measured on every
//! bin's edges (`table_draws_are_the_f64_quantile_to_f32_precision`); the
//! f32 formulas before were within 6e-5. Since `u` is never 0 or 1,
//! `|z| < 6.3`. The table is 4,097 lines (32 octaves of `x` in
//! [1/2, 2^31), and `x = 2^31` itself, where f32's rounding of `j + 1/2`
//! can land), 32 KB; with 256 bins an octave (64 KB, errors a quarter as
//! large) the cast after it lost 0.1 to 0.3 us to the caches.
//!
//! With AVX2 a vector holds eight draws, the lines come by two 64-bit
//! gathers of four, and the rest is about twenty integer, float and
//! shuffle operations with no branch; elsewhere the same operations one draw at a time (no
//! fused multiply-add anywhere: the same bits on every CPU). The
//! integers come from [`crate::scan_rng::ScanRng`], eight xoshiro256++
//! streams stepped together. A 1080-beam scan's noise measured 1.15 us
//! (2026-12-23, a timing loop over `add_to`), against 2.37 us for Acklam's
//! formulas in f32 vectors with the crate's one-stream generator (0.54 us
//! of it the generator, 0.18 us now); `bench sim`'s scan p50 went from
//! 17.66 to 16.10 us (three alternated runs of each build). The same seed
//! gives the same noise; the draws are not the bits of the builds before.
//! Tried and not kept (2026-12-23): each batch's eight draws added in
//! the caster as it stores the batch's ranges (every integer drawn
//! first, the same operations, checked the same bits on 200 poses): no
//! faster than this pass after the cast (eight alternated walks along
//! Spielberg, 23.96 to 27.20 against 24.40 to 26.33 us a scan, a slow
//! window), so the noise stays a pass of its own.

use rand::RngCore;

const A: [f64; 6] = [
    -3.969683028665376e+01,
    2.209460984245205e+02,
    -2.759285104469687e+02,
    1.38357751867269e+02,
    -3.066479806614716e+01,
    2.506628277459239e+00,
];
const B: [f64; 5] = [
    -5.447609879822406e+01,
    1.615858368580409e+02,
    -1.556989798598866e+02,
    6.680131188771972e+01,
    -1.328068155288572e+01,
];
const C: [f64; 6] = [
    -7.784894002430293e-03,
    -3.223964580411365e-01,
    -2.400758277161838e+00,
    -2.549732539343734e+00,
    4.374664141464968e+00,
    2.938163982698783e+00,
];
const D: [f64; 4] = [
    7.784695709041462e-03,
    3.224671290700398e-01,
    2.445134137142996e+00,
    3.754408661907416e+00,
];
const P_LOW: f64 = 0.02425;

/// The standard normal quantile `Phi^-1(u)` for `0 < u < 1`, Acklam's
/// algorithm: for `p_low <= u <= 1 - p_low` (p_low = 0.02425)
/// `z = q A(r) / B(r)` with `q = u - 1/2`, `r = q^2` and degree-5
/// polynomials A, B; below `p_low` `z = C(t) / D(t)` with
/// `t = sqrt(-2 ln u)`, above `1 - p_low` by symmetry. The noise's table
/// is fitted to it.
pub fn normal_quantile(u: f64) -> f64 {
    if u < P_LOW {
        tail(u)
    } else if u <= 1.0 - P_LOW {
        let q = u - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail(1.0 - u)
    }
}

/// The lower tail, `u < P_LOW`.
fn tail(u: f64) -> f64 {
    let t = (-2.0 * u.ln()).sqrt();
    (((((C[0] * t + C[1]) * t + C[2]) * t + C[3]) * t + C[4]) * t + C[5])
        / ((((D[0] * t + D[1]) * t + D[2]) * t + D[3]) * t + 1.0)
}

/// Gaussian noise of standard deviation `std` (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeNoise {
    pub std: f32,
}

/// Draws made at a time: the chunk's integers in one call to the generator.
const CHUNK: usize = 1024;

impl RangeNoise {
    /// One draw.
    pub fn sample<R: RngCore + ?Sized>(&self, rng: &mut R) -> f32 {
        let mut one = [0.0f32; 1];
        self.fill(rng, &mut one);
        one[0]
    }

    /// `out.len()` draws, in order.
    pub fn fill<R: RngCore + ?Sized>(&self, rng: &mut R, out: &mut [f32]) {
        self.chunks(rng, out, None);
    }

    /// Adds one draw to each range, clamped to [0, `max_range`]: the same
    /// draws as [`Self::fill`] makes for `ranges.len()` beams.
    pub fn add_to<R: RngCore + ?Sized>(&self, rng: &mut R, ranges: &mut [f32], max_range: f32) {
        self.chunks(rng, ranges, Some(max_range));
    }

    /// `out.len()` draws, `CHUNK` at a time: the chunk's integers in one
    /// call to the generator, then [`draws_dispatch`].
    fn chunks<R: RngCore + ?Sized>(&self, rng: &mut R, out: &mut [f32], add: Option<f32>) {
        let table = QuantileTable::get();
        let mut k = [0u32; CHUNK];
        for out in out.chunks_mut(CHUNK) {
            let k = &mut k[..out.len()];
            rand::Rng::fill(rng, k);
            draws_dispatch(table, self.std, k, out, add);
        }
    }
}

/// Bins an octave of `x`: the top `BIN_BITS` bits of its f32 mantissa.
const BIN_BITS: u32 = 7;
/// Bins in all: 32 octaves (`x` in [1/2, 2^31)), and one for `x = 2^31`,
/// which f32's rounding of `j + 1/2` can reach (`u'` = 1/2, `z` = 0).
const BINS: usize = (32 << BIN_BITS) + 1;

/// Each bin's line `z = c0 + c1 f`, `(c0, c1)` next to each other (one
/// 64-bit read a draw).
struct QuantileTable {
    lines: Vec<[f32; 2]>,
}

impl QuantileTable {
    /// The table, built from [`normal_quantile`] on first use (about
    /// 12,000 quantiles, well under a millisecond).
    fn get() -> &'static QuantileTable {
        static TABLE: std::sync::OnceLock<QuantileTable> = std::sync::OnceLock::new();
        TABLE.get_or_init(QuantileTable::new)
    }

    fn new() -> Self {
        // The quantile of `x / 2^32`, at most 1/2 (the last bin's end).
        let z = |x: f64| normal_quantile((x / 4_294_967_296.0).min(0.5));
        let lines = (0..BINS)
            .map(|i| {
                let (a, b) = (bin_start(i), bin_start(i + 1));
                let (za, zb) = (z(a), z(b));
                // The chord, moved by half its gap to the curve at the
                // bin's middle, so that the error is about equal at the
                // ends and the middle.
                let sag = z(0.5 * (a + b)) - 0.5 * (za + zb);
                [(za + 0.5 * sag) as f32, (zb - za) as f32]
            })
            .collect();
        QuantileTable { lines }
    }
}

/// Where bin `i` starts, in `x` (bin 0 at 1/2).
fn bin_start(i: usize) -> f64 {
    let octave = (i >> BIN_BITS) as i32 - 1;
    let f = (i & ((1 << BIN_BITS) - 1)) as f64 / (1 << BIN_BITS) as f64;
    2f64.powi(octave) * (1.0 + f)
}

/// The bits of `x = min(k, !k) + 1/2` as f32, for a draw `k`.
#[inline(always)]
fn x_bits(k: u32) -> u32 {
    (k.min(!k) as i32 as f32 + 0.5).to_bits()
}

/// The bin of `x` (from its bits): its exponent and top mantissa bits.
#[inline(always)]
fn bin(bits: u32) -> usize {
    ((bits >> (23 - BIN_BITS)) - (126 << BIN_BITS)) as usize
}

/// Where `x` is in its bin, in [0, 1): the mantissa's other bits.
#[inline(always)]
fn in_bin(bits: u32) -> f32 {
    f32::from_bits(((bits << BIN_BITS) & 0x007f_ffff) | 0x3f80_0000) - 1.0
}

/// Every draw of a chunk, eight lanes a vector where the CPU has AVX2
/// (the same operations in the same order: the same bits). With `add`,
/// `out` holds ranges and each becomes `(r + e).max(0).min(max_range)`
/// (max then min, not clamp: the same for every finite range), else each
/// is the draw `e`.
fn draws_dispatch(table: &QuantileTable, std: f32, k: &[u32], out: &mut [f32], add: Option<f32>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { draws_avx2(table, std, k, out, add) };
        return;
    }
    draws(table, std, k, out, add)
}

/// The draws one at a time: `z = c0 + c1 f`, negated in the upper half.
fn draws(table: &QuantileTable, std: f32, k: &[u32], out: &mut [f32], add: Option<f32>) {
    for (out, &k) in out.iter_mut().zip(k) {
        let bits = x_bits(k);
        let [c0, c1] = table.lines[bin(bits)];
        let z = c1 * in_bin(bits) + c0;
        let e = std * if (k as i32) < 0 { -z } else { z };
        *out = match add {
            Some(max_range) => (*out + e).max(0.0).min(max_range),
            None => e,
        };
    }
}

/// [`draws`] eight at a time: two gathers of four lines each.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn draws_avx2(
    table: &QuantileTable,
    std: f32,
    k: &[u32],
    out: &mut [f32],
    add: Option<f32>,
) {
    use std::arch::x86_64::*;
    assert_eq!(k.len(), out.len());
    let lines = table.lines.as_ptr() as *const i64;
    let all_ones = _mm256_set1_epi32(-1);
    let half = _mm256_set1_ps(0.5);
    let first_bin = _mm256_set1_epi32(126 << BIN_BITS);
    let mantissa = _mm256_set1_epi32(0x007f_ffff);
    let one_bits = _mm256_set1_epi32(0x3f80_0000);
    let one = _mm256_set1_ps(1.0);
    let sign = _mm256_set1_epi32(i32::MIN);
    let vstd = _mm256_set1_ps(std);
    let zero = _mm256_setzero_ps();
    let vmax = _mm256_set1_ps(add.unwrap_or(0.0));
    // [c0 c1] pairs of lanes 0..4 and 4..8 into c0s and c1s in lane order.
    let order = _mm256_setr_epi32(0, 1, 4, 5, 2, 3, 6, 7);
    let whole = k.len() / 8 * 8;
    for at in (0..whole).step_by(8) {
        let kv = _mm256_loadu_si256(k.as_ptr().add(at) as *const __m256i);
        let j = _mm256_min_epu32(kv, _mm256_xor_si256(kv, all_ones));
        let bits = _mm256_castps_si256(_mm256_add_ps(_mm256_cvtepi32_ps(j), half));
        let i = _mm256_sub_epi32(
            _mm256_srli_epi32::<{ 23 - BIN_BITS as i32 }>(bits),
            first_bin,
        );
        let f = _mm256_sub_ps(
            _mm256_castsi256_ps(_mm256_or_si256(
                _mm256_and_si256(_mm256_slli_epi32::<{ BIN_BITS as i32 }>(bits), mantissa),
                one_bits,
            )),
            one,
        );
        // Every bin is below BINS (x is at most 2^31).
        let lo = _mm256_castsi256_ps(_mm256_i32gather_epi64::<8>(
            lines,
            _mm256_castsi256_si128(i),
        ));
        let hi = _mm256_castsi256_ps(_mm256_i32gather_epi64::<8>(
            lines,
            _mm256_extracti128_si256::<1>(i),
        ));
        let c0 = _mm256_permutevar8x32_ps(_mm256_shuffle_ps::<0b10_00_10_00>(lo, hi), order);
        let c1 = _mm256_permutevar8x32_ps(_mm256_shuffle_ps::<0b11_01_11_01>(lo, hi), order);
        let z = _mm256_add_ps(_mm256_mul_ps(c1, f), c0);
        let z = _mm256_xor_ps(z, _mm256_castsi256_ps(_mm256_and_si256(kv, sign)));
        let e = _mm256_mul_ps(vstd, z);
        let p = out.as_mut_ptr().add(at);
        let v = if add.is_some() {
            _mm256_min_ps(
                _mm256_max_ps(_mm256_add_ps(_mm256_loadu_ps(p), e), zero),
                vmax,
            )
        } else {
            e
        };
        _mm256_storeu_ps(p, v);
    }
    draws(table, std, &k[whole..], &mut out[whole..], add);
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The standard normal CDF by its series (erf), for checking only.
    fn phi(z: f64) -> f64 {
        // Abramowitz-Stegun 7.1.26 is too coarse; integrate the density.
        let n = 20_000;
        let (lo, h) = (-10.0, (z + 10.0) / n as f64);
        let f = |x: f64| (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mut s = f(lo) + f(z);
        for i in 1..n {
            let x = lo + i as f64 * h;
            s += if i % 2 == 1 { 4.0 } else { 2.0 } * f(x);
        }
        s * h / 3.0
    }

    #[test]
    fn the_quantile_inverts_the_normal_cdf() {
        for &u in &[
            1e-9, 1e-5, 0.001, 0.02, 0.02425, 0.1, 0.3, 0.5, 0.7, 0.97575, 0.99, 0.99999,
        ] {
            let z = normal_quantile(u);
            let back = phi(z);
            assert!(
                ((back - u) / u.min(1.0 - u)).abs() < 1e-6,
                "u {u}: z {z}, Phi(z) {back}"
            );
        }
        assert_eq!(normal_quantile(0.5), 0.0);
        assert!((normal_quantile(0.3) + normal_quantile(0.7)).abs() < 1e-12);
    }

    /// `(k + 1/2) / 2^32`, never 0 or 1.
    fn uniform(k: u32) -> f64 {
        (k as f64 + 0.5) * (1.0 / 4_294_967_296.0)
    }

    #[test]
    fn table_draws_are_the_f64_quantile_to_f32_precision() {
        // Integers all over, both sides of every bin's edge (x = j + 1/2
        // at the edge: j one below and at it), in both halves, and every
        // power of two.
        let mut ks: Vec<u32> = (0..20_000u64)
            .map(|i| (i * 214_748_357 % (1 << 32)) as u32)
            .collect();
        for i in 0..BINS {
            let j = (bin_start(i) - 0.5).max(0.0) as u32;
            for j in [j.saturating_sub(1), j, j + 1] {
                let j = j.min(i32::MAX as u32);
                ks.extend([j, !j]);
            }
        }
        ks.extend((0..32).map(|s| 1u32 << s));
        ks.extend([0, u32::MAX, (1 << 31) - 1, 1 << 31]);
        let table = QuantileTable::new();
        let (mut worst, mut worst_tail) = (0.0f64, 0.0f64);
        for chunk in ks.chunks(CHUNK) {
            let mut e = vec![0.0f32; chunk.len()];
            draws_dispatch(&table, 1.0, chunk, &mut e, None);
            let mut plain = vec![0.0f32; chunk.len()];
            draws(&table, 1.0, chunk, &mut plain, None);
            for ((&k, &e), &p) in chunk.iter().zip(&e).zip(&plain) {
                assert_eq!(e.to_bits(), p.to_bits(), "k {k}: vector {e}, scalar {p}");
                let z = normal_quantile(uniform(k));
                // Relative to f32's rounding of z, or, near u = 1/2, of x
                // (its spacing at 2^31 is 128: 7.5e-8 in z).
                let err = (e as f64 - z).abs() / (z.abs() + 0.1);
                // A line a bin: its error shrinks towards the tails.
                let tol = if z.abs() > 1.96 { 1e-6 } else { 3e-6 };
                assert!(err < tol, "k {k}: draw {e}, quantile {z}");
                worst = worst.max(err);
                if z.abs() > 1.96 {
                    worst_tail = worst_tail.max(err);
                }
            }
        }
        println!("worst relative error {worst:e}, beyond 1.96 {worst_tail:e}");
    }

    #[test]
    fn draws_have_the_moments_and_tails_of_a_normal() {
        let noise = RangeNoise { std: 0.5 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 400_000;
        let mut f = vec![0.0f32; n];
        noise.fill(&mut rng, &mut f);
        let draws: Vec<f64> = f.iter().map(|&x| x as f64).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let kurt = draws.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n as f64 / var.powi(2);
        assert!(mean.abs() < 0.005, "mean {mean}");
        assert!((var.sqrt() - 0.5).abs() < 0.005, "std {}", var.sqrt());
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        // Beyond 2 and 3 sigma: 4.55 % and 0.27 %.
        let beyond = |k: f64| draws.iter().filter(|x| x.abs() > k * 0.5).count() as f64 / n as f64;
        assert!((beyond(2.0) - 0.0455).abs() < 0.002, "{}", beyond(2.0));
        assert!((beyond(3.0) - 0.0027).abs() < 0.0005, "{}", beyond(3.0));
        // The same seed, the same draws; added to ranges, the same draws
        // clamped.
        let mut again = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        assert_eq!(noise.sample(&mut again) as f64, draws[0]);
        let mut ranges = vec![1.0f32; 1000];
        noise.add_to(
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(7),
            &mut ranges,
            1.5,
        );
        for (r, d) in ranges.iter().zip(&draws) {
            assert_eq!(*r, (1.0 + *d as f32).clamp(0.0, 1.5));
        }
    }
}
