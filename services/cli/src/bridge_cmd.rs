//! The bridge command: `dynav bridge` in the full CLI and the thin drone binary `dynav-bridge`
//! run this one implementation. Also [`bridge_base`], the bridge config that `dynav sitl` starts
//! its bridges from. Wiring only.

use crate::signals::{stop_on_signals, Repeat};
use anyhow::{Context, Result};
use clap::Args;
use dynav_bridge::bridge;
use dynav_bridge::config::BridgeConfig;
use dynav_proto::bus;
use std::path::PathBuf;

/// Run the bridge for a real (or virtual) drone.
#[derive(Args, Debug)]
pub struct BridgeArgs {
    /// Bridge config (TOML); default: the embedded services/bridge/config/default.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Goal `x,y` in the world frame, e.g. `--goal 8,0` (else it waits for dynav/agent/{id}/goal).
    #[arg(long, value_name = "X,Y", value_parser = parse_xy, allow_hyphen_values = true)]
    pub goal: Option<[f32; 2]>,
    /// Request OFFBOARD and arming by itself once every input is fresh (overrides the config's
    /// `offboard.auto_engage`; off by default: an operator engages).
    #[arg(long)]
    pub auto_engage: bool,
    #[command(flatten)]
    pub zenoh: crate::ZenohArgs,
    #[command(flatten)]
    pub metrics: crate::MetricsArgs,
    #[command(flatten)]
    pub foxglove: crate::FoxgloveArgs,
}

/// Parses `x,y` (two finite numbers, comma-separated) into a point.
///
/// # Errors
/// A message naming what is wrong.
pub fn parse_xy(text: &str) -> Result<[f32; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y] = parts[..] else {
        return Err(format!("expected two numbers x,y (e.g. 8,0), got {text:?}"));
    };
    let num = |v: &str| match v.parse::<f32>() {
        Ok(n) if n.is_finite() => Ok(n),
        _ => Err(format!("{v:?} is not a finite number")),
    };
    Ok([num(x)?, num(y)?])
}

/// The bridge config in `path`, or the embedded default (services/bridge/config/default.toml).
///
/// # Errors
/// If the file cannot be read or is not a valid bridge config.
pub fn bridge_base(path: &Option<PathBuf>) -> Result<BridgeConfig> {
    Ok(match path {
        Some(p) => {
            BridgeConfig::from_toml(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("loading {}", p.display()))?
        }
        None => BridgeConfig::from_toml(dynav_bridge::config::DEFAULT_TOML)?,
    })
}

/// `dynav bridge` and `dynav-bridge`: runs the bridge until SIGINT or SIGTERM, shuts it down,
/// and prints its counters on one line.
///
/// # Errors
/// A bad config, or a bus or bridge that does not start.
pub fn run_bridge(args: BridgeArgs, rt: tokio::runtime::Runtime) -> Result<()> {
    let mut cfg = bridge_base(&args.config)?;
    if let Some(g) = args.goal {
        cfg.goal = Some(g);
    }
    if args.auto_engage {
        cfg.offboard.auto_engage = true;
    }
    cfg.validate()?;
    let stop = stop_on_signals("stopping", Repeat::Ignore);
    let metrics = bridge::BridgeMetrics::default();
    let _endpoint = args.metrics.serve_service(&metrics, &stop)?;
    let session = rt.block_on(bus::open(&args.zenoh.to_bus()))?;
    metrics.session().set_open(true);
    // On the bridge's own session: what it publishes, and the ROS 2 point cloud and odometry it
    // reads (keys that name no type: given here).
    let mut foxglove = args.foxglove.serve_on(&session, "dynav bridge", &stop)?;
    if let Some(f) = foxglove.as_mut() {
        use dynav_proto::msg::{nav_msgs::Odometry, sensor_msgs::PointCloud2, RosMessage};
        let ros = &cfg.ros;
        f.add_typed(&session, &ros.layout.key_expr(&ros.points_topic, PointCloud2::TYPE_NAME), PointCloud2::TYPE_NAME)?;
        f.add_typed(&session, &ros.layout.key_expr(&ros.odom_topic, Odometry::TYPE_NAME), Odometry::TYPE_NAME)?;
    }
    let s = rt.block_on(async {
        let running = |_: &bridge::Bridge| eprintln!("dynav bridge running (Ctrl-C or SIGTERM stops)");
        bridge::run(&session, cfg, metrics.clone(), &stop, running).await
    });
    drop(foxglove);
    rt.block_on(async {
        let _ = session.close().await;
        metrics.session().set_open(false);
        let s = s?;
        crate::outln!(
            "setpoints {}, policy answers {} ok / {} missed, failsafe engagements {}, scans {}",
            s.setpoints,
            s.policy_ok,
            s.policy_missed,
            s.engagements,
            s.scans
        );
        anyhow::Ok(())
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        bridge: BridgeArgs,
    }

    fn bridge_args(args: &[&str]) -> Result<BridgeArgs, clap::Error> {
        let argv: Vec<&str> = ["dynav-bridge"].iter().chain(args).copied().collect();
        Ok(Cli::try_parse_from(argv)?.bridge)
    }

    #[test]
    fn bridge_goal_is_given_as_x_comma_y() {
        assert_eq!(bridge_args(&["--goal", "8,0"]).unwrap().goal, Some([8.0, 0.0]));
        assert_eq!(bridge_args(&["--goal=-3.5,12"]).unwrap().goal, Some([-3.5, 12.0]));
        assert_eq!(bridge_args(&["--goal", "-3.5, 12"]).unwrap().goal, Some([-3.5, 12.0]));
        assert_eq!(bridge_args(&[]).unwrap().goal, None);
        for bad in ["8", "8,0,1", "a,0", "nan,0", "8;0"] {
            let e = bridge_args(&["--goal", bad]).unwrap_err().to_string();
            assert!(e.contains("--goal"), "{bad}: {e}");
        }
        assert!(!bridge_args(&[]).unwrap().auto_engage);
        assert!(bridge_args(&["--auto-engage"]).unwrap().auto_engage);
        assert_eq!(bridge_args(&[]).unwrap().metrics.metrics, None);
        assert_eq!(bridge_args(&[]).unwrap().foxglove.foxglove, None);
        assert_eq!(
            bridge_args(&["--foxglove", "127.0.0.1:8765"]).unwrap().foxglove.foxglove,
            Some("127.0.0.1:8765".parse().unwrap())
        );
        assert_eq!(
            bridge_args(&["--metrics", "0.0.0.0:9464"]).unwrap().metrics.metrics,
            Some("0.0.0.0:9464".parse().unwrap())
        );
    }

    #[test]
    fn the_embedded_default_config_loads_and_a_missing_file_is_named() {
        assert!(bridge_base(&None).unwrap().validate().is_ok());
        let missing = PathBuf::from("/nonexistent/dynav-bridge.toml");
        let e = format!("{:#}", bridge_base(&Some(missing)).unwrap_err());
        assert!(e.contains("/nonexistent/dynav-bridge.toml"), "{e}");
    }
}
