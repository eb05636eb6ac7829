//! A policy model: an ONNX Runtime session checked against the contract before it may serve.

use crate::runtime;
use crate::spec::{self, ContractError, ModelMeta};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::TensorRef;
use std::path::Path;

/// Errors of loading or running a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// ONNX Runtime is not available.
    #[error(transparent)]
    Runtime(#[from] runtime::RuntimeError),
    /// The file could not be read.
    #[error("cannot read {path}: {detail}")]
    Io {
        /// File.
        path: String,
        /// OS error.
        detail: String,
    },
    /// ONNX Runtime refused the model (not ONNX, unsupported operator, ...).
    #[error("ONNX Runtime cannot load the model: {0}")]
    Load(String),
    /// The model does not meet the policy contract.
    #[error(transparent)]
    Contract(#[from] ContractError),
    /// Inputs of the wrong size.
    #[error("bad inputs: {0}")]
    Inputs(String),
    /// Inference failed.
    #[error("inference failed: {0}")]
    Run(String),
}

/// Execution provider.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Device {
    /// ONNX Runtime's CPU provider.
    #[default]
    Cpu,
    /// The CUDA provider (needs a GPU build of ONNX Runtime and the `cuda` feature).
    Cuda(i32),
}

/// How to run a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelOptions {
    /// Intra-op threads (ONNX Runtime's per-operator parallelism).
    pub intra_threads: usize,
    /// Let idle intra-op threads spin (lower latency, burns a core).
    pub spinning: bool,
    /// Execution provider.
    pub device: Device,
}

impl Default for ModelOptions {
    fn default() -> Self {
        Self { intra_threads: 1, spinning: false, device: Device::Cpu }
    }
}

/// The outputs of one batch.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Outputs {
    /// `[N, 2]` tanh-squashed mean actions in [-1, 1].
    pub accel_mean: Vec<f32>,
    /// Log standard deviation (before the tanh).
    pub log_std: [f32; 2],
    /// `[N]` values.
    pub value: Vec<f32>,
}

/// A loaded, contract-checked model.
#[derive(Debug)]
pub struct PolicyModel {
    session: Session,
    meta: ModelMeta,
    sha256: String,
    inputs: Vec<String>,
    outputs: Vec<String>,
}

fn shape_of(outlet: &ort::value::Outlet) -> Vec<i64> {
    outlet.dtype().tensor_shape().map(|s| s.to_vec()).unwrap_or_default()
}

impl PolicyModel {
    /// Loads a model from ONNX bytes and checks it against the contract.
    pub fn from_bytes(bytes: &[u8], opts: &ModelOptions) -> Result<Self, ModelError> {
        let env = runtime::environment(None)?;
        let load = |e: String| ModelError::Load(e);
        let mut builder = Session::builder(env)
            .map_err(|e| load(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| load(e.to_string()))?
            .with_intra_threads(opts.intra_threads.max(1))
            .map_err(|e| load(e.to_string()))?
            .with_intra_op_spinning(opts.spinning)
            .map_err(|e| load(e.to_string()))?;
        match opts.device {
            Device::Cpu => {}
            #[cfg(feature = "cuda")]
            Device::Cuda(id) => {
                builder = builder
                    .with_execution_providers([ort::ep::CUDA::default().with_device_id(id).build().error_on_failure()])
                    .map_err(|e| load(e.to_string()))?;
            }
            #[cfg(not(feature = "cuda"))]
            Device::Cuda(_) => {
                return Err(load("this build has no CUDA support: rebuild with `--features dynav-policy/cuda`".into()))
            }
        }
        let session = builder.commit_from_memory(bytes).map_err(|e| load(e.to_string()))?;
        let inputs: Vec<(String, Vec<i64>)> =
            session.inputs().iter().map(|o| (o.name().to_string(), shape_of(o))).collect();
        let outputs: Vec<(String, Vec<i64>)> =
            session.outputs().iter().map(|o| (o.name().to_string(), shape_of(o))).collect();
        spec::PolicySpec.check_signature(&inputs, &outputs)?;
        let md = session.metadata().map_err(|e| load(e.to_string()))?;
        let meta = spec::PolicySpec.check_metadata(|k| md.custom(k))?;
        drop(md);
        Ok(Self {
            meta,
            sha256: runtime::sha256_bytes(bytes),
            inputs: inputs.into_iter().map(|(n, _)| n).collect(),
            outputs: outputs.into_iter().map(|(n, _)| n).collect(),
            session,
        })
    }

    /// Loads a model file.
    pub fn from_file(path: &Path, opts: &ModelOptions) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path)
            .map_err(|e| ModelError::Io { path: path.display().to_string(), detail: e.to_string() })?;
        Self::from_bytes(&bytes, opts)
    }

    /// The model's metadata.
    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// SHA-256 of the ONNX bytes.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// Input names, in graph order.
    pub fn input_names(&self) -> &[String] {
        &self.inputs
    }

    /// Output names, in graph order.
    pub fn output_names(&self) -> &[String] {
        &self.outputs
    }

    /// Runs `n` observations: `maps` n*1296, `states` n*4, `commands` n*2 values.
    pub fn run(&mut self, n: usize, maps: &[f32], states: &[f32], commands: &[f32]) -> Result<Outputs, ModelError> {
        for (name, (data, per)) in
            spec::INPUTS.iter().map(|(n, _)| *n).zip([maps, states, commands].into_iter().zip(spec::INPUT_LENS))
        {
            if data.len() != n * per {
                return Err(ModelError::Inputs(format!("{name} has {} values, expected {n} x {per}", data.len())));
            }
        }
        if n == 0 {
            return Ok(Outputs::default());
        }
        let run = |e: ort::Error| ModelError::Run(e.to_string());
        let t_map = TensorRef::from_array_view(([n, 1, 36, 36], maps)).map_err(run)?;
        let t_state = TensorRef::from_array_view(([n, 4], states)).map_err(run)?;
        let t_cmd = TensorRef::from_array_view(([n, 2], commands)).map_err(run)?;
        let out = self
            .session
            .run(ort::inputs![spec::INPUT_MAP => t_map, spec::INPUT_STATE => t_state, spec::INPUT_COMMAND => t_cmd])
            .map_err(run)?;
        let get = |name: &str, want: usize| -> Result<Vec<f32>, ModelError> {
            let v = out.get(name).ok_or_else(|| ModelError::Run(format!("output {name} missing")))?;
            let (_, data) = v.try_extract_tensor::<f32>().map_err(run)?;
            if data.len() != want {
                return Err(ModelError::Run(format!("output {name} has {} values, expected {want}", data.len())));
            }
            Ok(data.to_vec())
        };
        let accel_mean = get(spec::OUTPUT_MEAN, n * 2)?;
        let log_std = get(spec::OUTPUT_LOG_STD, 2)?;
        let value = get(spec::OUTPUT_VALUE, n)?;
        if let Some(bad) = accel_mean.iter().chain(&log_std).chain(&value).find(|v| !v.is_finite()) {
            return Err(ModelError::Run(format!("the model produced a non-finite output ({bad})")));
        }
        Ok(Outputs { accel_mean, log_std: [log_std[0], log_std[1]], value })
    }
}
