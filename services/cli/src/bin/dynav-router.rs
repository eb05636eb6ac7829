//! `dynav-router`: a Zenoh router for the ground station or the cluster, from this workspace's
//! zenoh (with its TLS fix, `vendor/zenoh-link-tls`) instead of a separately installed zenohd.
//! It takes zenohd's config file (`deploy/zenoh/router-tls.json5`) and the flags of `dynav
//! router`, and runs the same code. SIGINT or SIGTERM (systemd's and Kubernetes' stop) ends it.

use anyhow::Result;
use clap::Parser;
use dynav_cli::router_cmd::{run_router, RouterArgs};

#[derive(Parser, Debug)]
#[command(name = "dynav-router", version, about = "A Zenoh router (zenohd's config file; this build's TLS fix)")]
struct Cli {
    #[command(flatten)]
    router: RouterArgs,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    dynav_cli::init_tracing();
    run_router(cli.router, dynav_cli::runtime()?)
}

// The deploy/ readers of dynav-tests (which this thin crate must not depend on), shared by path.
#[cfg(test)]
#[path = "../../../../tests/src/deploy.rs"]
#[allow(dead_code)]
mod deploy;

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `dynav-router` command line of deploy/ (the cluster's router), as the binary
    /// receives it, is accepted by its parser.
    #[test]
    fn every_deployed_command_line_is_accepted() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let lines = deploy::command_lines(&root).unwrap_or_else(|e| panic!("{e}"));
        let lines: Vec<_> = lines.into_iter().filter(|l| l.program() == "dynav-router").collect();
        assert!(
            lines.iter().any(|l| l.source.starts_with("deploy/k8s/zenohd.yaml")),
            "no dynav-router command line from deploy/k8s/zenohd.yaml: {lines:?}"
        );
        for line in &lines {
            if let Err(e) = Cli::try_parse_from(&line.argv) {
                panic!("{}: dynav-router refuses {:?}:\n{e}", line.source, line.argv);
            }
        }
    }
}
