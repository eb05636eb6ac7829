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

// The deploy/ readers of dynav-tests (which this thin crate must not depend on), shared by path.
#[cfg(test)]
#[path = "../../../../tests/src/deploy.rs"]
#[allow(dead_code)]
mod deploy;

#[cfg(test)]
mod tests {
    use super::*;

    fn root() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    /// Every `dynav-bridge` command line of deploy/ (the systemd unit for the drone, and any
    /// manifest that runs it), as the binary receives it.
    fn deployed() -> Vec<deploy::CommandLine> {
        let lines = deploy::command_lines(&root()).unwrap_or_else(|e| panic!("{e}"));
        lines.into_iter().filter(|l| l.program() == "dynav-bridge").collect()
    }

    #[test]
    fn every_deployed_command_line_is_accepted() {
        let lines = deployed();
        assert!(
            lines.iter().any(|l| l.source.starts_with("deploy/systemd/dynav-bridge.service")),
            "no dynav-bridge command line from deploy/systemd/dynav-bridge.service: {lines:?}"
        );
        for line in &lines {
            let cli = Cli::try_parse_from(&line.argv)
                .unwrap_or_else(|e| panic!("{}: dynav-bridge refuses {:?}:\n{e}", line.source, line.argv));
            // What the bridge checks once it runs: its bus settings.
            if let Err(e) = cli.bridge.zenoh.to_bus().validate() {
                panic!("{}: bus: {e}", line.source);
            }
        }
    }

    #[test]
    fn a_deployed_command_line_with_a_made_up_flag_is_refused() {
        let lines = deployed();
        let mut argv = lines.first().expect("a dynav-bridge command line").argv.clone();
        argv.push("--made-up-flag".into());
        let e = Cli::try_parse_from(&argv).expect_err("a made-up flag");
        assert_eq!(e.kind(), clap::error::ErrorKind::UnknownArgument, "{e}");
        // A value clap does not know (the bridge is a peer or a client, never a router).
        let mut argv = lines[0].argv.clone();
        let mode = argv.iter().position(|a| a == "--mode").expect("--mode") + 1;
        argv[mode] = "router".into();
        let e = Cli::try_parse_from(&argv).expect_err("--mode router");
        assert_eq!(e.kind(), clap::error::ErrorKind::InvalidValue, "{e}");
    }
}
