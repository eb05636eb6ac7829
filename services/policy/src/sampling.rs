//! The action distribution of the contract: a tanh-squashed diagonal Gaussian.
//!
//! The network gives `accel_mean = tanh(mu)` and `log_std`; an action is `a = tanh(u)` with
//! `u ~ N(mu, exp(log_std)^2)`, and its log-probability is that of `u` minus the log-Jacobian of
//! the squash: `log p(a) = sum_k [ -0.5 ((u_k - mu_k) / s_k)^2 - log s_k - 0.5 log(2 pi) ]
//! - sum_k log(1 - a_k^2 + EPS)`. The deterministic action is `a = accel_mean` (`u = mu`).
//! The server samples (SEED-style central inference) and the learner evaluates the same
//! [`log_prob`], so both sides must use this one definition.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Added inside the log of the tanh Jacobian (as SAC and ML-Agents do) and used to keep
/// `atanh` finite at the bounds.
pub const EPS: f32 = 1e-6;
/// `0.5 ln(2 pi)`, the Gaussian's normalising term per dimension.
pub const HALF_LN_2PI: f32 = 0.918_938_5;

/// The pre-squash value `u = atanh(a)` of an action component, with `a` clamped to
/// `[-1 + EPS, 1 - EPS]` so that it stays finite at the bounds.
pub fn atanh_clamped(a: f32) -> f32 {
    let a = a.clamp(-1.0 + EPS, 1.0 - EPS);
    0.5 * ((1.0 + a) / (1.0 - a)).ln()
}

/// The log-Jacobian term of the squash, `sum_k log(1 - a_k^2 + EPS)`, that [`log_prob`]
/// subtracts from the Gaussian log-density of `u = atanh(a)`. It does not depend on the
/// policy's parameters, so a learner can compute it once per stored action.
pub fn squash_log_jacobian(a: [f32; 2]) -> f32 {
    a.iter()
        .map(|&ak| {
            let ak = ak.clamp(-1.0 + EPS, 1.0 - EPS);
            (1.0 - ak * ak + EPS).ln()
        })
        .sum()
}

/// Log-probability of the action `a` (in (-1, 1)) under the policy with `mean` (= tanh(mu)) and
/// `log_std`.
pub fn log_prob(a: [f32; 2], mean: [f32; 2], log_std: [f32; 2]) -> f32 {
    let mut lp = 0.0;
    for k in 0..2 {
        let s = log_std[k].exp();
        let z = (atanh_clamped(a[k]) - atanh_clamped(mean[k])) / s;
        lp += -0.5 * z * z - log_std[k] - HALF_LN_2PI;
    }
    lp - squash_log_jacobian(a)
}

/// The RNG of observation `index` of a request seeded with `seed`: independent of how the
/// server batches requests, so a rollout is reproducible.
pub fn observation_rng(seed: u64, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15)))
}

/// SplitMix64's finalizer: a bijection of `z` that spreads every input bit over the output, the
/// one every derived seed of the project goes through (this module's per-observation RNGs, the
/// simulator's episode seeds, the stochastic evaluation's request seeds).
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn normal<R: Rng>(rng: &mut R) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Samples an action and returns it with its log-probability.
pub fn sample<R: Rng>(mean: [f32; 2], log_std: [f32; 2], rng: &mut R) -> ([f32; 2], f32) {
    let mut a = [0.0; 2];
    for k in 0..2 {
        let u = atanh_clamped(mean[k]) + log_std[k].exp() * normal(rng);
        a[k] = u.tanh();
    }
    (a, log_prob(a, mean, log_std))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_prob_of_the_mean_by_hand() {
        // mean 0, log_std 0: u = 0, a = 0: each axis -0.5 ln(2 pi) - ln(1 + EPS).
        let lp = log_prob([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]);
        assert!((lp - 2.0 * (-HALF_LN_2PI - (1.0f32 + EPS).ln())).abs() < 1e-6);
        // a = tanh(1), mean 0, std e^-0.5: z = 1 / e^-0.5 = e^0.5.
        let a = 1.0f32.tanh();
        let s = (-0.5f32).exp();
        let want = -0.5 * (1.0 / s).powi(2) + 0.5 - HALF_LN_2PI - (1.0 - a * a + EPS).ln()
            + (-HALF_LN_2PI - (1.0f32 + EPS).ln());
        let lp = log_prob([a, 0.0], [0.0, 0.0], [-0.5, 0.0]);
        assert!((lp - want).abs() < 1e-5, "{lp} vs {want}");
    }

    #[test]
    fn samples_follow_the_distribution() {
        let mut rng = observation_rng(7, 0);
        let (mean, log_std) = ([0.5f32, -0.2], [-1.0f32, -0.5]);
        let n = 20_000;
        let mut mu_hat = [0.0f64; 2];
        for _ in 0..n {
            let (a, lp) = sample(mean, log_std, &mut rng);
            assert!(a.iter().all(|v| v.abs() < 1.0) && lp.is_finite());
            assert!((lp - log_prob(a, mean, log_std)).abs() < 1e-4);
            for k in 0..2 {
                mu_hat[k] += atanh_clamped(a[k]) as f64 / n as f64;
            }
        }
        // The pre-squash samples are centred on atanh(mean).
        for k in 0..2 {
            assert!((mu_hat[k] - atanh_clamped(mean[k]) as f64).abs() < 0.01, "{mu_hat:?}");
        }
    }

    #[test]
    fn per_observation_streams_are_reproducible_and_distinct() {
        let a = sample([0.0; 2], [0.0; 2], &mut observation_rng(1, 3));
        let b = sample([0.0; 2], [0.0; 2], &mut observation_rng(1, 3));
        let c = sample([0.0; 2], [0.0; 2], &mut observation_rng(1, 4));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
