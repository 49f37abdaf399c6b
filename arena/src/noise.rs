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
//! Paddock used before).
//!
//! Both formulas run in f32, eight lanes a vector where the CPU has AVX2
//! and FMA: the central one for every draw of a chunk, then the draws in
//! a tail (found from a byte flag a draw, eight flags a word) gathered
//! eight to a vector, `ln` by Cephes' `logf` polynomial (2^-32 taken off
//! the exponent, exact). The chunk is 1,024 draws, so that a scan's ~54
//! tail draws make seven independent vectors, whose latencies overlap
//! (with a chunk of 64, each chunk's one tail vector waited out its own
//! chain of ~40 dependent operations). The polynomials go by Horner's rule
//! in fused multiply-adds (`f32::mul_add`), which give the same bits on
//! every CPU; without FMA each is a call to libm's `fmaf` and nothing is
//! vectorised (1,024 draws took 29 us that way here, against 1.06 us with
//! AVX2 and FMA: a CPU older than FMA, before 2013, pays 30 us or more a
//! scan). Accuracy against the f64 quantile: the tails to 1e-6 relative,
//! the central formula to 6e-5 at its ends (f32's cancellation in A and
//! B; it was f32 before too). A 1080-beam scan's noise measured 2.5 us,
//! against 3.3 with the tails in f64 one draw at a time and 2.75 with them
//! in vectors but not fused (1.5 us with no tail at all); `bench sim`'s
//! scan p50 went from 18.45 to 17.54 us with the tails' vectors, then to
//! 17.35 with FMA (three alternated pairs each, 2026-12-23). The stream is
//! the car's own seeded xoshiro256++ (the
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
const CHUNK: usize = 1024;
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
    /// the generator, then [`draws`]: the central formula for all of them,
    /// the tail's again for the few in a tail, both in f32 vectors.
    fn chunks<R: RngCore + ?Sized>(&self, rng: &mut R, n: usize, mut f: impl FnMut(usize, &[f32])) {
        let coefficients = Coefficients::new();
        let mut k = [0u32; CHUNK];
        let mut e = [0.0f32; CHUNK];
        let mut at = 0;
        while at < n {
            let m = (n - at).min(CHUNK);
            rand::Rng::fill(rng, &mut k[..m]);
            draws_dispatch(&coefficients, self.std, &k[..m], &mut e[..m]);
            f(at, &e[..m]);
            at += m;
        }
    }
}

/// Acklam's coefficients in f32, as the vector formulas use them.
struct Coefficients {
    a: [f32; 6],
    b: [f32; 5],
    c: [f32; 6],
    d: [f32; 4],
}

impl Coefficients {
    fn new() -> Self {
        Coefficients {
            a: A.map(|x| x as f32),
            b: B.map(|x| x as f32),
            c: C.map(|x| x as f32),
            d: D.map(|x| x as f32),
        }
    }
}

/// Every draw of a chunk, eight lanes wide where the CPU has AVX2 and FMA
/// (the same operations in the same order: the same bits).
fn draws_dispatch(co: &Coefficients, std: f32, k: &[u32], e: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { draws_avx2(co, std, k, e) };
        return;
    }
    draws(co, std, k, e)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn draws_avx2(co: &Coefficients, std: f32, k: &[u32], e: &mut [f32]) {
    draws(co, std, k, e)
}

#[inline(always)]
fn draws(co: &Coefficients, std: f32, k: &[u32], e: &mut [f32]) {
    let (a, b) = (&co.a, &co.b);
    debug_assert!(k.len() == e.len() && k.len() <= CHUNK);
    let mut in_tail = [0u8; CHUNK];
    for ((e, &k), tail) in e.iter_mut().zip(k).zip(&mut in_tail) {
        // q = u - 1/2 = (k - 2^31 + 1/2) / 2^32, exact in i32 first.
        let q = (((k ^ 0x8000_0000) as i32) as f32 + 0.5) * (1.0 / 4_294_967_296.0);
        let r = q * q;
        let num = horner(r, a);
        let den = horner(r, b).mul_add(r, 1.0);
        *e = std * q * num / den;
        *tail = (k.wrapping_add(K_LOW) < 2 * K_LOW) as u8;
    }
    // The few draws in a tail (5 %), found eight flags a word, then
    // eight at a time through the tail's formula: independent vectors,
    // so that one's latency hides behind the next.
    let mut at = [0u16; CHUNK];
    let mut taken = 0;
    for (w, flags) in in_tail[..k.len().next_multiple_of(8)]
        .chunks_exact(8)
        .enumerate()
    {
        let mut word = u64::from_le_bytes(flags.try_into().expect("eight flags"));
        while word != 0 {
            at[taken] = (w * 8 + word.trailing_zeros() as usize / 8) as u16;
            word &= word - 1;
            taken += 1;
        }
    }
    for group in at[..taken].chunks(TAIL_LANES) {
        tails(co, std, group, k, e);
    }
}

/// Tail draws a vector.
const TAIL_LANES: usize = 8;

/// The tail's formula for the draws at `at` (at most [`TAIL_LANES`]):
/// the nearer end's `u' = min(u, 1 - u) = (j + 1/2) / 2^32` with
/// `j = min(k, !k) < 2^31`, `t = sqrt(-2 ln u')`, `z = C(t) / D(t)`; the
/// upper tail is the lower one negated.
#[inline(always)]
fn tails(co: &Coefficients, std: f32, at: &[u16], k: &[u32], e: &mut [f32]) {
    let (c, d) = (&co.c, &co.d);
    let mut kt = [0u32; TAIL_LANES];
    for (kt, &i) in kt.iter_mut().zip(at) {
        *kt = k[i as usize];
    }
    let mut z = [0.0f32; TAIL_LANES];
    for (z, &k) in z.iter_mut().zip(&kt) {
        let j = k.min(!k);
        let t = (-2.0 * ln_scaled(j as i32 as f32 + 0.5)).sqrt();
        let num = horner(t, c);
        let den = horner(t, d).mul_add(t, 1.0);
        let num = if (k as i32) < 0 { -num } else { num };
        *z = std * (num / den);
    }
    for (&i, &z) in at.iter().zip(&z) {
        e[i as usize] = z;
    }
}

/// `p[0] x^(n-1) + ... + p[n-1]` by Horner's rule, fused multiply-adds
/// (the same bits with or without the CPU's FMA).
#[inline(always)]
fn horner<const N: usize>(x: f32, p: &[f32; N]) -> f32 {
    p[1..].iter().fold(p[0], |acc, &c| acc.mul_add(x, c))
}

/// `ln(x / 2^32)` for `1/2 <= x < 2^31`, in f32 with no branch: Cephes'
/// `logf` (x = 2^e m with m in [sqrt(1/2), sqrt(2)), ln m by a degree-8
/// polynomial in m - 1, ln 2 in two parts), the 2^32 taken off the
/// exponent, where it is exact.
#[inline(always)]
fn ln_scaled(x: f32) -> f32 {
    let bits = x.to_bits() as i32;
    // x = 2^e m, m in [1/2, 1).
    let mut e = (bits >> 23) - 126;
    let mut m = f32::from_bits(((bits & 0x007f_ffff) | 0x3f00_0000) as u32);
    let low = m < std::f32::consts::FRAC_1_SQRT_2;
    e -= low as i32;
    m = if low { m + m - 1.0 } else { m - 1.0 };
    let e = (e - 32) as f32;
    let z = m * m;
    let p = (((((((7.037_683_6e-2 * m - 1.151_461e-1) * m + 1.167_699_9e-1) * m
        - 1.242_014_1e-1)
        * m
        + 1.424_932_3e-1)
        * m
        - 1.666_805_8e-1)
        * m
        + 2.000_071_5e-1)
        * m
        - 2.499_999_4e-1)
        * m
        + 3.333_333e-1;
    let y = p * m * z - 2.121_944_4e-4 * e - 0.5 * z;
    m + y + 0.693_359_4 * e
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
    fn vector_draws_are_the_f64_quantile_to_f32_precision() {
        // Integers all over, the tails' ends and both sides of each
        // boundary between the formulas.
        let mut ks: Vec<u32> = (0..20_000u64)
            .map(|i| (i * 214_748_357 % (1 << 32)) as u32)
            .collect();
        for b in [0, 1, 2, K_LOW - 1, K_LOW, K_LOW + 1, 1 << 31, (1 << 31) - 1] {
            ks.extend([b, u32::MAX - b]);
        }
        ks.extend((0..30).map(|s| 1u32 << s));
        let co = Coefficients::new();
        let mut worst = 0.0f64;
        for chunk in ks.chunks(CHUNK) {
            let mut k = [0u32; CHUNK];
            k[..chunk.len()].copy_from_slice(chunk);
            let mut e = [0.0f32; CHUNK];
            draws_dispatch(&co, 1.0, &k, &mut e);
            let mut plain = [0.0f32; CHUNK];
            draws(&co, 1.0, &k, &mut plain);
            for ((&k, &e), &p) in k.iter().zip(&e).zip(&plain) {
                assert_eq!(e.to_bits(), p.to_bits(), "k {k}: vector {e}, scalar {p}");
                let z = normal_quantile(uniform(k));
                let err = (e as f64 - z).abs() / z.abs().max(1e-3);
                // The tails in f32 to a few units of its last place; the
                // central formula (f32 too) loses more near its ends.
                let tol = if k.wrapping_add(K_LOW) < 2 * K_LOW {
                    1e-6
                } else {
                    1e-4
                };
                assert!(err < tol, "k {k}: draw {e}, quantile {z}");
                worst = worst.max(err);
            }
        }
        println!("worst relative error {worst:e}");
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
