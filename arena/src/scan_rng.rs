//! The LiDAR noise's generator: xoshiro256++ (Blackman and Vigna, the
//! `rand_xoshiro` crate's `Xoshiro256PlusPlus`) as eight streams stepped
//! together, each 2^128 outputs after the one before (the generator's
//! `jump`), four lanes a 256-bit vector: a step is fourteen vector
//! instructions for four 64-bit outputs (AVX2 has no 64-bit rotate: two
//! shifts and an or each), and the two vectors' chains overlap, where one
//! stream makes its outputs one dependent scalar step at a time:
//!
//! ```text
//! out = rotl(s0 + s3, 23) + s0
//! t = s1 << 17
//! s2 ^= s0; s3 ^= s1; s1 ^= s2; s0 ^= s3; s2 ^= t; s3 = rotl(s3, 45)
//! ```
//!
//! A block is the eight lanes' outputs in lane order, little-endian (64
//! bytes); the stream is the blocks one after another, however it is
//! asked for (`fill_bytes` in any pieces, `next_u32`, `next_u64`). Lane
//! 0 is `Xoshiro256PlusPlus` seeded the same way, lane k the same jumped
//! k times (a test checks both against the crate). A 1080-beam scan
//! takes 68 blocks: 0.54 us one 64-bit step at a time with the crate's
//! generator, about a fifth of that here (module `noise`'s figures).

use rand::{RngCore, SeedableRng};

const LANES: usize = 8;
const BLOCK: usize = 8 * LANES;

/// Eight xoshiro256++ streams, `s[w][lane]` the state's word w.
#[derive(Debug, Clone)]
pub struct ScanRng {
    s: [[u64; LANES]; 4],
    /// The current block and how much of it has been handed out.
    block: [u8; BLOCK],
    used: usize,
}

impl SeedableRng for ScanRng {
    type Seed = [u8; 32];

    /// Lane 0 is `Xoshiro256PlusPlus::from_seed(seed)`.
    fn from_seed(seed: [u8; 32]) -> Self {
        let mut one: [u64; 4] = std::array::from_fn(|w| {
            u64::from_le_bytes(seed[8 * w..8 * w + 8].try_into().expect("8 bytes"))
        });
        if one == [0; 4] {
            // As the crate does: an all-zero state would stay zero.
            return Self::seed_from_u64(0);
        }
        let lanes: [[u64; 4]; LANES] = std::array::from_fn(|_| {
            let this = one;
            jump(&mut one);
            this
        });
        ScanRng {
            s: std::array::from_fn(|w| std::array::from_fn(|l| lanes[l][w])),
            block: [0; BLOCK],
            used: BLOCK,
        }
    }

    /// As `Xoshiro256PlusPlus::seed_from_u64`: the seed's bytes from
    /// SplitMix64.
    fn seed_from_u64(seed: u64) -> Self {
        let mut bytes = [0u8; 32];
        rand_xoshiro::SplitMix64::seed_from_u64(seed).fill_bytes(&mut bytes);
        Self::from_seed(bytes)
    }
}

impl RngCore for ScanRng {
    fn next_u32(&mut self) -> u32 {
        let mut b = [0u8; 4];
        self.fill_bytes(&mut b);
        u32::from_le_bytes(b)
    }

    fn next_u64(&mut self) -> u64 {
        let mut b = [0u8; 8];
        self.fill_bytes(&mut b);
        u64::from_le_bytes(b)
    }

    fn fill_bytes(&mut self, dest: &mut [u8]) {
        // What is left of the current block, then whole blocks written in
        // place, then a new block for the rest.
        let left = (BLOCK - self.used).min(dest.len());
        dest[..left].copy_from_slice(&self.block[self.used..self.used + left]);
        self.used += left;
        let dest = &mut dest[left..];
        let whole = dest.len() / BLOCK * BLOCK;
        blocks_dispatch(&mut self.s, &mut dest[..whole]);
        let rest = &mut dest[whole..];
        if !rest.is_empty() {
            blocks_dispatch(&mut self.s, &mut self.block);
            rest.copy_from_slice(&self.block[..rest.len()]);
            self.used = rest.len();
        }
    }
}

/// `out.len() / 64` blocks, eight lanes a vector step where the CPU has
/// AVX2 (the same integer operations: the same bits everywhere).
fn blocks_dispatch(s: &mut [[u64; LANES]; 4], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { blocks_avx2(s, out) };
        return;
    }
    blocks(s, out)
}

/// [`blocks`] with each state word in two 256-bit vectors (lanes 0..4 and
/// 4..8); AVX2 has no 64-bit rotate, so a rotate is two shifts and an or.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn blocks_avx2(s: &mut [[u64; LANES]; 4], out: &mut [u8]) {
    use std::arch::x86_64::*;
    // v[h]: the state's four words for lanes 4h..4h + 4 (each word is
    // eight u64, each block 64 bytes: every load and store is inside).
    let mut v: [[__m256i; 4]; 2] = std::array::from_fn(|h| {
        std::array::from_fn(|w| _mm256_loadu_si256(s[w].as_ptr().add(4 * h) as *const __m256i))
    });
    for block in out.chunks_exact_mut(BLOCK) {
        // The two halves are independent chains, stepped side by side.
        for (h, state) in v.iter_mut().enumerate() {
            let [s0, s1, s2, s3] = *state;
            let sum = _mm256_add_epi64(s0, s3);
            let r = _mm256_add_epi64(
                _mm256_or_si256(_mm256_slli_epi64::<23>(sum), _mm256_srli_epi64::<41>(sum)),
                s0,
            );
            let t = _mm256_slli_epi64::<17>(s1);
            let s2 = _mm256_xor_si256(s2, s0);
            let s3 = _mm256_xor_si256(s3, s1);
            let s1 = _mm256_xor_si256(s1, s2);
            let s0 = _mm256_xor_si256(s0, s3);
            let s2 = _mm256_xor_si256(s2, t);
            let s3 = _mm256_or_si256(_mm256_slli_epi64::<45>(s3), _mm256_srli_epi64::<19>(s3));
            *state = [s0, s1, s2, s3];
            _mm256_storeu_si256(block.as_mut_ptr().add(32 * h) as *mut __m256i, r);
        }
    }
    for (h, state) in v.iter().enumerate() {
        for (w, &x) in state.iter().enumerate() {
            _mm256_storeu_si256(s[w].as_mut_ptr().add(4 * h) as *mut __m256i, x);
        }
    }
}

/// One step of every lane a block, lane by lane.
#[inline(always)]
fn blocks(s: &mut [[u64; LANES]; 4], out: &mut [u8]) {
    for block in out.chunks_exact_mut(BLOCK) {
        for (l, bytes) in block.chunks_exact_mut(8).enumerate() {
            let mut one = [s[0][l], s[1][l], s[2][l], s[3][l]];
            bytes.copy_from_slice(&next(&mut one).to_le_bytes());
            [s[0][l], s[1][l], s[2][l], s[3][l]] = one;
        }
    }
}

/// One xoshiro256++ step of one stream: its output, the state moved on.
#[inline(always)]
fn next(s: &mut [u64; 4]) -> u64 {
    let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
    let t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = s[3].rotate_left(45);
    out
}

/// xoshiro256's jump: the state 2^128 steps on (its published polynomial).
fn jump(s: &mut [u64; 4]) {
    const JUMP: [u64; 4] = [
        0x180e_c6d3_3cfd_0aba,
        0xd5a6_1266_f0c9_392c,
        0xa958_2618_e03f_c9aa,
        0x39ab_dc45_29b1_661c,
    ];
    let mut acc = [0u64; 4];
    for j in JUMP {
        for b in 0..64 {
            if j & (1 << b) != 0 {
                for w in 0..4 {
                    acc[w] ^= s[w];
                }
            }
            next(s);
        }
    }
    *s = acc;
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_xoshiro::Xoshiro256PlusPlus;

    #[test]
    fn lanes_are_the_crates_generator_jumped() {
        for seed in [0u64, 1, 7, u64::MAX] {
            let mut rng = ScanRng::seed_from_u64(seed);
            let mut bytes = vec![0u8; BLOCK * 40];
            rng.fill_bytes(&mut bytes);
            let mut lanes: Vec<Xoshiro256PlusPlus> = (0..LANES)
                .map(|k| {
                    let mut g = Xoshiro256PlusPlus::seed_from_u64(seed);
                    (0..k).for_each(|_| g.jump());
                    g
                })
                .collect();
            for block in bytes.chunks_exact(BLOCK) {
                for (lane, g) in lanes.iter_mut().enumerate() {
                    let got = u64::from_le_bytes(block[8 * lane..8 * lane + 8].try_into().unwrap());
                    assert_eq!(got, g.next_u64(), "seed {seed}, lane {lane}");
                }
            }
        }
    }

    #[test]
    fn the_stream_is_the_same_however_it_is_asked_for() {
        let mut whole = vec![0u8; 3000];
        ScanRng::seed_from_u64(3).fill_bytes(&mut whole);
        // In odd pieces, and through next_u32 / next_u64.
        let mut rng = ScanRng::seed_from_u64(3);
        let mut pieces = Vec::new();
        for n in [1usize, 63, 64, 65, 7, 200, 0, 129] {
            let mut b = vec![0u8; n];
            rng.fill_bytes(&mut b);
            pieces.extend(b);
        }
        pieces.extend(rng.next_u32().to_le_bytes());
        pieces.extend(rng.next_u64().to_le_bytes());
        assert_eq!(pieces[..], whole[..pieces.len()]);
        // The vector path and the portable one.
        let mut a = ScanRng::seed_from_u64(9).s;
        let mut b = a;
        let (mut x, mut y) = (vec![0u8; BLOCK * 5], vec![0u8; BLOCK * 5]);
        blocks_dispatch(&mut a, &mut x);
        blocks(&mut b, &mut y);
        assert_eq!((x, a), (y, b));
        // Seeds make different streams; `from_seed` of zeros is seed 0's.
        let mut other = vec![0u8; 64];
        ScanRng::seed_from_u64(4).fill_bytes(&mut other);
        assert_ne!(other[..], whole[..64]);
        let mut zero = vec![0u8; 64];
        ScanRng::from_seed([0; 32]).fill_bytes(&mut zero);
        let mut zero_u64 = vec![0u8; 64];
        ScanRng::seed_from_u64(0).fill_bytes(&mut zero_u64);
        assert_eq!(zero, zero_u64);
    }
}
