//! The policy contract (DESIGN §7): the ONNX graph's inputs, outputs and metadata that the server
//! checks before it serves a file. Whoever writes the model (the learner's exporter, a Python
//! script, another framework) only has to meet this.
//!
//! Inputs (f32, dynamic batch `N`): `obstacle_map` [N,1,36,36], `state` [N,4], `command` [N,2].
//! Outputs (f32): `accel_mean` [N,2] — the tanh-squashed mean action in [-1, 1] (multiply by
//! `a_max` for m/s^2) — `log_std` [2] — the log standard deviation of the Gaussian before the
//! tanh — and `value` [N,1], the critic's estimate.
//!
//! Metadata (`metadata_props` of the ModelProto): `dynav.name`, `dynav.version` (u64),
//! `dynav.preset`, `dynav.a_max` (m/s^2), `dynav.obs_spec` (the canonical text of
//! [`dynav_proto::obs::obs_spec`]) and `dynav.obs_spec_hash` (its hash).

use dynav_proto::msg::dynav_msgs::{COMMAND_LEN, OBS_MAP_COLS, OBS_MAP_LEN, OBS_MAP_ROWS, STATE_LEN};

/// Name of the obstacle-map input.
pub const INPUT_MAP: &str = "obstacle_map";
/// Name of the state input.
pub const INPUT_STATE: &str = "state";
/// Name of the command input.
pub const INPUT_COMMAND: &str = "command";
/// Name of the mean-action output.
pub const OUTPUT_MEAN: &str = "accel_mean";
/// Name of the log-std output.
pub const OUTPUT_LOG_STD: &str = "log_std";
/// Name of the value output.
pub const OUTPUT_VALUE: &str = "value";

/// Metadata key: policy name.
pub const META_NAME: &str = "dynav.name";
/// Metadata key: model version (decimal u64).
pub const META_VERSION: &str = "dynav.version";
/// Metadata key: network preset.
pub const META_PRESET: &str = "dynav.preset";
/// Metadata key: `a_max` in m/s^2.
pub const META_A_MAX: &str = "dynav.a_max";
/// Metadata key: observation spec text.
pub const META_OBS_SPEC: &str = "dynav.obs_spec";
/// Metadata key: observation spec hash.
pub const META_OBS_SPEC_HASH: &str = "dynav.obs_spec_hash";

/// Per-observation shapes (without the batch axis) of the three inputs, in order.
pub const INPUTS: [(&str, &[i64]); 3] = [
    (INPUT_MAP, &[1, OBS_MAP_ROWS as i64, OBS_MAP_COLS as i64]),
    (INPUT_STATE, &[STATE_LEN as i64]),
    (INPUT_COMMAND, &[COMMAND_LEN as i64]),
];

/// Outputs and their shapes: `None` stands for the batch axis.
pub const OUTPUTS: [(&str, &[Option<i64>]); 3] =
    [(OUTPUT_MEAN, &[None, Some(2)]), (OUTPUT_LOG_STD, &[Some(2)]), (OUTPUT_VALUE, &[None, Some(1)])];

/// Values per observation of each input, in order.
pub const INPUT_LENS: [usize; 3] = [OBS_MAP_LEN, STATE_LEN, COMMAND_LEN];

/// What a model's metadata says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMeta {
    /// Policy name the model was made for.
    pub name: String,
    /// Model version.
    pub version: u64,
    /// Network preset.
    pub preset: String,
    /// Output scale, m/s^2.
    pub a_max: f32,
    /// Observation spec text.
    pub obs_spec: String,
    /// Observation spec hash.
    pub obs_spec_hash: String,
}

/// A contract violation, with what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("model does not meet the dynav policy contract: {0}")]
pub struct ContractError(pub String);

impl ModelMeta {
    /// Reads and checks the metadata through `get` (key -> value).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Self, ContractError> {
        let need = |k: &str| get(k).ok_or_else(|| ContractError(format!("metadata key {k:?} is missing")));
        let version = need(META_VERSION)?;
        let version = version
            .trim()
            .parse::<u64>()
            .map_err(|_| ContractError(format!("{META_VERSION} = {version:?} is not an unsigned integer")))?;
        let a_max = need(META_A_MAX)?;
        let a_max = a_max
            .trim()
            .parse::<f32>()
            .ok()
            .filter(|a| a.is_finite() && *a > 0.0)
            .ok_or_else(|| ContractError(format!("{META_A_MAX} = {a_max:?} is not a positive number")))?;
        let obs_spec = need(META_OBS_SPEC)?;
        let obs_spec_hash = need(META_OBS_SPEC_HASH)?;
        let computed = dynav_proto::obs::fnv1a_hex(&obs_spec);
        if computed != obs_spec_hash {
            return Err(ContractError(format!(
                "{META_OBS_SPEC_HASH} = {obs_spec_hash} but the hash of {META_OBS_SPEC} is {computed}"
            )));
        }
        Ok(Self { name: need(META_NAME)?, version, preset: need(META_PRESET)?, a_max, obs_spec, obs_spec_hash })
    }
}

/// Checks a graph's inputs and outputs: `(name, shape)` with `-1` for dynamic axes.
pub fn check_signature(inputs: &[(String, Vec<i64>)], outputs: &[(String, Vec<i64>)]) -> Result<(), ContractError> {
    for (name, want) in INPUTS {
        let Some((_, shape)) = inputs.iter().find(|(n, _)| n == name) else {
            let have: Vec<&str> = inputs.iter().map(|(n, _)| n.as_str()).collect();
            return Err(ContractError(format!("input {name:?} is missing (the model has {have:?})")));
        };
        let ok = shape.len() == want.len() + 1 && shape[0] <= 0 && shape[1..] == *want;
        if !ok {
            return Err(ContractError(format!(
                "input {name:?} has shape {shape:?}, expected [N, {want:?}] with N dynamic"
            )));
        }
    }
    if inputs.len() != INPUTS.len() {
        let extra: Vec<&str> =
            inputs.iter().map(|(n, _)| n.as_str()).filter(|n| INPUTS.iter().all(|(m, _)| m != n)).collect();
        return Err(ContractError(format!("unexpected inputs {extra:?}")));
    }
    for (name, want) in OUTPUTS {
        let Some((_, shape)) = outputs.iter().find(|(n, _)| n == name) else {
            let have: Vec<&str> = outputs.iter().map(|(n, _)| n.as_str()).collect();
            return Err(ContractError(format!("output {name:?} is missing (the model has {have:?})")));
        };
        let ok = shape.len() == want.len()
            && shape.iter().zip(want).all(|(s, w)| match w {
                None => *s <= 0,
                Some(w) => s == w,
            });
        if !ok {
            return Err(ContractError(format!(
                "output {name:?} has shape {shape:?}, expected {want:?} (None = batch)"
            )));
        }
    }
    Ok(())
}

/// `(name, shape)` of a graph's inputs or outputs.
pub type Signature = Vec<(String, Vec<i64>)>;

/// The policy contract as one value: what the server checks before it serves a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PolicySpec;

impl PolicySpec {
    /// Inputs and their per-observation shapes.
    pub const INPUTS: [(&'static str, &'static [i64]); 3] = INPUTS;
    /// Outputs and their shapes (`None` = batch axis).
    pub const OUTPUTS: [(&'static str, &'static [Option<i64>]); 3] = OUTPUTS;

    /// Checks a graph's signature (see [`check_signature`]).
    pub fn check_signature(&self, inputs: &Signature, outputs: &Signature) -> Result<(), ContractError> {
        check_signature(inputs, outputs)
    }

    /// Reads and checks a model's metadata (see [`ModelMeta::from_lookup`]).
    pub fn check_metadata(&self, get: impl Fn(&str) -> Option<String>) -> Result<ModelMeta, ContractError> {
        ModelMeta::from_lookup(get)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn good() -> (Signature, Signature) {
        (
            vec![
                ("obstacle_map".into(), vec![-1, 1, 36, 36]),
                ("state".into(), vec![-1, 4]),
                ("command".into(), vec![-1, 2]),
            ],
            vec![("accel_mean".into(), vec![-1, 2]), ("log_std".into(), vec![2]), ("value".into(), vec![-1, 1])],
        )
    }

    #[test]
    fn a_conforming_signature_passes() {
        let (i, o) = good();
        assert_eq!(check_signature(&i, &o), Ok(()));
    }

    #[test]
    fn wrong_names_shapes_and_fixed_batches_are_refused() {
        let (mut i, o) = good();
        i[1].0 = "velocity".into();
        assert!(check_signature(&i, &o).unwrap_err().0.contains("input \"state\" is missing"));
        let (mut i, o) = good();
        i[0].1 = vec![-1, 36, 36];
        assert!(check_signature(&i, &o).is_err());
        let (mut i, o) = good();
        i[2].1 = vec![8, 2];
        assert!(check_signature(&i, &o).unwrap_err().0.contains("N dynamic"));
        let (i, mut o) = good();
        o[1].1 = vec![-1, 2];
        assert!(check_signature(&i, &o).is_err());
        let (mut i, o) = good();
        i.push(("extra".into(), vec![-1]));
        assert!(check_signature(&i, &o).unwrap_err().0.contains("extra"));
    }

    #[test]
    fn metadata_is_parsed_and_its_hash_checked() {
        let spec = dynav_proto::obs::obs_spec(&Default::default(), dynav_proto::obs::DEFAULT_COLUMN_S);
        let hash = dynav_proto::obs::fnv1a_hex(&spec);
        let meta = |k: &str| -> Option<String> {
            match k {
                META_NAME => Some("p".into()),
                META_VERSION => Some("12".into()),
                META_PRESET => Some("small".into()),
                META_A_MAX => Some("6".into()),
                META_OBS_SPEC => Some(spec.clone()),
                META_OBS_SPEC_HASH => Some(hash.clone()),
                _ => None,
            }
        };
        let m = ModelMeta::from_lookup(meta).expect("valid");
        assert_eq!((m.version, m.a_max), (12, 6.0));
        let bad_hash = |k: &str| if k == META_OBS_SPEC_HASH { Some("0000000000000000".into()) } else { meta(k) };
        assert!(ModelMeta::from_lookup(bad_hash).unwrap_err().0.contains("hash"));
        let no_version = |k: &str| if k == META_VERSION { None } else { meta(k) };
        assert!(ModelMeta::from_lookup(no_version).unwrap_err().0.contains("dynav.version"));
        let neg = |k: &str| if k == META_A_MAX { Some("-2".into()) } else { meta(k) };
        assert!(ModelMeta::from_lookup(neg).is_err());
    }
}
