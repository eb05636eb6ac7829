//! The observation spec: what a policy sees, as one canonical text and its hash.
//!
//! A policy trained on one observation layout must not be served observations of another. The
//! spec names the map (its encoder parameters), the state and command layouts, their frame and
//! units; [`obs_spec_hash`] is what the policy server compares before it serves a model, and what
//! the learner writes into the model's metadata.

use crate::encoder::EncoderConfig;

/// Canonical text of the observation spec for maps made by `encoder`.
pub fn obs_spec(encoder: &EncoderConfig) -> String {
    format!(
        "dynav-obs/v1 obstacle_map=[1,{},{}] {} state=[v_x,v_y,a_prev_x,a_prev_y](m/s,m/s^2) command=[goal_x-x,goal_y-y](m) frame=H(ENU-aligned) action=[a_x,a_y]/a_max",
        encoder.sectors,
        encoder.history,
        encoder.spec_string()
    )
}

/// 64-bit FNV-1a of `text`, as 16 lower-case hex digits.
pub fn fnv1a_hex(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.as_bytes() {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Hash of [`obs_spec`] for `encoder`.
pub fn obs_spec_hash(encoder: &EncoderConfig) -> String {
    fnv1a_hex(&obs_spec(encoder))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_known_values() {
        assert_eq!(fnv1a_hex(""), "cbf29ce484222325");
        assert_eq!(fnv1a_hex("a"), "af63dc4c8601ec8c");
        assert_eq!(fnv1a_hex("foobar"), "85944171f73967e8");
    }

    #[test]
    fn any_encoder_change_changes_the_hash() {
        let base = EncoderConfig::default();
        let h = obs_spec_hash(&base);
        assert_eq!(h, obs_spec_hash(&EncoderConfig::default()), "stable");
        for other in [
            EncoderConfig { window: 3, ..base.clone() },
            EncoderConfig { d_max: 8.0, ..base.clone() },
            EncoderConfig { z_half_band: 0.5, ..base.clone() },
            EncoderConfig { motion_compensation: true, ..base.clone() },
            EncoderConfig { history: 24, ..base.clone() },
        ] {
            assert_ne!(obs_spec_hash(&other), h, "{other:?}");
        }
    }
}
