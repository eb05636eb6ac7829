//! Wire compatibility of every dynav message with a third-party CDR implementation: the Python
//! `rosbags` package and its ROS 2 Humble typestore (dynav_msgs registered from proto/msg).
//!
//! Both directions, both byte orders, for every message type:
//! * Rust encodes -> rosbags decodes, checks every field against the JSON the Rust side wrote,
//!   re-encodes and must give the same bytes;
//! * rosbags builds each message from that JSON alone and encodes it -> Rust decodes, compares
//!   with the original message, re-encodes and must give the same bytes.
//!
//! rosbags also checks every .msg file against Humble's definitions and every schema text's
//! structure (tests/python/rosbags_roundtrip.py).

use dynav_proto::cdr::{self, Endianness};
use dynav_proto::msg::builtin_interfaces::{Duration, Time};
use dynav_proto::msg::dynav_msgs::{
    ActExchange, ActReply, ActRequest, AgentStatus, FlightState, PolicyInfo, PolicyStatus, PolicyUpdate, RolloutChunk,
    TrainStats, OBS_MAP_LEN,
};
use dynav_proto::msg::geometry_msgs::{
    Accel, AccelStamped, Point, PointStamped, Pose, PoseWithCovariance, Quaternion, Transform, TransformStamped, Twist,
    TwistWithCovariance, Vector3, Vector3Stamped,
};
use dynav_proto::msg::nav_msgs::Odometry;
use dynav_proto::msg::sensor_msgs::{CompressedImage, Image, PointCloud2, PointField};
use dynav_proto::msg::std_msgs::{ColorRGBA, Header};
use dynav_proto::msg::tf2_msgs::TFMessage;
use dynav_proto::msg::visualization_msgs::{Marker, MarkerArray, MeshFile, UVCoordinate};
use dynav_proto::msg::{self, RosMessage};
use dynav_tests::{python, workspace_root, TempDir};
use serde_json::{json, Value};
use std::fmt::Debug;
use std::fs;
use std::process::Command;

type Check = Box<dyn Fn(&[u8], Endianness) -> Result<(), String>>;

struct Case {
    name: String,
    type_name: &'static str,
    value: Value,
    le: Vec<u8>,
    be: Vec<u8>,
    check: Check,
}

fn case<T: RosMessage + PartialEq + Debug + 'static>(name: &str, msg: T) -> Case {
    let value = serde_json::to_value(&msg).expect("messages serialise to JSON");
    let le = cdr::encode(&msg).expect("encode LE");
    let be = cdr::encode_with(&msg, Endianness::Big).expect("encode BE");
    let expected_json = value.clone();
    let check: Check = Box::new(move |bytes, endianness| {
        let decoded: T = cdr::decode(bytes).map_err(|e| format!("dynav cannot decode: {e}"))?;
        if decoded != msg {
            let got = serde_json::to_value(&decoded).map_err(|e| e.to_string())?;
            return Err(format!(
                "decoded message differs: {}",
                first_diff(&got, &expected_json, "").unwrap_or_else(|| format!("{decoded:?} != {msg:?}"))
            ));
        }
        let again = cdr::encode_with(&decoded, endianness).map_err(|e| e.to_string())?;
        if again != bytes {
            return Err(format!(
                "dynav re-encodes {} bytes, rosbags wrote {}: {}",
                again.len(),
                bytes.len(),
                first_byte_diff(&again, bytes)
            ));
        }
        Ok(())
    });
    Case { name: name.to_owned(), type_name: T::TYPE_NAME, value, le, be, check }
}

fn first_diff(got: &Value, exp: &Value, path: &str) -> Option<String> {
    match (got, exp) {
        (Value::Object(g), Value::Object(e)) => e.iter().find_map(|(k, ev)| match g.get(k) {
            Some(gv) => first_diff(gv, ev, &format!("{path}.{k}")),
            None => Some(format!("{path}.{k} missing")),
        }),
        (Value::Array(g), Value::Array(e)) if g.len() == e.len() => {
            g.iter().zip(e).enumerate().find_map(|(i, (gv, ev))| first_diff(gv, ev, &format!("{path}[{i}]")))
        }
        _ if got == exp => None,
        _ => Some(format!("{path}: got {got}, expected {exp}")),
    }
}

fn first_byte_diff(a: &[u8], b: &[u8]) -> String {
    match a.iter().zip(b).position(|(x, y)| x != y) {
        Some(i) => format!("first difference at byte {i}: {:#04x} vs {:#04x}", a[i], b[i]),
        None => format!("lengths {} vs {}", a.len(), b.len()),
    }
}

fn header(stamp_ns: u64, frame: &str) -> Header {
    Header::new(stamp_ns, frame)
}

fn covariance(scale: f64) -> [f64; 36] {
    std::array::from_fn(|i| if i % 7 == 0 { scale * (1.0 + i as f64) } else { -scale * 0.01 * i as f64 })
}

/// A Livox driver `xfer_format` 0 cloud: x, y, z, intensity f32, tag u8, line u8, timestamp f64
/// (point_step 26: the f64 is unaligned).
fn livox_cloud(n: usize, big_endian: bool) -> PointCloud2 {
    let f32b = |v: f32| if big_endian { v.to_be_bytes() } else { v.to_le_bytes() };
    let mut data = Vec::new();
    for i in 0..n {
        let t = i as f32;
        for v in [0.5 + t, -1.25 * t, 0.1 * t - 0.3, 7.0 + t] {
            data.extend_from_slice(&f32b(v));
        }
        data.push(0x10 | (i as u8 & 3));
        data.push((i % 4) as u8);
        let ts = 1.7e9 + i as f64 * 4.17e-6;
        data.extend_from_slice(&if big_endian { ts.to_be_bytes() } else { ts.to_le_bytes() });
    }
    PointCloud2 {
        header: header(1_700_000_000_000_000_123, "livox_frame"),
        height: 1,
        width: n as u32,
        fields: PointCloud2::livox_fields(),
        is_bigendian: big_endian,
        point_step: PointCloud2::LIVOX_POINT_STEP,
        row_step: PointCloud2::LIVOX_POINT_STEP * n as u32,
        data,
        is_dense: true,
    }
}

fn cases() -> Vec<Case> {
    // A marker with every field set, the unused texture and mesh parts included.
    let scene_marker = Marker {
        header: header(11, "world"),
        ns: "static".into(),
        id: -7,
        kind: Marker::CUBE,
        action: Marker::ADD,
        pose: Pose { position: Point::new(1.0, -2.0, 0.75), orientation: Quaternion::new(0.0, 0.0, 0.6, 0.8) },
        scale: Vector3::new(0.5, 1.5, 1.5),
        color: ColorRGBA::new(0.5, 0.5, 0.5, 0.9),
        lifetime: Duration { sec: 2, nanosec: 500 },
        frame_locked: true,
        points: vec![Point::new(0.0, 1.0, 2.0)],
        colors: vec![ColorRGBA::new(1.0, 0.0, 0.0, 1.0)],
        texture_resource: "package://t.png".into(),
        texture: CompressedImage { header: header(12, "t"), format: "png".into(), data: vec![7, 8] },
        uv_coordinates: vec![UVCoordinate { u: 0.5, v: 0.25 }],
        text: "box 0".into(),
        mesh_resource: "package://m.dae".into(),
        mesh_file: MeshFile { filename: "m.dae".into(), data: vec![9] },
        mesh_use_embedded_materials: true,
    };
    let quat = Quaternion::new(
        0.047_942_553_860_420_3,
        -0.100_498_149_156_436_9,
        0.989_091_403_640_128_2,
        0.098_752_896_924_545_8,
    );
    let pose = Pose { position: Point::new(12.5, -3.75, 1.2), orientation: quat };
    let twist = Twist { linear: Vector3::new(2.5, -0.0, 0.125), angular: Vector3::new(-0.01, 0.02, -1.5) };
    let mut odom = Odometry::new(header(1_234_567_890_123, "world_enu"), "base_link", pose, twist);
    odom.pose.covariance = covariance(0.01);
    odom.twist.covariance = covariance(-0.5);

    let map_values: Vec<f32> = (0..OBS_MAP_LEN).map(|i| ((i * 37) % 101) as f32 / 100.0).collect();
    let mut act = ActRequest::new(
        header(99_000_000_001, "h"),
        "paper-preset",
        ActRequest::MODE_STOCHASTIC,
        0xDEAD_BEEF_CAFE_BABE,
    );
    act.push(7, &map_values, [1.5, -0.25, 0.0, 3.0], [-4.5, 12.0]).expect("push");
    let map2: Vec<f32> = map_values.iter().map(|v| 1.0 - v).collect();
    act.push(4_000_000_000, &map2, [-2.0, 0.5, 1e-7, -3.25], [0.0, -0.0]).expect("push");
    act.validate().expect("valid request");

    let image_values: Vec<f32> = (0..OBS_MAP_LEN).map(|i| (i as f32 * 0.37).sin().abs()).collect();
    let image = Image::from_mono_f32(header(5_000_000_000, "base_link"), 36, 36, &image_values).expect("image");

    let mut xyz =
        PointCloud2::from_xyz(header(77, "body"), &[[1.0, -2.0, 0.5], [-3.25, 4.5, -0.125], [1e-3, -1e3, 9.75]]);
    xyz.header.frame_id = "base_link".into();

    let sheared = PointCloud2 {
        height: 2,
        width: 1,
        row_step: 16,
        data: {
            let mut d = xyz.data[..12].to_vec();
            d.extend_from_slice(&[0xAB; 4]);
            d.extend_from_slice(&xyz.data[12..24]);
            d.extend_from_slice(&[0xCD; 4]);
            d
        },
        ..xyz.clone()
    };

    vec![
        case("time", Time { sec: 1_700_000_123, nanosec: 456_789_012 }),
        case("duration_negative", Duration::from_nanos(-2_750_000_000)),
        case("header", header(1_700_000_000_999_999_999, "livox_frame")),
        case("header_empty_frame", header(0, "")),
        case("point", Point::new(1.5, -2.25, 1e-9)),
        case("vector3", Vector3::new(-0.0, f64::MAX, -f64::MIN_POSITIVE)),
        case("quaternion", quat),
        case("pose", pose),
        case("pose_with_covariance", PoseWithCovariance { pose, covariance: covariance(0.25) }),
        case("twist", twist),
        case("twist_with_covariance", TwistWithCovariance { twist, covariance: covariance(-3.0) }),
        case("accel", Accel { linear: Vector3::new(0.5, -9.81, 0.0), angular: Vector3::new(0.0, 0.1, -0.2) }),
        case("accel_stamped", AccelStamped::linear(header(42, "world"), Vector3::new(-1.75, 2.5, 0.0))),
        case("point_stamped", PointStamped { header: header(43, "world_enu"), point: Point::new(8.0, -6.5, 1.5) }),
        case("vector3_stamped", Vector3Stamped { header: header(44, "b"), vector: Vector3::new(0.1, 0.2, -0.3) }),
        case("point_field", PointField::new("intensity", 12, PointField::FLOAT32, 1)),
        case("point_cloud2_xyz", xyz),
        case(
            "point_cloud2_xyzi",
            PointCloud2::from_xyzi(header(78, "lidar"), &[[1.0, 2.0, 3.0, 0.5], [-1.0, -2.0, -3.0, 255.0]]),
        ),
        case("point_cloud2_livox", livox_cloud(5, false)),
        case("point_cloud2_livox_big_endian", livox_cloud(3, true)),
        case("point_cloud2_organised", sheared),
        case("point_cloud2_empty", PointCloud2::from_xyz(header(1, "x"), &[])),
        case("image_obstacle_map", image),
        case("odometry", odom),
        case(
            "agent_status",
            AgentStatus {
                header: header(1_500_000_000, "world"),
                agent_id: 17,
                episode: 1234,
                event: AgentStatus::EVENT_COLLISION,
                mode: AgentStatus::MODE_FAILSAFE_HOVER,
                scenario: "benchmark-3".into(),
                seed: u64::MAX - 12345,
                steps: 812,
                episode_time: 16.24,
                path_length: 21.5,
                average_speed: 1.3238916,
                path_ratio: 1.07,
                goal_distance: 0.0,
                min_clearance: -0.05,
                episode_return: -153.75,
                detail: "hit dynamic obstacle 4".into(),
            },
        ),
        case("act_request", act.clone()),
        case(
            "act_exchange",
            ActExchange {
                request: act,
                reply: ActReply {
                    header: header(5, "w"),
                    policy: "p".into(),
                    policy_version: 3,
                    batch: 1,
                    agent_ids: vec![9],
                    accel: vec![0.5, -0.25],
                    log_prob: vec![-0.7],
                    value: vec![3.5],
                    queue_ns: 1,
                    inference_ns: 2,
                    ..Default::default()
                },
            },
        ),
        case(
            "policy_update",
            PolicyUpdate {
                header: header(77, "learner"),
                policy: "dynav-default".into(),
                version: 42,
                sha256: "ab".repeat(32),
                onnx: vec![8, 7, 18, 3, 0, 255, 1],
            },
        ),
        case(
            "policy_info",
            PolicyInfo {
                header: header(78, ""),
                policy: "paper".into(),
                version: 7,
                preset: "paper".into(),
                a_max: 6.0,
                obs_spec: "dynav-obs/v1 ...".into(),
                obs_spec_hash: "0123456789abcdef".into(),
                onnx_sha256: "cd".repeat(32),
                input_names: vec!["obstacle_map".into(), "state".into(), "command".into()],
                output_names: vec!["accel_mean".into(), "log_std".into(), "value".into()],
                max_batch: 1024,
                served_requests: 5,
                served_observations: 333,
            },
        ),
        case(
            "policy_status",
            PolicyStatus {
                header: header(79, ""),
                policy: "paper".into(),
                event: PolicyStatus::EVENT_REFUSED,
                version: 8,
                detail: "obs-spec hash mismatch".into(),
            },
        ),
        case(
            "act_reply_ok",
            ActReply {
                header: header(99_000_000_001, "h"),
                status: ActReply::STATUS_OK,
                error: String::new(),
                policy: "paper-preset".into(),
                policy_version: 1 << 40,
                batch: 2,
                agent_ids: vec![7, 4_000_000_000],
                accel: vec![1.25, -0.5, -3.0, 2.75],
                log_prob: vec![-1.5, -0.25],
                value: vec![10.5, -2.0],
                queue_ns: 12_345,
                inference_ns: 678_901,
            },
        ),
        case(
            "rollout_chunk",
            RolloutChunk {
                header: header(1_700_000_000_123, "worker-3"),
                worker: "worker-3".into(),
                seq: 17,
                policy: "dynav-default".into(),
                n_envs: 2,
                steps: 1,
                obstacle_map: (0..2 * OBS_MAP_LEN).map(|i| (i % 97) as f32 / 97.0).collect(),
                state: vec![1.5, -0.5, 0.25, 0.0, -3.0, 2.0, -1.0, 1.0],
                command: vec![4.0, -2.5, 0.125, 9.0],
                action: vec![0.5, -0.75, 0.999, -0.001],
                log_prob: vec![-1.25, 0.5],
                value: vec![3.0, -7.5],
                reward: vec![0.04, -10.0],
                terminated: vec![0, 1],
                truncated: vec![0, 0],
                policy_version: vec![u64::MAX - 3],
                bootstrap_value: vec![2.5, 0.0],
                episode_outcome: vec![RolloutChunk::OUTCOME_COLLISION],
                episode_return: vec![-12.5],
                episode_steps: vec![311],
                episode_speed: vec![2.75],
                privileged_len: 3,
                privileged: vec![0.5, -1.0, 10.0, 2.0, 0.0, 1.0],
                bootstrap_obstacle_map: (0..2 * OBS_MAP_LEN).map(|i| (i % 89) as f32 / 89.0).collect(),
                bootstrap_state: vec![0.5, 0.5, -0.25, 1.0, 2.0, -2.0, 0.0, 0.75],
                bootstrap_command: vec![3.0, 1.0, -6.5, 0.5],
                bootstrap_privileged: vec![1.0, 2.0, 3.0, -4.0, 5.0, 0.0],
                reward_parts: vec![0.05, -0.01, 0.0, -0.004, 0.75, -0.02, -0.125, 0.0, -10.0],
            },
        ),
        case(
            "train_stats",
            TrainStats {
                header: header(1_700_000_001_000, "learner"),
                run: "s1-tiny".into(),
                policy: "dynav-default".into(),
                policy_version: 12,
                env_steps: 122_880,
                total_env_steps: 5_000_000,
                updates: 12,
                wall_time: 345.5,
                env_steps_per_s: 1234.5,
                learner_samples_per_s: 5012.25,
                episodes: 40,
                mean_return: -3.25,
                success_rate: 0.45,
                collision_rate: 0.5,
                timeout_rate: 0.05,
                mean_speed: 2.5,
                policy_loss: -0.0125,
                value_loss: 0.75,
                entropy: 2.5,
                approx_kl: 0.01,
                clip_fraction: 0.125,
                learning_rate: 3e-4,
                grad_norm: 0.4,
                chunks_used: 80,
                chunks_dropped: 2,
                workers: 2,
            },
        ),
        case("color_rgba", ColorRGBA::new(0.25, 0.5, 0.75, 1.0)),
        case("transform", Transform { translation: Vector3::new(1.0, -2.0, 1.5), rotation: quat }),
        case(
            "transform_stamped",
            TransformStamped::from_pose(
                header(21, "world"),
                "agent0/body",
                &Pose { position: Point::new(3.0, 4.0, 1.5), orientation: quat },
            ),
        ),
        case(
            "tf_message",
            TFMessage {
                transforms: vec![
                    TransformStamped::from_pose(header(21, "world"), "agent0/body", &Pose::default()),
                    TransformStamped::from_pose(
                        header(22, "world"),
                        "agent1/body",
                        &Pose { position: Point::new(-1.0, 0.5, 1.5), orientation: quat },
                    ),
                ],
            },
        ),
        case(
            "compressed_image",
            CompressedImage { header: header(9, "cam"), format: "png".into(), data: vec![0x89, 0x50, 0x4e, 0x47] },
        ),
        case("uv_coordinate", UVCoordinate { u: 0.125, v: -2.5 }),
        case("mesh_file", MeshFile { filename: "drone.stl".into(), data: vec![1, 2, 3, 255] }),
        case("marker", scene_marker.clone()),
        case(
            "marker_array",
            MarkerArray {
                markers: vec![
                    Marker::delete_all(&header(11, "world")),
                    scene_marker,
                    Marker {
                        points: vec![Point::new(0.0, 0.0, 1.5), Point::new(1.0, -0.5, 1.5)],
                        ..Marker::shape(
                            &header(11, "world"),
                            "drone_velocity",
                            0,
                            Marker::ARROW,
                            Point::default(),
                            Vector3::new(0.04, 0.1, 0.1),
                            ColorRGBA::new(1.0, 1.0, 1.0, 0.8),
                        )
                    },
                ],
            },
        ),
        case(
            "flight_state",
            FlightState {
                header: header(1_700_000_002_000, "world"),
                agent_id: 3,
                speed: 3.75,
                accel_cmd: 5.5,
                nearest_return: 2.25,
                clearance: 1.125,
                goal_distance: 12.5,
            },
        ),
        case(
            "act_reply_error",
            ActReply::error(
                header(3, "h"),
                ActReply::STATUS_UNKNOWN_POLICY,
                "nope",
                "no policy named 'nope' is served here",
            ),
        ),
    ]
}

#[test]
fn every_message_matches_rosbags_both_ways() {
    let cases = cases();

    // Every embedded definition is exercised.
    for (type_name, _) in msg::definitions() {
        assert!(cases.iter().any(|c| c.type_name == *type_name), "no interop case for {type_name}");
    }

    let tmp = TempDir::new("dynav-cdr-rosbags");
    let dir = tmp.path();
    let schemas: serde_json::Map<String, Value> = msg::definitions()
        .iter()
        .map(|(name, _)| {
            let text = msg::schema_text(name).expect("schema");
            ((*name).to_owned(), Value::String(text))
        })
        .collect();
    let manifest = json!({
        "msg_dir": workspace_root().join("proto/msg"),
        "schemas": schemas,
        "cases": cases.iter().map(|c| json!({"name": c.name, "type": c.type_name, "value": c.value})).collect::<Vec<_>>(),
    });
    fs::write(dir.join("manifest.json"), serde_json::to_vec_pretty(&manifest).expect("json")).expect("write manifest");
    for c in &cases {
        fs::write(dir.join(format!("{}.rust_le.cdr", c.name)), &c.le).expect("write");
        fs::write(dir.join(format!("{}.rust_be.cdr", c.name)), &c.be).expect("write");
    }

    let script = workspace_root().join("tests/python/rosbags_roundtrip.py");
    let out = Command::new(python()).arg(&script).arg(dir).output().expect("run rosbags_roundtrip.py");
    let py_stdout = String::from_utf8_lossy(&out.stdout);
    let py_stderr = String::from_utf8_lossy(&out.stderr);

    let mut failures: Vec<String> = Vec::new();
    if !out.status.success() {
        failures.push(format!("rosbags side failed ({}):\n{py_stdout}{py_stderr}", out.status));
    }
    for c in &cases {
        for (endianness, tag) in [(Endianness::Little, "le"), (Endianness::Big, "be")] {
            let path = dir.join(format!("{}.py_{tag}.cdr", c.name));
            let bytes = match fs::read(&path) {
                Ok(b) => b,
                Err(e) => {
                    failures.push(format!("{} [{tag}]: rosbags wrote no bytes ({e})", c.name));
                    continue;
                }
            };
            let ours = if tag == "le" { &c.le } else { &c.be };
            if &bytes != ours {
                failures.push(format!(
                    "{} [{}, {tag}]: rosbags encodes {} bytes, dynav {}: {}",
                    c.name,
                    c.type_name,
                    bytes.len(),
                    ours.len(),
                    first_byte_diff(&bytes, ours)
                ));
            }
            if let Err(e) = (c.check)(&bytes, endianness) {
                failures.push(format!("{} [{}, {tag}]: {e}", c.name, c.type_name));
            }
        }
    }
    assert!(failures.is_empty(), "{} interop failures:\n{}", failures.len(), failures.join("\n"));
    println!("{}", py_stdout.trim());
}
