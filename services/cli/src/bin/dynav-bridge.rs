//! `dynav-bridge`: the drone bridge as its own small binary, for the drone's computer. It takes
//! the flags of `dynav bridge` and runs the same code, without the simulator, the learner, burn,
//! rapier or ONNX Runtime linked in. SIGINT or SIGTERM (systemd's stop) ends it cleanly.

use anyhow::Result;
use clap::Parser;
use dynav_cli::bridge_cmd::{run_bridge, BridgeArgs};

#[derive(Parser, Debug)]
#[command(
    name = "dynav-bridge",
    version,
    about = "The drone bridge: ROS 2 lidar and odometry in, policy queries, PX4 setpoints out (MAVLink)"
)]
struct Cli {
    #[command(flatten)]
    bridge: BridgeArgs,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    dynav_cli::init_tracing();
    run_bridge(cli.bridge, dynav_cli::runtime()?)
}
