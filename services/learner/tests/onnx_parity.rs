//! The exported ONNX model against the burn forward pass: ONNX Runtime (through the policy
//! server's own `PolicyModel`, which checks the contract on load) and burn agree within 1e-5
//! on random raw-SI inputs, for every preset and every map input / sector padding / frame / pool, at
//! batch 1 and 7.

use dynav_learner::config::{Frame, MapInput, Pool, SectorPadding};
use dynav_learner::{export_onnx, ExportMeta, NetConfig, PolicyNet, Preset};
use dynav_policy::model::{ModelOptions, PolicyModel};
use dynav_policy::spec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn inputs(n: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    let maps = (0..n * 1296).map(|_| r.random_range(0.0..1.0f32)).collect();
    let states = (0..n * 4).map(|_| r.random_range(-8.0..8.0f32)).collect();
    let cmds = (0..n * 2).map(|_| r.random_range(-20.0..20.0f32)).collect();
    (maps, states, cmds)
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn onnx_runtime_and_burn_agree_for_every_preset() {
    let dev = dynav_learner::cpu_device();
    let mut worst = 0.0f32;
    let variants = [
        (MapInput::Distance, SectorPadding::Zeros, 0, Frame::World, Pool::Both),
        (MapInput::Proximity, SectorPadding::Zeros, 2, Frame::World, Pool::Both),
        (MapInput::Distance, SectorPadding::Circular, 1, Frame::World, Pool::Both),
        (MapInput::Proximity, SectorPadding::Circular, 0, Frame::World, Pool::Both),
        (MapInput::Distance, SectorPadding::Zeros, 0, Frame::Goal, Pool::Both),
        (MapInput::Proximity, SectorPadding::Circular, 2, Frame::Goal, Pool::Both),
        (MapInput::Proximity, SectorPadding::Zeros, 0, Frame::Goal, Pool::Time),
        (MapInput::Distance, SectorPadding::Circular, 1, Frame::World, Pool::Time),
    ];
    let cases = Preset::ALL.into_iter().flat_map(|p| variants.map(|v| (p, v)));
    for (k, (preset, (map_input, sector_padding, map_skip, frame, pool))) in cases.enumerate() {
        let mut cfg = NetConfig::preset(preset);
        cfg.map_input = map_input;
        cfg.sector_padding = sector_padding;
        cfg.map_skip = map_skip;
        cfg.frame = frame;
        cfg.pool = pool;
        // A full-size actor head and a non-zero log-std, so the outputs are not all near 0.
        cfg.actor_gain = 1.0;
        cfg.init_log_std = -0.3;
        let net = PolicyNet::new(&cfg, 5.0, 11 + k as u64, &dev).expect("net");
        let bytes = export_onnx(&net, &ExportMeta::new(format!("parity-{preset}"), 42)).expect("export");
        let mut model =
            PolicyModel::from_bytes(&bytes, &ModelOptions::default()).expect("the export meets the contract");
        let meta = model.meta().clone();
        assert_eq!(
            (meta.name.as_str(), meta.version, meta.preset.as_str(), meta.a_max),
            (&*format!("parity-{preset}"), 42, preset.name(), 5.0)
        );
        assert_eq!(
            meta.obs_spec_hash,
            dynav_proto::obs::obs_spec_hash(&Default::default(), dynav_proto::obs::DEFAULT_COLUMN_S)
        );
        assert_eq!(model.input_names(), spec::INPUTS.map(|(n, _)| n.to_string()));
        for n in [1usize, 7] {
            let (m, s, c) = inputs(n, 100 + n as u64);
            let ort = model.run(n, &m, &s, &c).expect("ort run");
            let burn = net.forward_host(n, &m, &s, &c, &dev).expect("burn forward");
            let d = [
                max_diff(&ort.accel_mean, &burn.accel_mean),
                max_diff(&ort.value, &burn.value),
                max_diff(&ort.log_std, &burn.log_std),
            ];
            eprintln!(
                "{preset} {map_input:?} {sector_padding:?} skip {map_skip} {frame:?} n={n}: max |diff| accel_mean {:.2e} value {:.2e} log_std {:.2e}",
                d[0], d[1], d[2]
            );
            assert!(d.iter().all(|&x| x <= 1e-5), "{preset} {map_input:?} {sector_padding:?} {frame:?} n={n}: {d:?}");
            assert_eq!(burn.log_std, [-0.3, -0.3]);
            // The outputs are not degenerate: the means vary across the batch and are inside (-1, 1).
            assert!(burn.accel_mean.iter().all(|a| a.abs() < 1.0));
            if n > 1 {
                assert!(
                    burn.accel_mean.iter().any(|&a| (a - burn.accel_mean[0]).abs() > 1e-4),
                    "{:?}",
                    burn.accel_mean
                );
            }
            worst = d.into_iter().fold(worst, f32::max);
        }
    }
    eprintln!("worst max |diff| over presets and batches: {worst:.2e}");
}

/// The range-rate channel (`[net] range_rate`) in both frames and with both map inputs: maps
/// with free cells (exactly 1, masked out of the rates) and rates beyond the clamp.
#[test]
fn onnx_runtime_and_burn_agree_with_the_range_rate_channel() {
    use dynav_learner::config::RangeRate;
    let dev = dynav_learner::cpu_device();
    // (sector padding, map input, frame, pool, map_skip, lag, neighbours, surface, smooth maps:
    // rates under the clamp); circular padding with a range-rate rule puts two sector wraps of
    // different widths in one graph
    let variants = [
        (SectorPadding::Zeros, MapInput::Distance, Frame::World, Pool::Both, 0, 2, 0, 0, false),
        (SectorPadding::Zeros, MapInput::Proximity, Frame::Goal, Pool::Both, 2, 3, 1, 0, false),
        (SectorPadding::Zeros, MapInput::Distance, Frame::Goal, Pool::Time, 0, 4, 0, 0, false),
        (SectorPadding::Zeros, MapInput::Distance, Frame::Goal, Pool::Both, 0, 1, 2, 0, true),
        (SectorPadding::Zeros, MapInput::Distance, Frame::World, Pool::Both, 0, 3, 1, 0, true),
        (SectorPadding::Zeros, MapInput::Distance, Frame::Goal, Pool::Both, 0, 1, 0, 2, true),
        (SectorPadding::Zeros, MapInput::Proximity, Frame::World, Pool::Both, 0, 3, 0, 1, false),
        (SectorPadding::Zeros, MapInput::Distance, Frame::World, Pool::Time, 0, 1, 0, 4, true),
        (SectorPadding::Circular, MapInput::Distance, Frame::Goal, Pool::Both, 0, 1, 2, 0, true),
        (SectorPadding::Circular, MapInput::Distance, Frame::World, Pool::Both, 0, 1, 0, 2, true),
    ];
    for (k, (sector_padding, map_input, frame, pool, map_skip, lag, neighbours, surface, smooth)) in
        variants.into_iter().enumerate()
    {
        let cfg = NetConfig {
            sector_padding,
            map_input,
            frame,
            pool,
            map_skip,
            actor_gain: 1.0,
            range_rate: Some(RangeRate { lag, neighbours, surface, ..RangeRate::default() }),
            ..NetConfig::preset(Preset::Tiny)
        };
        let net = PolicyNet::new(&cfg, 6.0, 31 + k as u64, &dev).expect("net");
        let bytes = export_onnx(&net, &ExportMeta::new("parity-rate", 1)).expect("export");
        let mut model =
            PolicyModel::from_bytes(&bytes, &ModelOptions::default()).expect("the export meets the contract");
        let n = 9;
        let (mut m, s, c) = inputs(n, 400 + k as u64);
        let mut r = ChaCha8Rng::seed_from_u64(k as u64);
        if smooth {
            // Ranges that change little from column to column and sector to sector, with
            // noise, so the neighbour choice is close and the rates stay under the clamp.
            for (i, v) in m.iter_mut().enumerate() {
                let (b, sector, col) = (i / 1296, (i / 36) % 36, i % 36);
                let x = 0.5 + 0.3 * (sector as f32 * 0.4 + b as f32).sin() + 0.004 * col as f32;
                *v = x + r.random_range(-0.003..0.003f32);
            }
        }
        for v in &mut m {
            if r.random_bool(0.4) {
                *v = 1.0;
            }
        }
        let ort = model.run(n, &m, &s, &c).expect("ort run");
        let burn = net.forward_host(n, &m, &s, &c, &dev).expect("burn forward");
        let d = [max_diff(&ort.accel_mean, &burn.accel_mean), max_diff(&ort.value, &burn.value)];
        assert!(d.iter().all(|&x| x <= 1e-5), "{map_input:?} {frame:?} {pool:?}: {d:?}");
    }
}

#[test]
fn the_contract_check_accepts_the_export_and_the_names_match_the_spec() {
    let net = PolicyNet::new(&NetConfig::default(), 6.0, 0, &dynav_learner::cpu_device()).expect("net");
    let mut meta = ExportMeta::new("default-net", 1);
    meta.encoder.d_max = 8.0;
    let bytes = export_onnx(&net, &meta).expect("export");
    let model = PolicyModel::from_bytes(&bytes, &ModelOptions::default()).expect("contract");
    assert_eq!(model.meta().preset, dynav_learner::DEFAULT_PRESET.name());
    assert_eq!(model.meta().obs_spec, dynav_proto::obs::obs_spec(&meta.encoder, meta.column_s));
    assert_ne!(
        model.meta().obs_spec_hash,
        dynav_proto::obs::obs_spec_hash(&Default::default(), dynav_proto::obs::DEFAULT_COLUMN_S)
    );
    // A model trained at 10 Hz declares its column period: a 20 Hz bridge refuses it.
    let ten_hz = ExportMeta { column_s: 0.1, ..ExportMeta::new("ten-hz", 1) };
    let model = PolicyModel::from_bytes(&export_onnx(&net, &ten_hz).expect("export"), &ModelOptions::default())
        .expect("contract");
    assert!(model.meta().obs_spec.contains(" column_us=100000 "), "{}", model.meta().obs_spec);
    assert_ne!(
        model.meta().obs_spec_hash,
        dynav_proto::obs::obs_spec_hash(&Default::default(), dynav_proto::obs::DEFAULT_COLUMN_S)
    );
    assert_eq!(model.output_names(), spec::OUTPUTS.map(|(n, _)| n.to_string()));
    for (k, want) in [
        (dynav_learner::export::keys::NAME, spec::META_NAME),
        (dynav_learner::export::keys::VERSION, spec::META_VERSION),
        (dynav_learner::export::keys::PRESET, spec::META_PRESET),
        (dynav_learner::export::keys::A_MAX, spec::META_A_MAX),
        (dynav_learner::export::keys::OBS_SPEC, spec::META_OBS_SPEC),
        (dynav_learner::export::keys::OBS_SPEC_HASH, spec::META_OBS_SPEC_HASH),
    ] {
        assert_eq!(k, want);
    }
}

#[test]
fn a_q_head_exports_its_greedy_action_and_best_value() {
    use dynav_learner::config::Head;
    let dev = dynav_learner::cpu_device();
    for (k, frame) in [Frame::World, Frame::Goal].into_iter().enumerate() {
        let cfg = NetConfig { head: Head::Q, frame, ..NetConfig::preset(Preset::Tiny) };
        let net = PolicyNet::new(&cfg, 6.0, 21 + k as u64, &dev).expect("net");
        let bytes = export_onnx(&net, &ExportMeta::new("parity-q", 1)).expect("export");
        let mut model =
            PolicyModel::from_bytes(&bytes, &ModelOptions::default()).expect("the export meets the contract");
        let n = 16;
        let (m, s, c) = inputs(n, 300 + k as u64);
        let ort = model.run(n, &m, &s, &c).expect("ort run");
        let burn = net.forward_host(n, &m, &s, &c, &dev).expect("burn forward");
        let d = [max_diff(&ort.accel_mean, &burn.accel_mean), max_diff(&ort.value, &burn.value)];
        assert!(d.iter().all(|&x| x <= 1e-5), "{frame:?}: {d:?}");
        // Each action is hovering or a unit direction, and the batch does not pick one action only.
        let lengths: Vec<f32> = burn.accel_mean.chunks(2).map(|a| (a[0] * a[0] + a[1] * a[1]).sqrt()).collect();
        assert!(lengths.iter().all(|l| *l < 1e-6 || (l - 1.0).abs() < 1e-5), "{lengths:?}");
        assert!(burn.accel_mean.chunks(2).any(|a| a != &burn.accel_mean[..2]), "{:?}", burn.accel_mean);
        // The value is the best Q-value.
        let q = net
            .forward_q(
                burn::tensor::Tensor::<4>::from_data(burn::tensor::TensorData::new(m.clone(), [n, 1, 36, 36]), &dev),
                burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(s.clone(), [n, 4]), &dev),
                burn::tensor::Tensor::<2>::from_data(burn::tensor::TensorData::new(c.clone(), [n, 2]), &dev),
            )
            .into_data()
            .try_into_vec::<f32>()
            .expect("q");
        for (i, v) in burn.value.iter().enumerate() {
            let best = q[9 * i..9 * i + 9].iter().copied().fold(f32::MIN, f32::max);
            assert!((v - best).abs() < 1e-6);
        }
    }
}
