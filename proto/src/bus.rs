//! Zenoh session settings shared by every dynav service: one place for the defaults that are safe
//! on a laptop, in a cluster and on a robot.
//!
//! Zenoh's own defaults listen on every interface and scout by multicast; dynav never does. A
//! peer listens on loopback (a free port) unless told otherwise, scouting is off, and every link is
//! an explicit endpoint. This module holds only data (no Zenoh dependency, so the drone-side crates
//! stay small); services turn [`BusConfig::json5_entries`] into a `zenoh::Config` with
//! `insert_json5`.
//!
//! With the `zenoh` feature it also opens sessions ([`open`], [`zenoh_config`]) and gives the
//! services one error type for a failed Zenoh call, [`ZenohError`], which keeps Zenoh's own error
//! as its [`source`](std::error::Error::source) (see [`ZenohContext`]).

use serde::{Deserialize, Serialize};

/// Errors of a bus configuration.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BusError {
    /// The mode is not `peer` or `client`.
    #[error("zenoh mode must be \"peer\" or \"client\", got {0:?}")]
    Mode(String),
    /// An endpoint is not `proto/address:port`.
    #[error("zenoh endpoint {0:?} is not of the form tcp/HOST:PORT")]
    Endpoint(String),
    /// A client without anything to connect to.
    #[error("client mode needs at least one connect endpoint (a zenohd router)")]
    ClientWithoutConnect,
}

/// How a service joins the bus.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// `peer` (embedded default, no router) or `client` (through a zenohd router).
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to (peers or routers).
    pub connect: Vec<String>,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self::loopback_peer()
    }
}

impl BusConfig {
    /// A peer on a free loopback port, connecting to nothing.
    pub fn loopback_peer() -> Self {
        Self { mode: "peer".into(), listen: vec!["tcp/127.0.0.1:0".into()], connect: vec![] }
    }

    /// A peer listening on `listen` and connecting to `connect`.
    pub fn peer(listen: Vec<String>, connect: Vec<String>) -> Self {
        Self { mode: "peer".into(), listen, connect }
    }

    /// Checks the mode and the endpoints' syntax.
    pub fn validate(&self) -> Result<(), BusError> {
        if self.mode != "peer" && self.mode != "client" {
            return Err(BusError::Mode(self.mode.clone()));
        }
        for e in self.listen.iter().chain(&self.connect) {
            let ok = e.split_once('/').is_some_and(|(proto, rest)| {
                !proto.is_empty()
                    && proto.chars().all(|c| c.is_ascii_alphanumeric())
                    && rest.rsplit_once(':').is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok())
            });
            if !ok {
                return Err(BusError::Endpoint(e.clone()));
            }
        }
        if self.mode == "client" && self.connect.is_empty() {
            return Err(BusError::ClientWithoutConnect);
        }
        Ok(())
    }

    /// `(key, json5 value)` pairs for `zenoh::Config::insert_json5`, scouting off.
    pub fn json5_entries(&self) -> Result<Vec<(&'static str, String)>, BusError> {
        self.validate()?;
        let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(","));
        let mut out = vec![
            ("mode", format!("{:?}", self.mode)),
            ("scouting/multicast/enabled", "false".to_string()),
            ("connect/endpoints", list(&self.connect)),
        ];
        if self.mode == "peer" || !self.listen.is_empty() {
            out.push(("listen/endpoints", list(&self.listen)));
        }
        Ok(out)
    }
}

/// A Zenoh call that failed: what was being done, with Zenoh's error as the
/// [`source`](std::error::Error::source).
///
/// Its `Display` is only `what` (e.g. `declare a publisher on dynav/agent/0/odom`); Zenoh's
/// message is one step down the source chain, which `anyhow`'s `{:#}` / `{:?}` and tracing's
/// error fields print.
///
/// ```
/// use dynav_proto::bus::ZenohContext;
/// use std::error::Error;
///
/// let failed: Result<(), zenoh::Error> = Err("no route to the router".into());
/// let e = failed.zenoh(|| "publish on dynav/agent/0/odom".into()).unwrap_err();
/// assert_eq!(e.to_string(), "publish on dynav/agent/0/odom");
/// assert_eq!(e.source().map(|s| s.to_string()).as_deref(), Some("no route to the router"));
/// ```
#[cfg(feature = "zenoh")]
#[derive(Debug, thiserror::Error)]
#[error("{what}")]
pub struct ZenohError {
    /// What was being done (`declare a publisher on KEY`, `put on KEY`, ...).
    pub what: String,
    /// What Zenoh said.
    #[source]
    pub source: zenoh::Error,
}

/// Attaches what was being done to a failed Zenoh call: `Result<T, zenoh::Error>` into
/// `Result<T, ZenohError>`, keeping Zenoh's error as the source.
#[cfg(feature = "zenoh")]
pub trait ZenohContext<T> {
    /// The result, its error wrapped in a [`ZenohError`] that says `what()` (only called on
    /// error).
    ///
    /// # Errors
    /// A [`ZenohError`] if `self` is an error.
    fn zenoh(self, what: impl FnOnce() -> String) -> Result<T, ZenohError>;
}

#[cfg(feature = "zenoh")]
impl<T> ZenohContext<T> for Result<T, zenoh::Error> {
    fn zenoh(self, what: impl FnOnce() -> String) -> Result<T, ZenohError> {
        self.map_err(|source| ZenohError { what: what(), source })
    }
}

/// Errors of opening a session.
#[cfg(feature = "zenoh")]
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The settings are invalid.
    #[error(transparent)]
    Config(#[from] BusError),
    /// Zenoh refused a setting.
    #[error("zenoh refused the config entry {key}={value}")]
    Insert {
        /// Key.
        key: &'static str,
        /// Value.
        value: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// The session could not be opened.
    #[error("cannot open the zenoh session")]
    Open(#[source] zenoh::Error),
    /// No free loopback TCP port for [`loopback_pair`].
    #[error("no free loopback TCP port")]
    NoFreePort(#[source] std::io::Error),
}

/// The `zenoh::Config` of these settings (dynav's defaults, scouting off).
#[cfg(feature = "zenoh")]
pub fn zenoh_config(bus: &BusConfig) -> Result<zenoh::Config, OpenError> {
    let mut config = zenoh::Config::default();
    for (key, value) in bus.json5_entries()? {
        config.insert_json5(key, &value).map_err(|source| OpenError::Insert { key, value: value.clone(), source })?;
    }
    Ok(config)
}

/// Opens a Zenoh session with these settings.
#[cfg(feature = "zenoh")]
pub async fn open(bus: &BusConfig) -> Result<zenoh::Session, OpenError> {
    zenoh::open(zenoh_config(bus)?).await.map_err(OpenError::Open)
}

/// Two sessions joined over loopback TCP, as two machines would be: the first listens on a free
/// port of 127.0.0.1, the second connects to it (peers with scouting off, so they find each other
/// only through that endpoint). For in-process setups that keep their parts apart on the bus: the
/// learner and its rollout workers, an evaluation's policy server and its envs. Returns
/// `(listener, connector, endpoint)`.
#[cfg(feature = "zenoh")]
pub async fn loopback_pair() -> Result<(zenoh::Session, zenoh::Session, String), OpenError> {
    let port = free_loopback_port().map_err(OpenError::NoFreePort)?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let listener = open(&BusConfig::peer(vec![endpoint.clone()], vec![])).await?;
    let connector = open(&BusConfig::peer(vec![], vec![endpoint.clone()])).await?;
    Ok((listener, connector, endpoint))
}

/// A free UDP port on 127.0.0.1 (MAVLink links of tests and `dynav sitl`).
pub fn free_loopback_udp_port() -> std::io::Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// A free TCP port on 127.0.0.1 (for tests and embedded setups that must know the port).
pub fn free_loopback_port() -> std::io::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_loopback_without_scouting() {
        let e = BusConfig::default().json5_entries().expect("valid");
        assert!(e.contains(&("mode", "\"peer\"".into())));
        assert!(e.contains(&("scouting/multicast/enabled", "false".into())));
        assert!(e.contains(&("listen/endpoints", "[\"tcp/127.0.0.1:0\"]".into())));
        assert!(e.contains(&("connect/endpoints", "[]".into())));
    }

    #[test]
    fn bad_settings_are_refused() {
        assert_eq!(
            BusConfig { mode: "router".into(), ..Default::default() }.validate(),
            Err(BusError::Mode("router".into()))
        );
        assert!(BusConfig::peer(vec!["127.0.0.1:7447".into()], vec![]).validate().is_err());
        assert!(BusConfig::peer(vec![], vec!["tcp/localhost:99999".into()]).validate().is_err());
        let c = BusConfig { mode: "client".into(), listen: vec![], connect: vec![] };
        assert_eq!(c.validate(), Err(BusError::ClientWithoutConnect));
        let c = BusConfig { mode: "client".into(), listen: vec![], connect: vec!["tcp/127.0.0.1:7447".into()] };
        assert!(c.validate().is_ok());
        assert!(!c.json5_entries().expect("valid").iter().any(|(k, _)| *k == "listen/endpoints"));
    }

    #[cfg(feature = "zenoh")]
    #[test]
    fn zenoh_errors_keep_their_source() {
        use std::error::Error as _;
        let failed: Result<u8, zenoh::Error> = Err("connection refused".into());
        let e = failed.zenoh(|| "declare a publisher on dynav/agent/0/odom".to_string()).expect_err("an error");
        assert_eq!(e.to_string(), "declare a publisher on dynav/agent/0/odom");
        assert_eq!(e.source().map(|s| s.to_string()).as_deref(), Some("connection refused"));
        assert_eq!(Ok::<u8, zenoh::Error>(3).zenoh(|| unreachable!("only called on error")).ok(), Some(3));

        let e = OpenError::Open("no listener".into());
        assert_eq!(e.to_string(), "cannot open the zenoh session");
        assert_eq!(e.source().map(|s| s.to_string()).as_deref(), Some("no listener"));
    }

    #[cfg(feature = "zenoh")]
    #[test]
    fn a_refused_setting_keeps_zenohs_error() {
        use std::error::Error as _;
        let mut config = zenoh::Config::default();
        let source = config.insert_json5("mode", "\"router-ish\"").expect_err("not a mode");
        let e = OpenError::Insert { key: "mode", value: "\"router-ish\"".into(), source };
        assert!(e.to_string().starts_with("zenoh refused the config entry mode="), "{e}");
        assert!(e.source().is_some());
    }
}
