//! Forward-pass time of each preset on burn's flex CPU backend, at a batch size (default 256):
//! inference (plain device) and forward + backward (autodiff device).
//!
//!     RAYON_NUM_THREADS=1 cargo run --release -p dynav-learner --example forward_bench [BATCH] [SECONDS]

use burn::tensor::{Device, Tensor, TensorData};
use dynav_learner::{NetConfig, PolicyNet, Preset};
use std::time::{Duration, Instant};

fn batch(n: usize, dev: &Device) -> (Tensor<4>, Tensor<2>, Tensor<2>) {
    let map: Vec<f32> = (0..n * 1296).map(|i| ((i * 7919) % 1000) as f32 / 1000.0).collect();
    let state: Vec<f32> = (0..n * 4).map(|i| ((i * 31) % 13) as f32 - 6.0).collect();
    let cmd: Vec<f32> = (0..n * 2).map(|i| ((i * 17) % 29) as f32 - 14.0).collect();
    (
        Tensor::from_data(TensorData::new(map, [n, 1, 36, 36]), dev),
        Tensor::from_data(TensorData::new(state, [n, 4]), dev),
        Tensor::from_data(TensorData::new(cmd, [n, 2]), dev),
    )
}

/// Mean seconds per call of `f` over at least `budget` (after one warm-up call).
fn time(budget: Duration, mut f: impl FnMut()) -> f64 {
    f();
    let (t0, mut k) = (Instant::now(), 0u32);
    while k < 3 || t0.elapsed() < budget {
        f();
        k += 1;
    }
    t0.elapsed().as_secs_f64() / k as f64
}

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(256);
    let secs: f64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(3.0);
    let budget = Duration::from_secs_f64(secs);
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    println!("burn flex, batch {n}, RAYON_NUM_THREADS={threads}");
    println!(
        "{:<6} {:>9} {:>14} {:>12} {:>18} {:>12}",
        "preset", "params", "fwd us/sample", "fwd samp/s", "fwd+bwd us/sample", "f+b samp/s"
    );
    for preset in Preset::ALL {
        let cfg = NetConfig::preset(preset);
        let dev = Device::flex();
        let net = PolicyNet::new(&cfg, 6.0, 0, &dev).expect("net");
        let (m, s, c) = batch(n, &dev);
        let fwd = time(budget, || {
            let out = net.forward(m.clone(), s.clone(), c.clone());
            let _ = out.value.into_data();
            let _ = out.accel_mean.into_data();
        });
        let ad = Device::flex().autodiff();
        let tnet = PolicyNet::new(&cfg, 6.0, 0, &ad).expect("net");
        let (m, s, c) = batch(n, &ad);
        let fb = time(budget, || {
            let out = tnet.forward(m.clone(), s.clone(), c.clone());
            let loss = out.value.powf_scalar(2.0).mean() + out.accel_mean.sum() + out.log_std.sum();
            let grads = loss.backward();
            let g = tnet.stacks[0].conv.weight.val().grad(&grads);
            let _ = g.map(|g| g.into_data());
        });
        println!(
            "{:<6} {:>9} {:>14.1} {:>12.0} {:>18.1} {:>12.0}",
            preset.name(),
            net.parameter_count(),
            fwd * 1e6 / n as f64,
            n as f64 / fwd,
            fb * 1e6 / n as f64,
            n as f64 / fb
        );
    }
}
