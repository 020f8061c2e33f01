//! Seeded randomness for the synthetic history, the network's initialisation and minibatch
//! order, GBDT row subsampling and permutation importance, so that every fit and figure is
//! reproducible from its seed.
//!
//! The generator is `rand_xoshiro`'s [`SplitMix64`], whose state starts at the seed: it gives
//! exactly the stream of the hand-written SplitMix64 this crate used before. Uniform draws are `rng.random::<f64>()` (53 bits, `(x >> 11)
//! · 2⁻⁵³`) and normal draws `rand_distr::StandardNormal`.
//!
//! Shuffles do **not** use `rand`'s `SliceRandom::shuffle`: its index draw differs from the one
//! this crate has always used, so it would change every GBDT fit with `subsample < 1` (the
//! shipped default) and with it every saved model and published figure. [`shuffle`] keeps the
//! original Fisher–Yates index draw exactly.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
pub(crate) use rand_xoshiro::SplitMix64;

/// The generator of a seed.
pub(crate) fn seeded(seed: u64) -> SplitMix64 {
    SplitMix64::seed_from_u64(seed)
}

/// A standard normal draw (`rand_distr`'s ziggurat `StandardNormal`).
pub(crate) fn normal(rng: &mut impl Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Fisher–Yates shuffle with the index draw `j = ⌊u·(i+1)⌋ mod (i+1)`, `u` uniform in [0, 1)
/// (one `random::<f64>()` per step, from the last element down). The `mod` only guards the
/// bound; `u < 1` already keeps `j ≤ i`. Kept bit-for-bit because the GBDT's row sample, and
/// so its predictions on the real data, depend on it (see the module doc).
pub(crate) fn shuffle<T>(rng: &mut impl Rng, v: &mut [T]) {
    for i in (1..v.len()).rev() {
        let n = i + 1;
        let j = (rng.random::<f64>() * n as f64) as usize % n;
        v.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    //! The expected values were computed with the crate's former hand-written SplitMix64
    //! (`next_u64`, `uniform() = (next_u64() >> 11) as f64 * 2⁻⁵³` and its Fisher–Yates
    //! `shuffle`) before it was replaced.

    use rand::RngCore;

    use super::*;

    #[test]
    fn the_u64_stream_is_the_former_generators() {
        let mut r = seeded(11);
        let got: Vec<u64> = (0..5).map(|_| r.next_u64()).collect();
        assert_eq!(
            got,
            [
                5_833_679_380_957_638_813,
                4_839_782_808_629_744_545,
                11_769_803_791_402_734_189,
                9_308_485_889_748_266_480,
                3_047_264_704_176_347_588
            ]
        );
        // Seed 0 gives the published SplitMix64 reference value first.
        assert_eq!(seeded(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn uniform_f64_is_bit_identical_to_the_former_uniform() {
        let mut r = seeded(11);
        let got: Vec<u64> = (0..5).map(|_| r.random::<f64>().to_bits()).collect();
        assert_eq!(
            got,
            [
                4_599_368_572_438_372_364,
                4_598_397_970_316_958_404,
                4_603_922_194_052_797_282,
                4_602_720_378_671_130_061,
                4_595_119_709_165_879_852
            ]
        );
        // And it is (x >> 11) · 2⁻⁵³ of the raw stream, for many draws.
        let (mut a, mut b) = (seeded(3), seeded(3));
        for _ in 0..10_000 {
            let old = (a.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
            assert_eq!(b.random::<f64>().to_bits(), old.to_bits());
        }
    }

    #[test]
    fn the_shuffle_is_the_former_permutation() {
        let mut r = seeded(11);
        let mut p: Vec<usize> = (0..10).collect();
        shuffle(&mut r, &mut p);
        assert_eq!(p, [1, 6, 4, 7, 8, 0, 9, 5, 2, 3]);
        shuffle(&mut r, &mut p);
        assert_eq!(p, [7, 5, 2, 1, 8, 0, 9, 4, 6, 3]);
        // The GBDT's first row permutation of a line-11-sized training set (seed 11, default).
        let mut r = seeded(11);
        let mut p: Vec<usize> = (0..2000).collect();
        shuffle(&mut r, &mut p);
        assert_eq!(
            p[..12],
            [153, 719, 510, 726, 665, 934, 1112, 1808, 1148, 1912, 1667, 1639]
        );
    }

    #[test]
    fn normal_draws_are_seeded_and_standard() {
        let draw = |seed| -> Vec<f64> {
            let mut r = seeded(seed);
            (0..20_000).map(|_| normal(&mut r)).collect()
        };
        let a = draw(5);
        assert_eq!(a, draw(5));
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let var = a.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / a.len() as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }
}
