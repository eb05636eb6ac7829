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
//!
//! **TLS.** Links that leave the machine use `tls/HOST:PORT` endpoints with mutual
//! authentication: [`BusConfig::tls`] names the CA certificate that signs every dynav process's
//! certificate, this process's certificate and its private key (PEM files). The same pair is
//! shown when listening and when connecting, and a peer without a certificate of that CA is
//! refused. The certificate's common name (CN) is the process's identity for access control:
//! [`BusConfig::acl`] names a dynav ACL file ([`crate::acl::AclSpec`]) that the listening process
//! enforces with Zenoh's `access_control`.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors of a bus configuration.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BusError {
    /// The mode is not `peer` or `client`.
    #[error("zenoh mode must be \"peer\" or \"client\", got {0:?}")]
    Mode(String),
    /// An endpoint is neither `proto/address:port` nor `unixsock-stream/ABSOLUTE_PATH`.
    #[error("zenoh endpoint {0:?} is not of the form tcp/HOST:PORT, tls/HOST:PORT or unixsock-stream//ABSOLUTE/PATH")]
    Endpoint(String),
    /// A client without anything to connect to.
    #[error("client mode needs at least one connect endpoint (a zenohd router)")]
    ClientWithoutConnect,
    /// A `tls/` endpoint without the certificates to use on it.
    #[error("the endpoint {0:?} is TLS but no certificates are given (--tls-ca, --tls-cert, --tls-key)")]
    TlsWithoutCertificates(String),
    /// An ACL with a Unix-socket listen endpoint, whose links carry no certificate to name.
    #[error("the ACL names peers by their TLS certificates, and a link on {0:?} (a Unix socket) carries none")]
    AclOnUnixSocket(String),
    /// An ACL in a process that does not listen (the ACL is enforced on the links a process accepts).
    #[error("an ACL needs a listen endpoint: it is enforced by the process that others connect to")]
    AclWithoutListen,
    /// An ACL without TLS: its identities are the CNs of the TLS certificates.
    #[error("an ACL needs TLS: its identities are the common names of the peers' TLS certificates")]
    AclWithoutTls,
    /// A path that is not UTF-8 (Zenoh's config takes strings).
    #[error("the path {} is not valid UTF-8", .0.display())]
    NonUtf8Path(PathBuf),
}

/// The TLS files of a process: the CA certificate that signs every peer's certificate, this
/// process's certificate and its private key, all PEM. Mutual authentication is always on: the
/// certificate is shown both when listening and when connecting, and peers must show one signed
/// by the CA.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The CA certificate (PEM) that peers' certificates must be signed by.
    pub ca: PathBuf,
    /// This process's certificate (PEM); its common name is this process's identity.
    pub cert: PathBuf,
    /// The private key (PEM) of that certificate.
    pub key: PathBuf,
    /// Check, when connecting, that the listener's certificate names the host of the endpoint
    /// (a subjectAltName DNS name or IP address). Default: on.
    #[serde(default = "yes")]
    pub verify_name_on_connect: bool,
}

fn yes() -> bool {
    true
}

/// A TLS file that is missing, unreadable or not PEM.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// The file cannot be read.
    #[error("cannot read the TLS {what} file {}", path.display())]
    Unreadable {
        /// Which file (`CA certificate`, `certificate`, `private key`).
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file holds no PEM block of the expected kind.
    #[error("the TLS {what} file {} holds no PEM {expected}", path.display())]
    NotPem {
        /// Which file.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// What was looked for (`CERTIFICATE`, `PRIVATE KEY`).
        expected: &'static str,
    },
}

impl TlsConfig {
    /// The three files, with the listener's name verified on connect.
    pub fn new(ca: impl Into<PathBuf>, cert: impl Into<PathBuf>, key: impl Into<PathBuf>) -> Self {
        Self { ca: ca.into(), cert: cert.into(), key: key.into(), verify_name_on_connect: true }
    }

    /// Reads each file and checks that it holds PEM of the right kind, so that a wrong path is
    /// reported with its name (Zenoh's own errors do not name the file).
    ///
    /// # Errors
    /// A [`TlsError`] naming the first bad file.
    pub fn check_files(&self) -> Result<(), TlsError> {
        let check = |what: &'static str, path: &Path, expected: &'static str| {
            let text =
                std::fs::read(path).map_err(|source| TlsError::Unreadable { what, path: path.into(), source })?;
            let text = String::from_utf8_lossy(&text);
            let found = text.lines().any(|l| {
                let l = l.trim();
                l.starts_with("-----BEGIN ") && l.ends_with(&format!("{expected}-----"))
            });
            if found {
                Ok(())
            } else {
                Err(TlsError::NotPem { what, path: path.into(), expected })
            }
        };
        check("CA certificate", &self.ca, "CERTIFICATE")?;
        check("certificate", &self.cert, "CERTIFICATE")?;
        check("private key", &self.key, "PRIVATE KEY")
    }

    fn json5_entries(&self) -> Result<Vec<(&'static str, String)>, BusError> {
        let path = |p: &Path| {
            p.to_str().map(|s| serde_json::Value::from(s).to_string()).ok_or_else(|| BusError::NonUtf8Path(p.into()))
        };
        Ok(vec![
            ("transport/link/tls/root_ca_certificate", path(&self.ca)?),
            ("transport/link/tls/listen_certificate", path(&self.cert)?),
            ("transport/link/tls/listen_private_key", path(&self.key)?),
            ("transport/link/tls/connect_certificate", path(&self.cert)?),
            ("transport/link/tls/connect_private_key", path(&self.key)?),
            ("transport/link/tls/enable_mtls", "true".into()),
            ("transport/link/tls/verify_name_on_connect", self.verify_name_on_connect.to_string()),
        ])
    }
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
    /// TLS certificates for `tls/` endpoints (mutual authentication).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tls: Option<TlsConfig>,
    /// A dynav ACL file (TOML, [`crate::acl::AclSpec`]) enforced on the links this process
    /// accepts; needs `tls` and a listen endpoint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub acl: Option<PathBuf>,
    /// A Zenoh config file (JSON5) whose top-level sections are set over dynav's own, for what
    /// the flags do not cover: per-key QoS (`qos`), transport queues (`transport`), ... (e.g.
    /// `deploy/zenoh/drone-client.json5`). The sections the flags own (`mode`, `listen`,
    /// `connect`, `scouting`, `access_control`) are refused there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub zenoh_config: Option<PathBuf>,
}

/// The start of a Unix-domain socket endpoint, `unixsock-stream//run/dynav/policy.sock`: a link
/// between processes of one machine, without TCP's loopback stack. It carries no identity (no
/// TLS, so no ACL can name its peers): who may connect is whoever the socket file's directory
/// and mode let in, so keep it in a directory of mode 0700 or 0750.
pub const UNIX_SOCKET_PREFIX: &str = "unixsock-stream/";

/// A socket path Zenoh and the kernel take: absolute, a file name (no trailing `/`), without `?`
/// or `#` (they start an endpoint's metadata and config in Zenoh's syntax) or control
/// characters, and short enough for `sun_path` (107 bytes on Linux).
fn is_socket_path(path: &str) -> bool {
    path.starts_with('/')
        && !path.ends_with('/')
        && path.len() < 108
        && !path.contains(['?', '#'])
        && !path.chars().any(char::is_control)
}

/// The Unix-domain socket endpoint at `path` (see [`UNIX_SOCKET_PREFIX`]).
pub fn unix_socket_endpoint(path: &Path) -> String {
    format!("{UNIX_SOCKET_PREFIX}{}", path.display())
}

impl Default for BusConfig {
    fn default() -> Self {
        Self::loopback_peer()
    }
}

impl BusConfig {
    /// A peer on a free loopback port, connecting to nothing.
    pub fn loopback_peer() -> Self {
        Self::peer(vec!["tcp/127.0.0.1:0".into()], vec![])
    }

    /// A peer listening on `listen` and connecting to `connect`.
    pub fn peer(listen: Vec<String>, connect: Vec<String>) -> Self {
        Self { mode: "peer".into(), listen, connect, tls: None, acl: None, zenoh_config: None }
    }

    /// Checks the mode and the endpoints' syntax.
    pub fn validate(&self) -> Result<(), BusError> {
        if self.mode != "peer" && self.mode != "client" {
            return Err(BusError::Mode(self.mode.clone()));
        }
        for e in self.listen.iter().chain(&self.connect) {
            let ok = match e.strip_prefix(UNIX_SOCKET_PREFIX) {
                Some(path) => is_socket_path(path),
                None => e.split_once('/').is_some_and(|(proto, rest)| {
                    !proto.is_empty()
                        && proto.chars().all(|c| c.is_ascii_alphanumeric())
                        && rest.rsplit_once(':').is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok())
                }),
            };
            if !ok {
                return Err(BusError::Endpoint(e.clone()));
            }
        }
        if self.mode == "client" && self.connect.is_empty() {
            return Err(BusError::ClientWithoutConnect);
        }
        if self.tls.is_none() {
            if let Some(e) = self.listen.iter().chain(&self.connect).find(|e| e.starts_with("tls/")) {
                return Err(BusError::TlsWithoutCertificates(e.clone()));
            }
        }
        if self.acl.is_some() {
            if self.listen.is_empty() {
                return Err(BusError::AclWithoutListen);
            }
            if self.tls.is_none() {
                return Err(BusError::AclWithoutTls);
            }
            if let Some(e) = self.listen.iter().find(|e| e.starts_with(UNIX_SOCKET_PREFIX)) {
                return Err(BusError::AclOnUnixSocket(e.clone()));
            }
        }
        Ok(())
    }

    /// `(key, json5 value)` pairs for `zenoh::Config::insert_json5`, scouting off, and the TLS
    /// settings when there are certificates (the ACL file is read by [`zenoh_config`]).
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
        if let Some(tls) = &self.tls {
            out.extend(tls.json5_entries()?);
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
    /// A TLS file is missing, unreadable or not PEM.
    #[error(transparent)]
    Tls(#[from] TlsError),
    /// The ACL file is unreadable or invalid.
    #[error(transparent)]
    Acl(#[from] crate::acl::AclError),
    /// The `zenoh_config` overlay file is unreadable, not a JSON5 object, or sets a section the
    /// flags own.
    #[error("zenoh config file {path}: {detail}")]
    ConfigFile {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
}

/// Top-level sections of a Zenoh config that dynav's own settings own: an overlay file may not set them.
pub const RESERVED_ZENOH_SECTIONS: [&str; 6] = ["mode", "listen", "connect", "scouting", "access_control", "id"];

/// The `zenoh::Config` of these settings (dynav's defaults, scouting off), with TLS and the
/// access control of [`BusConfig::acl`] when given. The TLS files and the ACL file are read
/// here, so that a bad one is reported by name before Zenoh starts.
#[cfg(feature = "zenoh")]
pub fn zenoh_config(bus: &BusConfig) -> Result<zenoh::Config, OpenError> {
    let mut config = zenoh::Config::default();
    for (key, value) in bus.json5_entries()? {
        config.insert_json5(key, &value).map_err(|source| OpenError::Insert { key, value: value.clone(), source })?;
    }
    if let Some(path) = &bus.zenoh_config {
        let bad = |detail: String| OpenError::ConfigFile { path: path.display().to_string(), detail };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let value: serde_json::Value = json5::from_str(&text).map_err(|e| bad(format!("not JSON5: {e}")))?;
        let sections = value.as_object().ok_or_else(|| bad("not a JSON5 object".into()))?;
        for (key, section) in sections {
            if RESERVED_ZENOH_SECTIONS.contains(&key.as_str()) {
                return Err(bad(format!("sets `{key}`, which dynav's own bus settings set (mode, listen, connect, scouting, access control, id)")));
            }
            config.insert_json5(key, &section.to_string()).map_err(|e| bad(format!("zenoh refuses `{key}`: {e}")))?;
        }
    }
    if let Some(tls) = &bus.tls {
        tls.check_files()?;
    }
    if let Some(file) = &bus.acl {
        let value = crate::acl::AclSpec::from_file(file)?.to_json5()?;
        let key = "access_control";
        config.insert_json5(key, &value).map_err(|source| OpenError::Insert { key, value, source })?;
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

/// A free UDP port on 127.0.0.1 (MAVLink links of tests and `dynav sitl`), drawn as
/// [`free_loopback_port`] draws its ports.
pub fn free_loopback_udp_port() -> std::io::Result<u16> {
    free_port_below_ephemeral(
        |p| std::net::UdpSocket::bind(("127.0.0.1", p)).is_ok(),
        || Ok(std::net::UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port()),
    )
}

/// A free TCP port on 127.0.0.1 (for tests and embedded setups that must know the port).
///
/// The port is free when this returns, and the caller binds it later. It is drawn from below
/// the kernel's ephemeral range (Linux's `ip_local_port_range`, 32768-60999 by default), the
/// range from which `bind(0)` and every outgoing connection take their local port: a port from
/// `bind(0)` can be handed to another process's outgoing connection in the gap before the
/// caller listens on it, and the listener then fails with "address in use". Successive calls
/// in one process return different ports; the start is drawn per process, so processes started
/// side by side rarely probe the same ports. The cost: a long-lived user (the learner's loopback
/// sessions, `dynav demo`, `dynav sitl`) holds a port of that range for its run, which a service
/// started later with a fixed port there would find taken.
pub fn free_loopback_port() -> std::io::Result<u16> {
    free_port_below_ephemeral(
        |p| std::net::TcpListener::bind(("127.0.0.1", p)).is_ok(),
        || Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port()),
    )
}

/// The lowest port [`free_loopback_port`] draws: above the well-known ports and zenohd's 7447.
/// Ports in the draw that a service on the machine holds fail the probe and are skipped.
const FREE_PORT_LOW: u16 = 10_000;

/// The kernel's ephemeral range, `(first, last)`; Linux's default where it cannot be read.
fn ephemeral_port_range() -> (u16, u16) {
    parse_port_range(&std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range").unwrap_or_default())
        .unwrap_or((32768, 60999))
}

/// `"32768\t60999\n"` -> `(32768, 60999)`.
fn parse_port_range(text: &str) -> Option<(u16, u16)> {
    let mut it = text.split_whitespace().map(str::parse::<u16>);
    match (it.next(), it.next()) {
        (Some(Ok(first)), Some(Ok(last))) if first <= last => Some((first, last)),
        _ => None,
    }
}

/// The first port from a per-process cursor through `[FREE_PORT_LOW, ephemeral start)` that
/// `probe` can bind; `fallback` (`bind(0)`) where that range is too small or all taken.
fn free_port_below_ephemeral(
    probe: impl Fn(u16) -> bool,
    fallback: impl FnOnce() -> std::io::Result<u16>,
) -> std::io::Result<u16> {
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::sync::OnceLock;
    // The draw, fixed once per process: (cursor start, span), `None` for a range too small.
    static DRAW: OnceLock<Option<(u32, u32)>> = OnceLock::new();
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let draw = *DRAW.get_or_init(|| {
        let (first_ephemeral, _) = ephemeral_port_range();
        let span = u32::from(first_ephemeral.saturating_sub(FREE_PORT_LOW));
        let nanos =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
        // A multiplicative hash of pid and clock: neighbouring pids start far apart.
        (span >= 1000)
            .then(|| ((std::process::id().wrapping_mul(2_654_435_761) ^ nanos.wrapping_mul(40_503)) % span, span))
    });
    let Some((start, span)) = draw else { return fallback() };
    for _ in 0..span {
        let i = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = FREE_PORT_LOW + (start.wrapping_add(i) % span) as u16;
        if probe(port) {
            return Ok(port);
        }
    }
    fallback()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_ports_lie_below_the_ephemeral_range_and_differ_between_calls() {
        assert_eq!(parse_port_range("32768\t60999\n"), Some((32768, 60999)));
        assert_eq!(parse_port_range("1024 65000"), Some((1024, 65000)));
        assert_eq!(parse_port_range("60999 32768"), None);
        assert_eq!(parse_port_range(""), None);
        assert_eq!(parse_port_range("x 2"), None);
        let (first_ephemeral, _) = ephemeral_port_range();
        let tcp: Vec<u16> = (0..20).map(|_| free_loopback_port().expect("tcp port")).collect();
        let udp: Vec<u16> = (0..20).map(|_| free_loopback_udp_port().expect("udp port")).collect();
        for p in tcp.iter().chain(&udp) {
            if first_ephemeral >= FREE_PORT_LOW + 1000 {
                assert!(
                    (FREE_PORT_LOW..first_ephemeral).contains(p),
                    "{p} outside [{FREE_PORT_LOW}, {first_ephemeral})"
                );
            }
        }
        let distinct: std::collections::BTreeSet<u16> = tcp.iter().copied().collect();
        assert_eq!(distinct.len(), tcp.len(), "{tcp:?}");
        // What it returns can be listened on.
        for p in &tcp[..3] {
            std::net::TcpListener::bind(("127.0.0.1", *p)).expect("listen on the port");
        }
        // No port in the range: the fallback answers.
        assert_eq!(free_port_below_ephemeral(|_| false, || Ok(7)).expect("fallback"), 7);
    }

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
        let c = BusConfig { mode: "client".into(), listen: vec![], connect: vec![], ..Default::default() };
        assert_eq!(c.validate(), Err(BusError::ClientWithoutConnect));
        let c = BusConfig {
            mode: "client".into(),
            listen: vec![],
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..Default::default()
        };
        assert!(c.validate().is_ok());
        assert!(!c.json5_entries().expect("valid").iter().any(|(k, _)| *k == "listen/endpoints"));
    }

    #[test]
    fn unix_socket_endpoints_need_an_absolute_path_that_fits_sun_path() {
        let ep = unix_socket_endpoint(Path::new("/run/dynav/policy.sock"));
        assert_eq!(ep, "unixsock-stream//run/dynav/policy.sock");
        assert!(BusConfig::peer(vec![ep.clone()], vec![]).validate().is_ok());
        assert!(BusConfig::peer(vec![], vec![ep]).validate().is_ok());
        let longest = format!("unixsock-stream//{}", "a".repeat(106));
        assert!(BusConfig::peer(vec![longest], vec![]).validate().is_ok(), "107 bytes fit sun_path");
        let long = format!("unixsock-stream//{}", "a".repeat(107));
        for bad in [
            "unixsock-stream/",
            "unixsock-stream/relative.sock",
            "unixsock-stream//",
            "unixsock-stream//run/dynav/",
            "unixsock-stream//a?b",
            "unixsock-stream//a\u{1}b",
            &long,
        ] {
            assert_eq!(
                BusConfig::peer(vec![bad.into()], vec![]).validate(),
                Err(BusError::Endpoint(bad.into())),
                "{bad}"
            );
        }
        // Other protocols still need HOST:PORT.
        assert!(BusConfig::peer(vec!["udp//tmp/x.sock".into()], vec![]).validate().is_err());
    }

    fn tls_files() -> TlsConfig {
        TlsConfig::new("/etc/dynav/tls/ca.pem", "/etc/dynav/tls/bridge-1.pem", "/etc/dynav/tls/bridge-1.key")
    }

    #[test]
    fn tls_settings_turn_on_mutual_authentication_with_one_certificate() {
        let bus = BusConfig {
            mode: "client".into(),
            listen: vec![],
            connect: vec!["tls/10.0.0.1:7447".into()],
            tls: Some(tls_files()),
            acl: None,
            zenoh_config: None,
        };
        let e = bus.json5_entries().expect("valid");
        let get = |k: &str| e.iter().find(|(key, _)| *key == k).map(|(_, v)| v.as_str());
        assert_eq!(get("transport/link/tls/root_ca_certificate"), Some("\"/etc/dynav/tls/ca.pem\""));
        for k in ["listen_certificate", "connect_certificate"] {
            assert_eq!(get(&format!("transport/link/tls/{k}")), Some("\"/etc/dynav/tls/bridge-1.pem\""), "{k}");
        }
        for k in ["listen_private_key", "connect_private_key"] {
            assert_eq!(get(&format!("transport/link/tls/{k}")), Some("\"/etc/dynav/tls/bridge-1.key\""), "{k}");
        }
        assert_eq!(get("transport/link/tls/enable_mtls"), Some("true"));
        assert_eq!(get("transport/link/tls/verify_name_on_connect"), Some("true"));
        let mut lax = bus.clone();
        lax.tls.as_mut().expect("tls").verify_name_on_connect = false;
        let e = lax.json5_entries().expect("valid");
        assert!(e.contains(&("transport/link/tls/verify_name_on_connect", "false".into())));
        // No certificates, no TLS settings.
        assert!(!BusConfig::default().json5_entries().expect("valid").iter().any(|(k, _)| k.contains("tls")));
    }

    #[test]
    fn tls_endpoints_and_acls_need_their_settings() {
        let bus = BusConfig::peer(vec!["tls/127.0.0.1:7447".into()], vec![]);
        assert_eq!(bus.validate(), Err(BusError::TlsWithoutCertificates("tls/127.0.0.1:7447".into())));
        let msg = bus.validate().expect_err("no certificates").to_string();
        assert!(msg.contains("--tls-ca"), "{msg}");
        let tls = BusConfig { tls: Some(tls_files()), ..bus.clone() };
        assert_eq!(tls.validate(), Ok(()));
        let acl = BusConfig { acl: Some("acl.toml".into()), ..tls.clone() };
        assert_eq!(acl.validate(), Ok(()));
        assert_eq!(
            BusConfig { acl: Some("acl.toml".into()), ..bus }.validate(),
            Err(BusError::TlsWithoutCertificates("tls/127.0.0.1:7447".into()))
        );
        let plain = BusConfig { acl: Some("acl.toml".into()), ..BusConfig::default() };
        assert_eq!(plain.validate(), Err(BusError::AclWithoutTls));
        let client = BusConfig {
            mode: "client".into(),
            listen: vec![],
            connect: vec!["tls/127.0.0.1:7447".into()],
            tls: Some(tls_files()),
            acl: Some("acl.toml".into()),
            zenoh_config: None,
        };
        assert_eq!(client.validate(), Err(BusError::AclWithoutListen));
        let unix = unix_socket_endpoint(Path::new("/run/dynav/policy.sock"));
        let on_socket = BusConfig { listen: vec![unix.clone()], ..acl };
        assert_eq!(on_socket.validate(), Err(BusError::AclOnUnixSocket(unix)));
    }

    #[test]
    fn missing_or_wrong_tls_files_are_named() {
        let dir = std::env::temp_dir().join(format!("dynav-bus-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let cert = "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n";
        std::fs::write(dir.join("ca.pem"), cert).expect("write");
        std::fs::write(dir.join("me.pem"), cert).expect("write");
        std::fs::write(dir.join("me.key"), "-----BEGIN PRIVATE KEY-----\nMIIE\n-----END PRIVATE KEY-----\n")
            .expect("write");
        std::fs::write(dir.join("ec.key"), "-----BEGIN EC PRIVATE KEY-----\nMHc\n-----END EC PRIVATE KEY-----\n")
            .expect("write");
        let good = TlsConfig::new(dir.join("ca.pem"), dir.join("me.pem"), dir.join("me.key"));
        good.check_files().expect("PEM files");
        TlsConfig { key: dir.join("ec.key"), ..good.clone() }.check_files().expect("an EC key");

        let e = TlsConfig { key: dir.join("nope.key"), ..good.clone() }.check_files().expect_err("missing").to_string();
        assert_eq!(e, format!("cannot read the TLS private key file {}", dir.join("nope.key").display()));
        let e = TlsConfig { ca: dir.join("nope.pem"), ..good.clone() }.check_files().expect_err("missing").to_string();
        assert!(e.starts_with("cannot read the TLS CA certificate file") && e.contains("nope.pem"), "{e}");
        // A key where the certificate should be, and the other way round.
        let e =
            TlsConfig { cert: dir.join("me.key"), ..good.clone() }.check_files().expect_err("not a cert").to_string();
        assert_eq!(e, format!("the TLS certificate file {} holds no PEM CERTIFICATE", dir.join("me.key").display()));
        let e = TlsConfig { key: dir.join("me.pem"), ..good }.check_files().expect_err("not a key").to_string();
        assert!(e.contains("holds no PEM PRIVATE KEY"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[cfg(feature = "zenoh")]
    #[test]
    fn opening_reports_a_bad_tls_or_acl_file_by_name() {
        let dir = std::env::temp_dir().join(format!("dynav-bus-open-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let bus = BusConfig {
            tls: Some(TlsConfig::new(dir.join("ca.pem"), dir.join("me.pem"), dir.join("me.key"))),
            ..BusConfig::peer(vec!["tls/127.0.0.1:0".into()], vec![])
        };
        let e = zenoh_config(&bus).expect_err("no files").to_string();
        assert!(e.contains("CA certificate") && e.contains("ca.pem"), "{e}");

        let cert = "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n";
        std::fs::write(dir.join("ca.pem"), cert).expect("write");
        std::fs::write(dir.join("me.pem"), cert).expect("write");
        std::fs::write(dir.join("me.key"), "-----BEGIN PRIVATE KEY-----\nMIIE\n-----END PRIVATE KEY-----\n")
            .expect("write");
        let with_acl = BusConfig { acl: Some(dir.join("acl.toml")), ..bus.clone() };
        let e = zenoh_config(&with_acl).expect_err("no ACL file").to_string();
        assert!(e.contains("acl.toml"), "{e}");
        std::fs::write(dir.join("acl.toml"), "learners = [\"learner\"]\n").expect("write");
        let config = zenoh_config(&with_acl).expect("config");
        let json = serde_json::to_value(&config).expect("config as JSON");
        assert_eq!(json["access_control"]["enabled"], true);
        assert_eq!(json["access_control"]["default_permission"], "deny");
        assert_eq!(json["transport"]["link"]["tls"]["enable_mtls"], true);
        let _ = std::fs::remove_dir_all(&dir);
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
