//! The LiDAR's Gaussian range noise, one draw per beam, by inverse transform
//! sampling:
//!
//! ```text
//! u = (k + 1/2) / 2^32            k: one u32 from the car's own generator
//! z = Phi^-1(u)                   Acklam's rational approximation
//! e = sigma * z
//! ```
//!
//! Acklam's algorithm: for `p_low <= u <= 1 - p_low` (p_low = 0.02425, 95 %
//! of the draws) `z = q A(r) / B(r)` with `q = u - 1/2`, `r = q^2` and
//! degree-5 polynomials A, B; below `p_low` `z = C(t) / D(t)` with
//! `t = sqrt(-2 ln u)` (above `1 - p_low` by symmetry). Its relative error is
//! below 1.15e-9 everywhere, far under f32's resolution; since `u` is never
//! 0 or 1, `|z| < 6.3`. One u32 a beam and no rejection loop: about five
//! times cheaper than a ziggurat on f64 draws (rand_distr's `Normal`, which
//! Paddock used before). A 1080-beam scan's noise measured 3.5 us (4.0
//! before its add-and-clamp loop vectorised; about 1 us of it the 5 % of
//! draws in a tail, each an f64 logarithm), next to 15 us for the walls'
//! cast. The stream is the car's own seeded xoshiro256++ (the
//! `rand_xoshiro` crate): the same seed gives the same noise.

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

/// The standard normal quantile `Phi^-1(u)` for `0 < u < 1` (Acklam).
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

/// Draws made at a time: one u64 from the generator gives two.
const CHUNK: usize = 64;
/// The integers below which (or above `u32::MAX - K_LOW`) `u` is in a
/// tail: `P_LOW * 2^32`, rounded down (a draw at the boundary takes the
/// tail's formula, which is as accurate there).
const K_LOW: u32 = (P_LOW * 4_294_967_296.0) as u32;

impl RangeNoise {
    /// One draw.
    pub fn sample<R: RngCore + ?Sized>(&self, rng: &mut R) -> f32 {
        let mut one = [0.0f32; 1];
        self.fill(rng, &mut one);
        one[0]
    }

    /// `out.len()` draws, in order.
    pub fn fill<R: RngCore + ?Sized>(&self, rng: &mut R, out: &mut [f32]) {
        self.chunks(rng, out.len(), |at, e| {
            out[at..at + e.len()].copy_from_slice(e)
        });
    }

    /// Adds one draw to each range, clamped to [0, `max_range`]: the same
    /// draws as [`Self::fill`] makes for `ranges.len()` beams.
    pub fn add_to<R: RngCore + ?Sized>(&self, rng: &mut R, ranges: &mut [f32], max_range: f32) {
        self.chunks(rng, ranges.len(), |at, e| {
            // max then min, not clamp: the same for every finite range,
            // and the loop vectorises (clamp's NaN rule keeps it scalar).
            for (r, e) in ranges[at..at + e.len()].iter_mut().zip(e) {
                *r = (*r + e).max(0.0).min(max_range);
            }
        });
    }

    /// `n` draws, `CHUNK` at a time: the chunk's integers in one call to
    /// the generator, the central formula for all of them in f32 (no
    /// branch: the compiler vectorises it), then the few in a tail again
    /// from their integer, in f64.
    fn chunks<R: RngCore + ?Sized>(&self, rng: &mut R, n: usize, mut f: impl FnMut(usize, &[f32])) {
        let (a, b) = (A.map(|x| x as f32), B.map(|x| x as f32));
        let mut k = [0u32; CHUNK];
        let mut e = [0.0f32; CHUNK];
        let mut at = 0;
        while at < n {
            let m = (n - at).min(CHUNK);
            rand::Rng::fill(rng, &mut k[..m]);
            central_dispatch(&a, &b, self.std, &k, &mut e);
            for (e, &k) in e[..m].iter_mut().zip(&k[..m]) {
                if k.wrapping_add(K_LOW) < 2 * K_LOW {
                    *e = (self.std as f64 * normal_quantile(uniform(k))) as f32;
                }
            }
            f(at, &e[..m]);
            at += m;
        }
    }
}

/// The central formula for a whole chunk, eight lanes wide where the CPU
/// has AVX2 (the same operations in the same order: the same bits).
fn central_dispatch(a: &[f32; 6], b: &[f32; 5], std: f32, k: &[u32; CHUNK], e: &mut [f32; CHUNK]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { central_avx2(a, b, std, k, e) };
        return;
    }
    central(a, b, std, k, e)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn central_avx2(
    a: &[f32; 6],
    b: &[f32; 5],
    std: f32,
    k: &[u32; CHUNK],
    e: &mut [f32; CHUNK],
) {
    central(a, b, std, k, e)
}

#[inline(always)]
fn central(a: &[f32; 6], b: &[f32; 5], std: f32, k: &[u32; CHUNK], e: &mut [f32; CHUNK]) {
    for (e, &k) in e.iter_mut().zip(k) {
        // q = u - 1/2 = (k - 2^31 + 1/2) / 2^32, exact in i32 first.
        let q = (((k ^ 0x8000_0000) as i32) as f32 + 0.5) * (1.0 / 4_294_967_296.0);
        let r = q * q;
        let num = ((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5];
        let den = ((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0;
        *e = std * q * num / den;
    }
}

/// `(k + 1/2) / 2^32`, never 0 or 1.
fn uniform(k: u32) -> f64 {
    (k as f64 + 0.5) * (1.0 / 4_294_967_296.0)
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
