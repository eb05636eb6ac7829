//! The observation spec: what a policy sees, as one canonical text and its hash.
//!
//! A policy trained on one observation layout must not be served observations of another. The
//! spec names the map (its encoder parameters and the period between its columns), the state and
//! command layouts, their frame and units; [`obs_spec_hash`] is what the policy server compares
//! before it serves a model, and what the learner writes into the model's metadata.

use crate::encoder::EncoderConfig;

/// The period between two map columns of the first contract, s: one lidar sub-scan per decision
/// at 20 Hz. Every model made before the spec named the period was made at it.
pub const DEFAULT_COLUMN_S: f32 = 0.05;

/// Canonical text of the observation spec for maps made by `encoder` from sub-scans `column_s`
/// seconds apart (the decision period: one column per decision).
///
/// The history of the map is a time series. A model that reads it (its motion, or the
/// range-rate channel) reads wrong speeds from columns that come at another rate, so the period
/// is part of the spec. The text names it (`column_us=`, whole microseconds) only when it is
/// not [`DEFAULT_COLUMN_S`]: the spec of a 20 Hz model is the text of the first contract, and
/// every model made before is still served to a 20 Hz bridge and refused by a 10 Hz one.
pub fn obs_spec(encoder: &EncoderConfig, column_s: f32) -> String {
    let column_us = column_us(column_s);
    let period = if column_us == column_us_of_default() { String::new() } else { format!(" column_us={column_us}") };
    format!(
        "dynav-obs/v1 obstacle_map=[1,{},{}] {}{period} state=[v_x,v_y,a_prev_x,a_prev_y](m/s,m/s^2) command=[goal_x-x,goal_y-y](m) frame=H(ENU-aligned) action=[a_x,a_y]/a_max",
        encoder.sectors,
        encoder.history,
        encoder.spec_string()
    )
}

/// `column_s` in whole microseconds (0 for a period that is not a positive finite number).
fn column_us(column_s: f32) -> u64 {
    if column_s.is_finite() && column_s > 0.0 {
        (f64::from(column_s) * 1e6).round() as u64
    } else {
        0
    }
}

fn column_us_of_default() -> u64 {
    column_us(DEFAULT_COLUMN_S)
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

/// Hash of [`obs_spec`] for `encoder` and `column_s`.
pub fn obs_spec_hash(encoder: &EncoderConfig, column_s: f32) -> String {
    fnv1a_hex(&obs_spec(encoder, column_s))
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
        let h = obs_spec_hash(&base, DEFAULT_COLUMN_S);
        assert_eq!(h, obs_spec_hash(&EncoderConfig::default(), DEFAULT_COLUMN_S), "stable");
        for other in [
            EncoderConfig { window: 3, ..base.clone() },
            EncoderConfig { d_max: 8.0, ..base.clone() },
            EncoderConfig { z_half_band: 0.5, ..base.clone() },
            EncoderConfig { motion_compensation: true, ..base.clone() },
            EncoderConfig { history: 24, ..base.clone() },
        ] {
            assert_ne!(obs_spec_hash(&other, DEFAULT_COLUMN_S), h, "{other:?}");
        }
    }

    #[test]
    fn a_20_hz_spec_is_the_first_contracts_text() {
        // The text every committed model declares (written before the spec named the period).
        let first = "dynav-obs/v1 obstacle_map=[1,36,36] dynav-encoder/v1 sectors=36 history=36 window=2 d_max=10.0 \
                     z_half_band=1.0 motion_compensation=false state=[v_x,v_y,a_prev_x,a_prev_y](m/s,m/s^2) \
                     command=[goal_x-x,goal_y-y](m) frame=H(ENU-aligned) action=[a_x,a_y]/a_max";
        let enc = EncoderConfig::default();
        assert_eq!(obs_spec(&enc, DEFAULT_COLUMN_S), first);
        assert_eq!(obs_spec(&enc, 1.0 / 20.0), first, "a bridge at control_hz = 20");
    }

    #[test]
    fn another_column_period_is_another_spec() {
        let enc = EncoderConfig::default();
        let h = obs_spec_hash(&enc, DEFAULT_COLUMN_S);
        let ten_hz = obs_spec(&enc, 1.0 / 10.0);
        assert!(ten_hz.contains(" column_us=100000 "), "{ten_hz}");
        assert_ne!(obs_spec_hash(&enc, 0.1), h);
        assert_ne!(obs_spec_hash(&enc, 1.0 / 30.0), h);
        assert_ne!(obs_spec_hash(&enc, 0.0501), h, "a 100 us difference is a different period");
        assert_eq!(obs_spec_hash(&enc, 0.1), obs_spec_hash(&enc, 1.0 / 10.0), "stable");
    }
}
