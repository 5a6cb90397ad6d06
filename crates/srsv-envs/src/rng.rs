//! Seed streams.
//!
//! Every random stream in srsv is derived from one master seed and a named domain plus an index
//! (e.g. `("env", copy)`), so that the same master seed gives the same numbers whatever the
//! number of threads or the order in which streams are created.

use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

/// The generator every env copy owns. `Clone` and serde-able, so a run can checkpoint it.
pub type EnvRng = Xoshiro256PlusPlus;

/// SplitMix64 finaliser: a bijective avalanche mix of 64 bits.
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Derives the seed of stream `index` in `domain` from the master seed.
pub fn derive_seed(master: u64, domain: &str, index: u64) -> u64 {
    // FNV-1a over the domain name, then two rounds of mixing with the master seed and index.
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for b in domain.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    splitmix64(splitmix64(master ^ h).wrapping_add(index.wrapping_mul(0xD6E8_FEB8_6659_FD93)))
}

/// A generator for stream `index` of `domain`.
pub fn stream_rng(master: u64, domain: &str, index: u64) -> EnvRng {
    EnvRng::seed_from_u64(derive_seed(master, domain, index))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let mut r1 = stream_rng(7, "env", 3);
        let mut r2 = stream_rng(7, "env", 3);
        let mut r3 = stream_rng(7, "env", 4);
        let mut r4 = stream_rng(7, "eval", 3);
        let x1: u64 = r1.random();
        assert_eq!(x1, r2.random::<u64>());
        assert_ne!(x1, r3.random::<u64>());
        assert_ne!(x1, r4.random::<u64>());
    }
}
