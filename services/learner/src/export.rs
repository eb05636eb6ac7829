//! ONNX export of a [`PolicyNet`] to the policy contract (services/policy/src/spec.rs).
//!
//! The ModelProto is built from the ONNX protobuf types of `onnx-protobuf` (rust-protobuf) and
//! serialised by protobuf itself. burn-onnx cannot export a dynamic batch axis for this model,
//! so the graph is written here, node by node, mirroring [`PolicyNet::forward`]:
//!
//! * inputs `obstacle_map` [N,1,36,36], `state` [N,4], `command` [N,2] (f32, symbolic `N`);
//! * outputs `accel_mean` [N,2], `log_std` [2], `value` [N,1];
//! * ops: Conv (pads 1), MaxPool (3x3, strides 2, pads 1; with `pool = "time"` 1x3, strides
//!   (1, 2), pads on the time axis only), Relu, Add, Flatten, Gemm (burn's
//!   `[in, out]` weights, `transB = 0`), Mul by the constant input scales, Concat, Tanh, Identity;
//!   with `map_input = "proximity"` a Sub (`1 - map`) first; with `sector_padding = "circular"`
//!   each Conv and MaxPool pads the time axis only and is preceded by the sector wrap (two
//!   Slices of the last and first row, Concat on axis 2); with `map_skip = k` a Slice of the
//!   newest k columns, Flattened into the Concat after the state and command; with
//!   `frame = "goal"` the goal frame first (`net::GoalFrame`): MatMul of the command with the
//!   sector centres, ArgMax, Add + Mod of the row offsets, Reshape + Expand + GatherElements of
//!   the map rows, Gather of the rotation tables, and Reshape + MatMul + Reshape of the state, the
//!   command and, at the end, the actor's pre-tanh mean;
//! * with `range_rate` the rate channel (`net::range_rate_channel`) is Concatenated to the map on
//!   axis 1 before the first Conv: Slices of the newer and older columns, Sub, Mul, a Slice of
//!   the velocity, MatMul with the sector centres, Reshape, Add, Div, Clip, Less + And + Cast for
//!   the mask, Mul, and Pad of the oldest columns; with `neighbours` the older columns wrapped
//!   (Slice + Concat on the sector axis) and, per neighbour, Slice, Less + Not + Cast + Mul + Add
//!   (free cells pushed away), Sub, Abs, Less and Where; with `surface` both columns wrapped the
//!   same way, Min over the neighbours' Slices, and LessOrEqual + Less + And for the mask;
//! * with `head = "q"` (the DQN baseline) the actor Gemm gives the Q-values `[N, 9]`: ArgMax
//!   (keepdims 0) and Gather of the action table [`DQN_ACTIONS`] give the greedy acceleration (no
//!   Tanh), turned back from the goal frame like the mean; `value` is their ReduceMax;
//! * opset 17, IR version 8;
//! * `metadata_props`: `dynav.name`, `dynav.version`, `dynav.preset`, `dynav.a_max`,
//!   `dynav.obs_spec` and `dynav.obs_spec_hash` of the encoder configuration.

use crate::config::{Frame, Head, MapInput, Pool, RangeRate, SectorPadding};
use crate::net::{
    command_scale, dqn_action_table, goal_frame_tables, sector_centres, state_scale, PolicyNet, DQN_ACTIONS, GOAL_ROW,
    VELOCITY_SCALE,
};
use burn::module::Param;
use burn::tensor::Tensor;
use dynav_proto::encoder::EncoderConfig;
use dynav_proto::msg::dynav_msgs::{OBS_MAP_COLS, OBS_MAP_ROWS};
use onnx_protobuf::attribute_proto::AttributeType;
use onnx_protobuf::tensor_proto::DataType;
use onnx_protobuf::tensor_shape_proto::{dimension, Dimension};
use onnx_protobuf::{
    type_proto, AttributeProto, GraphProto, Message, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto,
    TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};
use protobuf::{EnumOrUnknown, MessageField};
use std::path::Path;

/// ONNX opset of the exported graph.
pub const OPSET: i64 = 17;
/// ONNX IR version of the exported file.
pub const IR_VERSION: i64 = 8;
/// Name of the symbolic batch axis.
pub const BATCH_DIM: &str = "N";

// The contract's names (kept equal to dynav_policy::spec, which this crate does not depend on
// outside its tests; a test checks them).
const INPUT_MAP: &str = "obstacle_map";
const INPUT_STATE: &str = "state";
const INPUT_COMMAND: &str = "command";
const OUTPUT_MEAN: &str = "accel_mean";
const OUTPUT_LOG_STD: &str = "log_std";
const OUTPUT_VALUE: &str = "value";

/// Metadata keys, as in dynav_policy::spec.
pub mod keys {
    /// Policy name.
    pub const NAME: &str = "dynav.name";
    /// Model version.
    pub const VERSION: &str = "dynav.version";
    /// Network preset.
    pub const PRESET: &str = "dynav.preset";
    /// `a_max` in m/s^2.
    pub const A_MAX: &str = "dynav.a_max";
    /// Observation spec text.
    pub const OBS_SPEC: &str = "dynav.obs_spec";
    /// Observation spec hash.
    pub const OBS_SPEC_HASH: &str = "dynav.obs_spec_hash";
}

/// Errors of the export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The policy name is not one key chunk of `dynav/policy/{name}/*`.
    #[error("policy name {0:?} must be non-empty, without whitespace, control characters or any of / * $ # ?")]
    Name(String),
    /// A parameter could not be read back from the network.
    #[error("cannot read parameter {name}: {detail}")]
    Read {
        /// Initializer name.
        name: String,
        /// Why.
        detail: String,
    },
    /// protobuf could not serialise the model.
    #[error("cannot serialise the ONNX model: {0}")]
    Serialise(String),
    /// The file could not be written.
    #[error("cannot write {path}: {detail}")]
    Io {
        /// File.
        path: String,
        /// OS error.
        detail: String,
    },
}

/// What the exported model says about itself, beside the network's own preset and `a_max`.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportMeta {
    /// Policy name (`dynav.name`): the server serves the model under it.
    pub name: String,
    /// Model version (`dynav.version`); the server only hot-swaps to a newer one.
    pub version: u64,
    /// The encoder the observations come from (`dynav.obs_spec` and its hash).
    pub encoder: EncoderConfig,
    /// Seconds between the map's columns: the decision period the model was trained at
    /// (`1 / timing.control_hz`; part of `dynav.obs_spec`).
    pub column_s: f32,
}

impl ExportMeta {
    /// Metadata for `name` at `version` with the default encoder at 20 Hz.
    pub fn new(name: impl Into<String>, version: u64) -> Self {
        Self {
            name: name.into(),
            version,
            encoder: EncoderConfig::default(),
            column_s: dynav_proto::obs::DEFAULT_COLUMN_S,
        }
    }

    /// Metadata for `name` at `version` for observations of `sim` (its encoder and decision
    /// period).
    pub fn for_sim(name: impl Into<String>, version: u64, sim: &dynav_sim::config::SimConfig) -> Self {
        Self { name: name.into(), version, encoder: sim.encoder.clone(), column_s: 1.0 / sim.timing.control_hz }
    }
}

fn dims(shape: &[Option<i64>]) -> TensorShapeProto {
    let mut s = TensorShapeProto::new();
    s.dim = shape
        .iter()
        .map(|d| {
            let mut dim = Dimension::new();
            dim.value = Some(match d {
                Some(v) => dimension::Value::DimValue(*v),
                None => dimension::Value::DimParam(BATCH_DIM.to_string()),
            });
            dim
        })
        .collect();
    s
}

fn value_info(name: &str, shape: &[Option<i64>]) -> ValueInfoProto {
    let mut t = type_proto::Tensor::new();
    t.elem_type = DataType::FLOAT as i32;
    t.shape = MessageField::some(dims(shape));
    let mut ty = TypeProto::new();
    ty.value = Some(type_proto::Value::TensorType(t));
    let mut v = ValueInfoProto::new();
    v.name = name.to_string();
    v.type_ = MessageField::some(ty);
    v
}

fn ints(name: &str, values: &[i64]) -> AttributeProto {
    let mut a = AttributeProto::new();
    a.name = name.to_string();
    a.type_ = EnumOrUnknown::new(AttributeType::INTS);
    a.ints = values.to_vec();
    a
}

fn int(name: &str, value: i64) -> AttributeProto {
    let mut a = AttributeProto::new();
    a.name = name.to_string();
    a.type_ = EnumOrUnknown::new(AttributeType::INT);
    a.i = value;
    a
}

/// Builds the graph node by node.
struct Graph {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    /// Wrap the sector axis before every Conv and MaxPool.
    circular: bool,
}

impl Graph {
    fn init_i64(&mut self, name: &str, data: Vec<i64>) -> String {
        if !self.inits.iter().any(|t| t.name == name) {
            let mut t = TensorProto::new();
            t.name = name.to_string();
            t.data_type = DataType::INT64 as i32;
            t.dims = vec![data.len() as i64];
            t.int64_data = data;
            self.inits.push(t);
        }
        name.to_string()
    }

    /// The sector wrap of `x` (see `net::wrap_sectors`) when the graph is circular, else `x`.
    fn wrap(&mut self, x: &str, name: &str) -> String {
        if self.circular {
            self.wrap_by(x, 1, name)
        } else {
            x.to_string()
        }
    }

    /// `x` with its last `k` sectors put before its first and its first `k` after its last (see
    /// `net::wrap_sectors_by`): Slice, Slice and Concat on the sector axis. The Concat is node
    /// `name`; the Slices are `name.top` and `name.bottom`.
    fn wrap_by(&mut self, x: &str, k: usize, name: &str) -> String {
        // Counted from the end, so it serves any sector count (the pooled stages have fewer).
        let k = k as i64;
        let axis = self.init_i64("wrap.axes", vec![2]);
        let (last_s, last_e) =
            (self.init_i64(&format!("wrap{k}.last.starts"), vec![-k]), self.init_i64("wrap.last.ends", vec![i64::MAX]));
        let (first_s, first_e) =
            (self.init_i64("wrap.first.starts", vec![0]), self.init_i64(&format!("wrap{k}.first.ends"), vec![k]));
        let top =
            self.op("Slice", &format!("{name}.top"), &[x, &last_s, &last_e, &axis], &format!("{name}.top.out"), vec![]);
        let bottom = self.op(
            "Slice",
            &format!("{name}.bottom"),
            &[x, &first_s, &first_e, &axis],
            &format!("{name}.bottom.out"),
            vec![],
        );
        self.op("Concat", name, &[&top, x, &bottom], &format!("{name}.out"), vec![int("axis", 2)])
    }

    fn pads(&self) -> [i64; 4] {
        if self.circular {
            [0, 1, 0, 1]
        } else {
            [1, 1, 1, 1]
        }
    }

    fn init(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> String {
        let mut t = TensorProto::new();
        t.name = name.to_string();
        t.data_type = DataType::FLOAT as i32;
        t.dims = dims.iter().map(|&d| d as i64).collect();
        t.float_data = data;
        self.inits.push(t);
        name.to_string()
    }

    fn param<const D: usize>(&mut self, name: &str, p: &Param<Tensor<D>>) -> Result<String, ExportError> {
        let t = p.val();
        let shape = t.dims();
        let data = t
            .into_data()
            .try_into_vec::<f32>()
            .map_err(|e| ExportError::Read { name: name.to_string(), detail: format!("{e:?}") })?;
        Ok(self.init(name, &shape, data))
    }

    /// Adds a node whose single output is named `out`.
    fn op(&mut self, op: &str, name: &str, inputs: &[&str], out: &str, attrs: Vec<AttributeProto>) -> String {
        let mut n = NodeProto::new();
        n.op_type = op.to_string();
        n.name = name.to_string();
        n.input = inputs.iter().map(|s| s.to_string()).collect();
        n.output = vec![out.to_string()];
        n.attribute = attrs;
        self.nodes.push(n);
        out.to_string()
    }

    fn conv(&mut self, x: &str, prefix: &str, conv: &burn::nn::conv::Conv2d) -> Result<String, ExportError> {
        let w = self.param(&format!("{prefix}.weight"), &conv.weight)?;
        let mut inputs = vec![x.to_string(), w];
        if let Some(b) = &conv.bias {
            inputs.push(self.param(&format!("{prefix}.bias"), b)?);
        }
        let x = self.wrap(x, &format!("{prefix}.wrap"));
        inputs[0] = x;
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let attrs = vec![ints("kernel_shape", &[3, 3]), ints("pads", &self.pads()), ints("strides", &[1, 1])];
        Ok(self.op("Conv", prefix, &inputs, &format!("{prefix}.out"), attrs))
    }

    fn gemm(
        &mut self,
        x: &str,
        prefix: &str,
        lin: &burn::nn::Linear,
        out: Option<&str>,
    ) -> Result<String, ExportError> {
        let w = self.param(&format!("{prefix}.weight"), &lin.weight)?;
        let mut inputs = vec![x.to_string(), w];
        if let Some(b) = &lin.bias {
            inputs.push(self.param(&format!("{prefix}.bias"), b)?);
        }
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let out = out.map_or_else(|| format!("{prefix}.out"), str::to_string);
        Ok(self.op("Gemm", prefix, &inputs, &out, vec![int("transB", 0)]))
    }

    fn relu(&mut self, x: &str, name: &str) -> String {
        self.op("Relu", name, &[x], &format!("{name}.out"), vec![])
    }

    /// `x` `[N, 2 m]` through `Reshape [N, m, 2] -> MatMul r [N, 2, 2] -> Reshape [N, 2 m]`.
    fn turn(&mut self, x: &str, r: &str, width: i64, name: &str) -> String {
        let split = self.init_i64(&format!("{name}.split"), vec![-1, width / 2, 2]);
        let join = self.init_i64(&format!("{name}.join"), vec![-1, width]);
        let v = self.op("Reshape", &format!("{name}.split"), &[x, &split], &format!("{name}.split.out"), vec![]);
        let v = self.op("MatMul", &format!("{name}.rotate"), &[&v, r], &format!("{name}.rotate.out"), vec![]);
        self.op("Reshape", &format!("{name}.join"), &[&v, &join], &format!("{name}.out"), vec![])
    }
}

/// The goal frame's nodes (see `net::GoalFrame`): the turned map, state and command, and the
/// per-sample rotation back.
struct GoalFrameNodes {
    map: String,
    state: String,
    command: String,
    back: String,
}

fn goal_frame(g: &mut Graph) -> GoalFrameNodes {
    let n = OBS_MAP_ROWS as i64;
    let centres = g.init("goal.centres", &[2, n as usize], sector_centres());
    let scores = g.op("MatMul", "goal.scores", &[INPUT_COMMAND, &centres], "goal.scores.out", vec![]);
    let k = g.op("ArgMax", "goal.sector", &[&scores], "goal.sector.out", vec![int("axis", 1), int("keepdims", 1)]);
    let shift = n - GOAL_ROW as i64;
    let offsets = g.init_i64("goal.offsets", (shift..shift + n).collect());
    let modulus = g.init_i64("goal.modulus", vec![n]);
    let rows = g.op("Add", "goal.rows.add", &[&k, &offsets], "goal.rows.add.out", vec![]);
    let rows = g.op("Mod", "goal.rows.mod", &[&rows, &modulus], "goal.rows.out", vec![]);
    let rows_shape = g.init_i64("goal.rows.shape", vec![-1, 1, n, 1]);
    let rows = g.op("Reshape", "goal.rows.reshape", &[&rows, &rows_shape], "goal.rows.reshape.out", vec![]);
    let map_shape = g.op("Shape", "goal.map.shape", &[INPUT_MAP], "goal.map.shape.out", vec![]);
    let rows = g.op("Expand", "goal.rows.expand", &[&rows, &map_shape], "goal.rows.expand.out", vec![]);
    let map = g.op("GatherElements", "goal.map", &[INPUT_MAP, &rows], "goal.map.out", vec![int("axis", 2)]);
    let flat = g.init_i64("goal.sector.flat", vec![-1]);
    let k = g.op("Reshape", "goal.sector.reshape", &[&k, &flat], "goal.sector.flat.out", vec![]);
    let (into, back) = goal_frame_tables();
    let into = g.init("goal.into.table", &[n as usize, 2, 2], into);
    let back = g.init("goal.back.table", &[n as usize, 2, 2], back);
    let into = g.op("Gather", "goal.into", &[&into, &k], "goal.into.out", vec![int("axis", 0)]);
    let back = g.op("Gather", "goal.back", &[&back, &k], "goal.back.out", vec![int("axis", 0)]);
    let state = g.turn(INPUT_STATE, &into, 4, "goal.state");
    let command = g.turn(INPUT_COMMAND, &into, 2, "goal.command");
    GoalFrameNodes { map, state, command, back }
}

/// The range-rate channel `[N, 1, 36, 36]` of the distance map `map` and the velocity in the first
/// two columns of `state` (see `net::range_rate_channel`).
fn range_rate(g: &mut Graph, map: &str, state: &str, r: &RangeRate) -> String {
    let cols = OBS_MAP_COLS as i64;
    let lag = r.lag as i64;
    let time = g.init_i64("rate.axes", vec![3]);
    let (newer_s, newer_e) =
        (g.init_i64("rate.newer.starts", vec![0]), g.init_i64("rate.newer.ends", vec![cols - lag]));
    let (older_s, older_e) = (g.init_i64("rate.older.starts", vec![lag]), g.init_i64("rate.older.ends", vec![cols]));
    let newer = g.op("Slice", "rate.newer", &[map, &newer_s, &newer_e, &time], "rate.newer.out", vec![]);
    let older = g.op("Slice", "rate.older", &[map, &older_s, &older_e, &time], "rate.older.out", vec![]);
    let one = g.init("rate.one", &[1], vec![1.0]);
    let newer_seen = g.op("Less", "rate.newer.seen", &[&newer, &one], "rate.newer.seen.out", vec![]);
    let kn = r.neighbours.min(OBS_MAP_ROWS / 2) as i64;
    let ks = r.surface.min(OBS_MAP_ROWS / 2) as i64;
    let (diff, older_seen) = if ks > 0 {
        // As net::range_rate_channel: each column's nearest range over sectors s - w ..= s + w,
        // kept where sector s holds its neighbourhood's nearest newer range.
        let rows = OBS_MAP_ROWS as i64;
        let sectors = g.init_i64("wrap.axes", vec![2]);
        let near = |g: &mut Graph, t: &str, tag: &str| {
            let wrapped = g.wrap_by(t, ks as usize, &format!("{tag}.wrap"));
            let mut all = vec![t.to_string()];
            for offset in crate::net::neighbour_offsets(ks as usize) {
                let j = ks + offset as i64;
                let name = format!("{tag}.n{j}");
                let (s, e) = (
                    g.init_i64(&format!("{name}.starts"), vec![j]),
                    g.init_i64(&format!("{name}.ends"), vec![j + rows]),
                );
                all.push(g.op("Slice", &name, &[&wrapped, &s, &e, &sectors], &format!("{name}.out"), vec![]));
            }
            let refs: Vec<&str> = all.iter().map(String::as_str).collect();
            g.op("Min", &format!("{tag}.min"), &refs, &format!("{tag}.min.out"), vec![])
        };
        let newer_near = near(g, &newer, "rate.surface.newer");
        let older_near = near(g, &older, "rate.surface.older");
        let diff = g.op("Sub", "rate.diff", &[&newer, &older_near], "rate.diff.out", vec![]);
        let nearest =
            g.op("LessOrEqual", "rate.surface.nearest", &[&newer, &newer_near], "rate.surface.nearest.out", vec![]);
        let older_seen =
            g.op("Less", "rate.surface.older.seen", &[&older_near, &one], "rate.surface.older.seen.out", vec![]);
        let seen = g.op("And", "rate.older.seen", &[&nearest, &older_seen], "rate.older.seen.out", vec![]);
        (diff, seen)
    } else if kn == 0 {
        let diff = g.op("Sub", "rate.diff", &[&newer, &older], "rate.diff.out", vec![]);
        let seen = g.op("Less", "rate.older.seen", &[&older, &one], "rate.older.seen.out", vec![]);
        (diff, seen)
    } else {
        // As net::range_rate_channel: of the older returns in sectors s - k ..= s + k, the one
        // closest to the newer range, tried in the same order (Less keeps the first on a tie).
        let rows = OBS_MAP_ROWS as i64;
        let sectors = g.init_i64("wrap.axes", vec![2]);
        let wrapped = g.wrap_by(&older, kn as usize, "rate.wrap");
        let away = g.init("rate.free_away", &[1], vec![crate::net::FREE_AWAY]);
        let candidate = |g: &mut Graph, offset: isize| {
            let j = kn + offset as i64;
            let name = format!("rate.n{j}");
            let (s, e) =
                (g.init_i64(&format!("{name}.starts"), vec![j]), g.init_i64(&format!("{name}.ends"), vec![j + rows]));
            let cand = g.op("Slice", &name, &[&wrapped, &s, &e, &sectors], &format!("{name}.out"), vec![]);
            let near = g.op("Less", &format!("{name}.seen"), &[&cand, &one], &format!("{name}.seen.out"), vec![]);
            let free = g.op("Not", &format!("{name}.free"), &[&near], &format!("{name}.free.out"), vec![]);
            let free = g.op(
                "Cast",
                &format!("{name}.free.cast"),
                &[&free],
                &format!("{name}.free.cast.out"),
                vec![int("to", DataType::FLOAT as i64)],
            );
            let pushed = g.op("Mul", &format!("{name}.away"), &[&free, &away], &format!("{name}.away.out"), vec![]);
            let cand = g.op("Add", &format!("{name}.eff"), &[&cand, &pushed], &format!("{name}.eff.out"), vec![]);
            let d = g.op("Sub", &format!("{name}.diff"), &[&newer, &cand], &format!("{name}.diff.out"), vec![]);
            let a = g.op("Abs", &format!("{name}.abs"), &[&d], &format!("{name}.abs.out"), vec![]);
            (d, a)
        };
        let (mut best, mut best_abs) = candidate(g, 0);
        for offset in crate::net::neighbour_offsets(kn as usize) {
            let (d, a) = candidate(g, offset);
            let j = kn + offset as i64;
            let closer =
                g.op("Less", &format!("rate.n{j}.closer"), &[&a, &best_abs], &format!("rate.n{j}.closer.out"), vec![]);
            best = g.op(
                "Where",
                &format!("rate.n{j}.best"),
                &[&closer, &d, &best],
                &format!("rate.n{j}.best.out"),
                vec![],
            );
            best_abs = g.op(
                "Where",
                &format!("rate.n{j}.best_abs"),
                &[&closer, &a, &best_abs],
                &format!("rate.n{j}.best_abs.out"),
                vec![],
            );
        }
        let two = g.init("rate.two", &[1], vec![2.0]);
        let seen = g.op("Less", "rate.older.seen", &[&best_abs, &two], "rate.older.seen.out", vec![]);
        (best, seen)
    };
    let k = g.init("rate.per_second", &[1], vec![r.d_max / (r.lag as f32 * r.column_s)]);
    let speed = g.op("Mul", "rate.speed", &[&diff, &k], "rate.speed.out", vec![]);
    let (v_s, v_e, v_axes) =
        (g.init_i64("rate.v.starts", vec![0]), g.init_i64("rate.v.ends", vec![2]), g.init_i64("rate.v.axes", vec![1]));
    let v = g.op("Slice", "rate.velocity", &[state, &v_s, &v_e, &v_axes], "rate.velocity.out", vec![]);
    let centres = g.init("rate.centres", &[2, OBS_MAP_ROWS], sector_centres());
    let own = g.op("MatMul", "rate.own", &[&v, &centres], "rate.own.out", vec![]);
    let own_shape = g.init_i64("rate.own.shape", vec![-1, 1, OBS_MAP_ROWS as i64, 1]);
    let own = g.op("Reshape", "rate.own.reshape", &[&own, &own_shape], "rate.own.reshape.out", vec![]);
    let rate = g.op("Add", "rate.sum", &[&speed, &own], "rate.sum.out", vec![]);
    let scale = g.init("rate.velocity_scale", &[1], vec![VELOCITY_SCALE]);
    let rate = g.op("Div", "rate.scale", &[&rate, &scale], "rate.scale.out", vec![]);
    let (lo, hi) = (g.init("rate.min", &[], vec![-1.0]), g.init("rate.max", &[], vec![1.0]));
    let rate = g.op("Clip", "rate.clip", &[&rate, &lo, &hi], "rate.clip.out", vec![]);
    let seen = g.op("And", "rate.seen", &[&newer_seen, &older_seen], "rate.seen.out", vec![]);
    let seen = g.op("Cast", "rate.seen.cast", &[&seen], "rate.seen.cast.out", vec![int("to", DataType::FLOAT as i64)]);
    let rate = g.op("Mul", "rate.masked", &[&rate, &seen], "rate.masked.out", vec![]);
    let pads = g.init_i64("rate.pads", vec![0, 0, 0, 0, 0, 0, 0, lag]);
    g.op("Pad", "rate.pad", &[&rate, &pads], "rate.out", vec![])
}

/// Builds the ONNX ModelProto of `net` with `meta`.
pub fn to_model_proto(net: &PolicyNet, meta: &ExportMeta) -> Result<ModelProto, ExportError> {
    // The server serves the model on dynav/policy/{name}/*: a name that is not one key chunk
    // would only fail there.
    if dynav_proto::keys::validate_chunk("policy name", &meta.name).is_err() {
        return Err(ExportError::Name(meta.name.clone()));
    }
    let circular = net.config.sector_padding == SectorPadding::Circular;
    let mut g = Graph { nodes: Vec::new(), inits: Vec::new(), circular };
    let frame = (net.config.frame == Frame::Goal).then(|| goal_frame(&mut g));
    let (mut x, state_in, command_in) = match &frame {
        Some(f) => (f.map.clone(), f.state.clone(), f.command.clone()),
        None => (INPUT_MAP.to_string(), INPUT_STATE.to_string(), INPUT_COMMAND.to_string()),
    };
    let rate_map = x.clone();
    if net.config.map_input == MapInput::Proximity {
        let one = g.init("map.one", &[1], vec![1.0]);
        x = g.op("Sub", "map.proximity", &[&one, &x], "map.proximity.out", vec![]);
    }
    // The newest `map_skip` columns, sector-major, straight to the MLP.
    let skip = if net.config.map_skip > 0 {
        let starts = g.init_i64("skip.starts", vec![0]);
        let ends = g.init_i64("skip.ends", vec![net.config.map_skip as i64]);
        let axes = g.init_i64("skip.axes", vec![3]);
        let cols = g.op("Slice", "skip.columns", &[&x, &starts, &ends, &axes], "skip.columns.out", vec![]);
        Some(g.op("Flatten", "skip.flatten", &[&cols], "skip.flatten.out", vec![int("axis", 1)]))
    } else {
        None
    };
    if let Some(r) = &net.config.range_rate {
        let rate = range_rate(&mut g, &rate_map, &state_in, r);
        x = g.op("Concat", "rate.concat", &[&x, &rate], "rate.concat.out", vec![int("axis", 1)]);
    }
    for (i, stack) in net.stacks.iter().enumerate() {
        let p = format!("stack{i}");
        x = g.conv(&x, &format!("{p}.conv"), &stack.conv)?;
        let (x_in, attrs) = match net.config.pool {
            Pool::Both => (
                g.wrap(&x, &format!("{p}.pool.wrap")),
                vec![ints("kernel_shape", &[3, 3]), ints("pads", &g.pads()), ints("strides", &[2, 2])],
            ),
            // One sector high: no wrap, time padded only.
            Pool::Time => {
                (x.clone(), vec![ints("kernel_shape", &[1, 3]), ints("pads", &[0, 1, 0, 1]), ints("strides", &[1, 2])])
            }
        };
        x = g.op("MaxPool", &format!("{p}.pool"), &[&x_in], &format!("{p}.pool.out"), attrs);
        for (j, b) in stack.blocks.iter().enumerate() {
            let q = format!("{p}.block{j}");
            let r = g.relu(&x, &format!("{q}.relu1"));
            let r = g.conv(&r, &format!("{q}.conv1"), &b.conv1)?;
            let r = g.relu(&r, &format!("{q}.relu2"));
            let r = g.conv(&r, &format!("{q}.conv2"), &b.conv2)?;
            x = g.op("Add", &format!("{q}.add"), &[&x, &r], &format!("{q}.add.out"), vec![]);
        }
    }
    let x = g.relu(&x, "encoder.relu");
    let x = g.op("Flatten", "encoder.flatten", &[&x], "encoder.flatten.out", vec![int("axis", 1)]);
    let x = g.gemm(&x, "dense", &net.dense, None)?;
    let features = g.relu(&x, "dense.relu");
    let s_scale = g.init("state_scale", &[state_scale(net.a_max).len()], state_scale(net.a_max).to_vec());
    let c_scale = g.init("command_scale", &[command_scale().len()], command_scale().to_vec());
    let s = g.op("Mul", "state.scale", &[&state_in, &s_scale], "state.scaled", vec![]);
    let c = g.op("Mul", "command.scale", &[&command_in, &c_scale], "command.scaled", vec![]);
    let mut parts = vec![features.as_str(), s.as_str(), c.as_str()];
    if let Some(k) = &skip {
        parts.push(k.as_str());
    }
    let mut z = g.op("Concat", "concat", &parts, "concat.out", vec![int("axis", 1)]);
    for (i, layer) in net.mlp.iter().enumerate() {
        let h = g.gemm(&z, &format!("mlp{i}"), layer, None)?;
        z = g.relu(&h, &format!("mlp{i}.relu"));
    }
    let mut pre = g.gemm(&z, "actor", &net.actor, None)?;
    match net.config.head {
        Head::Gaussian => {
            if let Some(f) = &frame {
                pre = g.turn(&pre, &f.back, 2, "goal.mean");
            }
            g.op("Tanh", "actor.tanh", &[&pre], OUTPUT_MEAN, vec![]);
            g.gemm(&z, "critic", &net.critic, Some(OUTPUT_VALUE))?;
        }
        Head::Q => {
            let best = g.op("ArgMax", "q.best", &[&pre], "q.best.out", vec![int("axis", 1), int("keepdims", 0)]);
            let table = g.init("q.actions", &[DQN_ACTIONS.len(), 2], dqn_action_table());
            let mut a = g.op("Gather", "q.action", &[&table, &best], "q.action.out", vec![int("axis", 0)]);
            if let Some(f) = &frame {
                a = g.turn(&a, &f.back, 2, "goal.mean");
            }
            g.op("Identity", "q.accel", &[&a], OUTPUT_MEAN, vec![]);
            g.op("ReduceMax", "q.value", &[&pre], OUTPUT_VALUE, vec![ints("axes", &[1]), int("keepdims", 1)]);
        }
    }
    let ls = g.param("log_std_param", &net.log_std)?;
    g.op("Identity", "log_std", &[&ls], OUTPUT_LOG_STD, vec![]);

    let mut graph = GraphProto::new();
    graph.name = format!("dynav-policy-{}", net.config.label());
    graph.node = g.nodes;
    graph.initializer = g.inits;
    graph.input = vec![
        value_info(INPUT_MAP, &[None, Some(1), Some(36), Some(36)]),
        value_info(INPUT_STATE, &[None, Some(4)]),
        value_info(INPUT_COMMAND, &[None, Some(2)]),
    ];
    graph.output = vec![
        value_info(OUTPUT_MEAN, &[None, Some(2)]),
        value_info(OUTPUT_LOG_STD, &[Some(2)]),
        value_info(OUTPUT_VALUE, &[None, Some(1)]),
    ];

    let mut model = ModelProto::new();
    model.ir_version = IR_VERSION;
    let mut opset = OperatorSetIdProto::new();
    opset.domain = String::new();
    opset.version = OPSET;
    model.opset_import = vec![opset];
    model.producer_name = "dynav-learner".to_string();
    model.producer_version = env!("CARGO_PKG_VERSION").to_string();
    model.model_version = i64::try_from(meta.version).unwrap_or(i64::MAX);
    model.doc_string = format!(
        "dynav policy network, preset {}: channels {:?}, {} blocks, dense {}, mlp {:?}",
        net.config.label(),
        net.config.channels,
        net.config.blocks,
        net.config.dense,
        net.config.mlp
    );
    model.graph = MessageField::some(graph);
    let obs_spec = dynav_proto::obs::obs_spec(&meta.encoder, meta.column_s);
    let props = [
        (keys::NAME, meta.name.clone()),
        (keys::VERSION, meta.version.to_string()),
        (keys::PRESET, net.config.label().to_string()),
        (keys::A_MAX, net.a_max.to_string()),
        (keys::OBS_SPEC_HASH, dynav_proto::obs::obs_spec_hash(&meta.encoder, meta.column_s)),
        (keys::OBS_SPEC, obs_spec),
    ];
    model.metadata_props = props
        .into_iter()
        .map(|(k, v)| {
            let mut e = StringStringEntryProto::new();
            e.key = k.to_string();
            e.value = v;
            e
        })
        .collect();
    Ok(model)
}

/// The ONNX bytes of `net` with `meta`.
pub fn export_onnx(net: &PolicyNet, meta: &ExportMeta) -> Result<Vec<u8>, ExportError> {
    let model = to_model_proto(net, meta)?;
    model.write_to_bytes().map_err(|e| ExportError::Serialise(e.to_string()))
}

/// Writes the ONNX file of `net` to `path` (through a temporary file and a rename, so a policy
/// server watching `path` never sees half a model).
pub fn write_onnx(net: &PolicyNet, meta: &ExportMeta, path: &Path) -> Result<(), ExportError> {
    let bytes = export_onnx(net, meta)?;
    write_model_file(path, &bytes)?;
    tracing::info!(path = %path.display(), bytes = bytes.len(), name = %meta.name, version = meta.version, "wrote ONNX policy");
    Ok(())
}

/// Writes model bytes to `path` through a temporary file beside it and a rename, so a policy
/// server watching `path` never sees half a model.
pub fn write_model_file(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    crate::atomic::write_atomically(path, bytes)
        .map_err(|e| ExportError::Io { path: path.display().to_string(), detail: e.to_string() })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::config::{NetConfig, Preset};
    use burn::tensor::Device;

    #[test]
    fn the_proto_round_trips_and_has_the_contract_signature() {
        let net = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 1, &Device::flex()).unwrap();
        let bytes = export_onnx(&net, &ExportMeta::new("p", 3)).unwrap();
        let m = ModelProto::parse_from_bytes(&bytes).unwrap();
        assert_eq!((m.ir_version, m.opset_import[0].version), (8, 17));
        let g = m.graph.as_ref().unwrap();
        let names: Vec<&str> = g.input.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["obstacle_map", "state", "command"]);
        let names: Vec<&str> = g.output.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["accel_mean", "log_std", "value"]);
        let meta: Vec<(&str, &str)> = m.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
        assert!(meta.contains(&("dynav.preset", "tiny")));
        assert!(meta.contains(&("dynav.a_max", "6")));
        assert!(meta.contains(&("dynav.version", "3")));
        for bad in ["", "a/b", "x*", "two words"] {
            assert!(matches!(export_onnx(&net, &ExportMeta::new(bad, 1)), Err(ExportError::Name(_))), "{bad:?}");
        }
        // Same seed, same bytes.
        let again = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 1, &Device::flex()).unwrap();
        assert_eq!(export_onnx(&again, &ExportMeta::new("p", 3)).unwrap(), bytes);
        // A network on the training (autodiff) device exports the same file, and so does its
        // `valid()` copy.
        let training = PolicyNet::new(&NetConfig::preset(Preset::Tiny), 6.0, 1, &Device::flex().autodiff()).unwrap();
        assert_eq!(export_onnx(&training, &ExportMeta::new("p", 3)).unwrap(), bytes);
        use burn::module::Module as _;
        assert_eq!(export_onnx(&training.valid(), &ExportMeta::new("p", 3)).unwrap(), bytes);
        // The training-only auxiliary head is not exported: the same seed, the same file.
        let aux = NetConfig { aux_privileged: vec![16], ..NetConfig::preset(Preset::Tiny) };
        let with_aux = PolicyNet::new(&aux, 6.0, 1, &Device::flex()).unwrap();
        assert_eq!(export_onnx(&with_aux, &ExportMeta::new("p", 3)).unwrap(), bytes);
    }
}
