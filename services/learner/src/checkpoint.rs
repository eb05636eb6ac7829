//! Checkpoints: everything a run needs to go on where it stopped, in one file written
//! atomically (temporary file, fsync, rename).
//!
//! Layout: the 8 bytes `DYNAVCK1`, a little-endian u64 length, a JSON header ([`CheckpointMeta`]:
//! counters, optimiser step, RNG state, config), then three f32 little-endian arrays of equal
//! length: the parameters (in `ppo::flatten_params` order), Adam's first and second moments.

use crate::ppo::Adam;
use crate::train::TrainError;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 8] = b"DYNAVCK1";

/// A run's progress counters: kept by the learner, saved in every checkpoint (at the top level
/// of its JSON header) and reported when a run ends.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RunCounters {
    /// Policy version of the parameters.
    pub version: u64,
    /// Env steps learned from.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Chunks learned from.
    pub chunks_used: u64,
    /// Chunks dropped (stale, undecodable, invalid or of another policy).
    pub chunks_dropped: u64,
    /// Wall time over all sessions of the run so far, s.
    pub wall_time: f64,
}

/// The counters and settings of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// The training config (TOML) the run uses.
    pub config_toml: String,
    /// The run's counters (flattened: their keys sit at the top level of the header).
    #[serde(flatten)]
    pub counters: RunCounters,
    /// Adam's step count.
    pub adam_t: u64,
    /// Seed of the minibatch RNG.
    pub rng_seed: [u8; 32],
    /// Its stream.
    pub rng_stream: u64,
    /// Its word position (as a decimal string: u128 does not fit JSON numbers).
    pub rng_word_pos: String,
    /// Parameter count.
    pub params: usize,
    /// Running statistics of the value targets (`ppo.normalize_values`); absent in checkpoints
    /// written before value normalisation.
    #[serde(default)]
    pub value_norm: Option<crate::ppo::ValueNorm>,
}

/// A loaded checkpoint.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Counters and settings.
    pub meta: CheckpointMeta,
    /// Parameters.
    pub params: Vec<f32>,
    /// Adam state (moments and step; betas and epsilon come from the config).
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

impl Checkpoint {
    /// Captures the state.
    pub fn capture(mut meta: CheckpointMeta, params: &[f32], adam: &Adam, rng: &ChaCha8Rng) -> Self {
        meta.adam_t = adam.t;
        meta.rng_seed = rng.get_seed();
        meta.rng_stream = rng.get_stream();
        meta.rng_word_pos = rng.get_word_pos().to_string();
        meta.params = params.len();
        Self { meta, params: params.to_vec(), m: adam.m.clone(), v: adam.v.clone() }
    }

    /// The minibatch RNG at the saved position.
    ///
    /// # Errors
    /// [`TrainError::Checkpoint`] if the position is unreadable.
    pub fn rng(&self) -> Result<ChaCha8Rng, TrainError> {
        use rand::SeedableRng;
        let mut r = ChaCha8Rng::from_seed(self.meta.rng_seed);
        r.set_stream(self.meta.rng_stream);
        let pos: u128 = self.meta.rng_word_pos.parse().map_err(|_| TrainError::Checkpoint {
            path: String::new(),
            detail: format!("bad rng_word_pos {:?}", self.meta.rng_word_pos),
        })?;
        r.set_word_pos(pos);
        Ok(r)
    }

    /// Writes the checkpoint to `path` atomically.
    ///
    /// # Errors
    /// [`TrainError::Io`], or [`TrainError::CheckpointHeader`] if the header cannot be encoded.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let header = serde_json::to_vec(&self.meta).map_err(|source| TrainError::CheckpointHeader {
            path: path.display().to_string(),
            what: "cannot encode the header",
            source,
        })?;
        let mut bytes = Vec::with_capacity(16 + header.len() + 12 * self.params.len());
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&header);
        for arr in [&self.params, &self.m, &self.v] {
            for x in arr.iter() {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
        }
        crate::atomic::write_atomically(path, &bytes).map_err(|e| TrainError::io(path, e))
    }

    /// The training config of the run that wrote this checkpoint (`meta.config_toml`), read from
    /// the checkpoint at `path` (named in the error).
    ///
    /// # Errors
    /// [`TrainError::Checkpoint`] when the stored config no longer parses.
    pub fn train_config(&self, path: &Path) -> Result<crate::train::TrainConfig, TrainError> {
        crate::train::TrainConfig::from_toml(&self.meta.config_toml).map_err(|e| TrainError::Checkpoint {
            path: path.display().to_string(),
            detail: format!("its config: {e}"),
        })
    }

    /// Reads a checkpoint.
    ///
    /// # Errors
    /// [`TrainError::Io`], or [`TrainError::Checkpoint`] / [`TrainError::CheckpointHeader`] saying
    /// what is wrong with the file.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        let bad = |detail: String| TrainError::Checkpoint { path: path.display().to_string(), detail };
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(bad("not a dynav checkpoint (no DYNAVCK1 header)".into()));
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(&bytes[8..16]);
        let hlen = u64::from_le_bytes(len) as usize;
        let header = bytes.get(16..16usize.saturating_add(hlen)).ok_or_else(|| bad("truncated header".into()))?;
        let meta: CheckpointMeta = serde_json::from_slice(header).map_err(|source| TrainError::CheckpointHeader {
            path: path.display().to_string(),
            what: "bad header",
            source,
        })?;
        let body = &bytes[16 + hlen..];
        let n = meta.params;
        if body.len() != 12 * n {
            return Err(bad(format!("{} bytes of arrays, expected 3 x {n} f32 = {}", body.len(), 12 * n)));
        }
        let floats: Vec<f32> = body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let (params, rest) = floats.split_at(n);
        let (m, v) = rest.split_at(n);
        Ok(Self { meta, params: params.to_vec(), m: m.to_vec(), v: v.to_vec() })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn save_load_round_trip_restores_the_rng_stream() {
        let dir = std::env::temp_dir().join(format!("dynav-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("checkpoint.bin");
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let _: u64 = rng.random();
        let mut adam = Adam::new(3, 0.9, 0.999, 1e-8);
        let mut p = vec![1.0, 2.0, 3.0];
        adam.step(&mut p, &[0.1, -0.2, 0.3], 0.01);
        let meta = CheckpointMeta {
            config_toml: "[run]\n".into(),
            counters: RunCounters {
                version: 7,
                env_steps: 1234,
                updates: 6,
                chunks_used: 30,
                chunks_dropped: 1,
                wall_time: 12.5,
            },
            adam_t: 0,
            rng_seed: [0; 32],
            rng_stream: 0,
            rng_word_pos: String::new(),
            params: 0,
            value_norm: Some(crate::ppo::ValueNorm { count: 4.0, mean: 5.0, m2: 500.0 }),
        };
        let ck = Checkpoint::capture(meta, &p, &adam, &rng);
        ck.save(&path).unwrap();
        let back = Checkpoint::load(&path).unwrap();
        assert_eq!(back.meta, ck.meta);
        assert_eq!((back.params.clone(), back.m.clone(), back.v.clone()), (p, adam.m.clone(), adam.v.clone()));
        assert_eq!(back.meta.adam_t, 1);
        let mut restored = back.rng().unwrap();
        assert_eq!(restored.random::<u64>(), rng.random::<u64>(), "the RNG goes on where it stopped");
        std::fs::write(&path, b"garbage").unwrap();
        assert!(Checkpoint::load(&path).unwrap_err().to_string().contains("not a dynav checkpoint"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A header as written before the counters were grouped in [`RunCounters`]: they sit at
    /// the top level of the JSON object, which is where `#[serde(flatten)]` still reads and
    /// writes them.
    #[test]
    fn header_in_the_flat_form_still_loads() {
        let seed: Vec<String> = (0..32).map(|i| i.to_string()).collect();
        let header = format!(
            r#"{{"config_toml":"[run]\n","version":7,"env_steps":1234,"updates":6,"chunks_used":30,
                "chunks_dropped":1,"wall_time":12.5,"adam_t":6,"rng_seed":[{}],"rng_stream":0,
                "rng_word_pos":"96","params":3}}"#,
            seed.join(",")
        );
        let meta: CheckpointMeta = serde_json::from_str(&header).unwrap();
        assert_eq!(
            meta.counters,
            RunCounters {
                version: 7,
                env_steps: 1234,
                updates: 6,
                chunks_used: 30,
                chunks_dropped: 1,
                wall_time: 12.5
            }
        );
        assert_eq!((meta.adam_t, meta.rng_stream, meta.params), (6, 0, 3));
        assert_eq!(meta.rng_seed[31], 31);
        assert_eq!(meta.rng_word_pos, "96");
        assert_eq!(meta.value_norm, None, "absent before value normalisation");
        // And it is written back in the same flat form.
        let v = serde_json::to_value(&meta).unwrap();
        let o = v.as_object().unwrap();
        assert!(!o.contains_key("counters"));
        assert_eq!((o["version"].as_u64(), o["chunks_dropped"].as_u64()), (Some(7), Some(1)));
        assert_eq!(o["wall_time"].as_f64(), Some(12.5));
        let back: CheckpointMeta = serde_json::from_value(v).unwrap();
        assert_eq!(back, meta);
    }
}
