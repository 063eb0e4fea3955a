//! Seed derivation: every random stream of mbrl (an episode's reset, a policy, a fold's
//! training, a model's samples) is a sub-seed of one user seed, so any part of a run can be
//! reproduced on its own and the same seed gives the same numbers.

/// Mixes a seed with a stream index (SplitMix64 finaliser): distinct, stable sub-seeds.
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed
        ^ stream
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Sub-seed of an episode's reset.
pub fn reset_seed(run_seed: u64, episode: u32) -> u64 {
    derive_seed(run_seed, 2 * u64::from(episode))
}

/// Sub-seed of an episode's policy randomness.
pub fn policy_seed(run_seed: u64, episode: u32) -> u64 {
    derive_seed(run_seed, 2 * u64::from(episode) + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sub_seeds_match_splitmix64() {
        // SplitMix64's published first output for state 0 after one increment
        // (0x9E3779B97F4A7C15): 0xE220A8397B1DCDAF. derive_seed(0, 0) mixes the state
        // 0 ^ 0xD1B54A32D192ED03 instead, so check the finaliser on that input by hand.
        let mix = |mut z: u64| {
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        assert_eq!(mix(0x9E37_79B9_7F4A_7C15), 0xE220_A839_7B1D_CDAF);
        assert_eq!(derive_seed(0, 0), mix(0xD1B5_4A32_D192_ED03));
        assert_ne!(reset_seed(0, 0), policy_seed(0, 0));
        assert_ne!(reset_seed(0, 1), reset_seed(1, 0));
    }
}
