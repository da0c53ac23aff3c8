//! Opening a Zenoh session from command-line style settings or a JSON5 file.
//!
//! A session is a peer (the default: it talks to every session it is
//! connected to or learns of), a client (it talks only through the one
//! router it is connected to) or a router (it forwards for the clients and
//! peers connected to it: `aic router`, or a stock `zenohd`). Multicast
//! scouting is off unless asked for, so that nothing leaves the endpoints a
//! user named. Endpoints are checked before zenoh sees them, and a bad one is
//! reported with the flag it came from (`--listen`, `--connect`).
//!
//! Reconnection is zenoh's own: a session whose link to a configured
//! endpoint closes dials it again, forever, every
//! [`CONNECT_RETRY`] period. What zenoh does not do by default is wait at
//! start: a client gives up at once when its router is not there yet
//! (`connect/timeout_ms` is 0 for a client). Here every mode waits
//! (`connect/timeout_ms: -1`), so that services can start in any order; a
//! client's `open` returns once its router answers. Both are defaults only: a
//! `--zenoh-config` file that sets `connect/timeout_ms` or `connect/retry`
//! keeps its own.

use std::path::PathBuf;
use std::str::FromStr;

use zenoh::config::EndPoint;
use zenoh::{Config, Session};

/// What can go wrong on the bus, with its cause.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A zenoh setting (a config file, an endpoint, the mode) zenoh refused.
    #[error("zenoh config {setting}: {source}")]
    Config {
        setting: String,
        #[source]
        source: zenoh::Error,
    },
    /// A setting that cannot work, named by its command-line flag.
    #[error("{flag}: {reason}")]
    Flag { flag: &'static str, reason: String },
    /// zenoh could not open the session (most often: an endpoint to listen on
    /// that is taken or not on this host).
    #[error("opening the zenoh session in {mode} mode (--listen {listen})")]
    Open {
        mode: BusMode,
        listen: String,
        #[source]
        source: zenoh::Error,
    },
    /// A zenoh operation failed (open, declare, put, query).
    #[error("zenoh: {0}")]
    Zenoh(#[from] zenoh::Error),
    /// An id or prefix that cannot be part of a key.
    #[error(transparent)]
    Key(#[from] super::keys::KeyError),
    /// A payload from a peer that does not decode.
    #[error("{what}: {source}")]
    Codec {
        what: String,
        #[source]
        source: super::messages::CodecError,
    },
    /// A peer that did not keep the contract (no answer, an error reply).
    #[error("{0}")]
    Protocol(String),
}

/// A session's role on the bus (zenoh's `mode`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum BusMode {
    /// Talks directly to every session it is connected to or learns of from
    /// them (zenoh's gossip); forwards for none. The services' default.
    #[default]
    Peer,
    /// Talks only through the one router it is connected to (`--connect`).
    Client,
    /// Forwards between the clients and peers connected to it.
    Router,
}

impl BusMode {
    /// Every mode, as `--mode` spells it.
    pub const NAMES: [&'static str; 3] = ["peer", "client", "router"];

    /// As zenoh's config and `--mode` spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

impl std::fmt::Display for BusMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for BusMode {
    type Err = BusError;

    fn from_str(s: &str) -> Result<Self, BusError> {
        match s {
            "peer" => Ok(Self::Peer),
            "client" => Ok(Self::Client),
            "router" => Ok(Self::Router),
            _ => Err(BusError::Flag {
                flag: "--mode",
                reason: format!("`{s}` is not a zenoh mode: peer, client or router"),
            }),
        }
    }
}

/// Where a session listens and connects, and in which mode.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BusConfig {
    /// The session's role; `None`: the config file's `mode`, else peer.
    pub mode: Option<BusMode>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to: a client's router (a client uses the first
    /// that answers), a peer's or a router's other sessions.
    pub connect: Vec<String>,
    /// Multicast scouting (off by default).
    pub multicast_scouting: bool,
    /// A zenoh JSON5 config file; the fields above are applied on top of it.
    pub config_file: Option<PathBuf>,
}

/// zenoh's thread pools for the `aic` services (the `ZENOH_RUNTIME`
/// variable): one receive thread instead of two. A service talks to its peers
/// over one link each, so a second receive thread only adds hand-offs. In
/// interleaved `aic bench --bus` runs on 2 cores, 16 concurrent runs reached
/// 2.4–2.6× one run with it and 2.1–2.5× with zenoh's two; one run's speed
/// was the same within the host's noise. Handing the acceptor's and
/// connector's pools over to it as well made ping-pong up to 1.4× faster but
/// 16 runs no faster (2.1–2.4×), so they keep their own threads.
pub const ZENOH_RUNTIME: &str = "(rx: (worker_threads: 1))";

const EXPRESS_KEYS: &str = r#"[{key_exprs: ["**/runs/*/sensor", "**/runs/*/command", "**/batches/*/sensor", "**/batches/*/command", "**/bench/**"], config: {express: true}}]"#;

/// `connect/timeout_ms` unless a config file sets it: wait for every
/// endpoint to connect, however long (zenoh's default for peers and routers;
/// a client's is 0, give up at once).
pub const CONNECT_TIMEOUT: &str = "-1";

/// `connect/retry` unless a config file sets it: dial a missing endpoint
/// again after 250 ms, doubling up to every 2 s (zenoh's default: 1 s up to
/// 4 s), so that services are back within about 2 s of their router.
pub const CONNECT_RETRY: &str =
    "{period_init_ms: 250, period_max_ms: 2000, period_increase_factor: 2}";

/// The transports this build has (`Cargo.toml`: zenoh's tcp and udp).
const TRANSPORTS: [&str; 2] = ["tcp", "udp"];

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

/// `endpoint` as zenoh reads it, of a transport this build has, with a
/// `HOST:PORT` address; else an error naming `flag`.
pub fn check_endpoint(flag: &'static str, endpoint: &str) -> Result<(), BusError> {
    let bad = |reason: String| BusError::Flag { flag, reason };
    // zenoh's own message repeats the endpoint and ends with its source line.
    let parsed = EndPoint::from_str(endpoint).map_err(|_| {
        bad(format!(
            "`{endpoint}` is not an endpoint: PROTOCOL/HOST:PORT[?METADATA][#CONFIG], e.g. tcp/127.0.0.1:7447"
        ))
    })?;
    let protocol = parsed.protocol();
    if !TRANSPORTS.contains(&protocol.as_str()) {
        return Err(bad(format!(
            "`{endpoint}`: this build speaks {} only, not `{}`",
            TRANSPORTS.join(" and "),
            protocol.as_str()
        )));
    }
    let address = parsed.address();
    let host_port = address
        .as_str()
        .rsplit_once(':')
        .filter(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if host_port.is_none() {
        return Err(bad(format!(
            "`{endpoint}`: the address `{}` is not HOST:PORT",
            address.as_str()
        )));
    }
    Ok(())
}

/// The mode a config (file) names, if it names one.
fn configured_mode(config: &Config) -> Option<BusMode> {
    let json = config.get_json("mode").ok()?;
    serde_json::from_str::<Option<String>>(&json)
        .ok()
        .flatten()?
        .parse()
        .ok()
}

/// Whether `key` is unset in `config` (zenoh answers `null`).
fn unset(config: &Config, key: &str) -> bool {
    config.get_json(key).is_ok_and(|v| v.trim() == "null")
}

/// The endpoints `config` listens on in `mode`, as its JSON says them.
pub fn listen_endpoints(config: &Config, mode: BusMode) -> Vec<String> {
    let Some(value) = config
        .get_json("listen/endpoints")
        .ok()
        .and_then(|json| serde_json::from_str::<serde_json::Value>(&json).ok())
    else {
        return Vec::new();
    };
    let list = match &value {
        serde_json::Value::Object(per_mode) => per_mode.get(mode.as_str()),
        other => Some(other),
    };
    list.and_then(|l| l.as_array())
        .map(|items| {
            items
                .iter()
                .filter_map(|e| e.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

impl BusConfig {
    /// A peer session that only talks to endpoints on this list (tests, the demo).
    pub fn loopback(listen: Option<String>, connect: Option<String>) -> Self {
        Self {
            listen: listen.into_iter().collect(),
            connect: connect.into_iter().collect(),
            ..Self::default()
        }
    }

    /// A client of the router at `router` (tests, scripts).
    pub fn client(router: impl Into<String>) -> Self {
        Self {
            mode: Some(BusMode::Client),
            connect: vec![router.into()],
            ..Self::default()
        }
    }

    /// The config file, or zenoh's defaults.
    fn base_config(&self) -> Result<Config, BusError> {
        match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|source| BusError::Config {
                setting: path.display().to_string(),
                source,
            }),
            None => Ok(Config::default()),
        }
    }

    /// The zenoh config of this session.
    pub fn zenoh_config(&self) -> Result<Config, BusError> {
        Ok(self.build()?.0)
    }

    /// The zenoh config, and the mode it has: `mode`, else the config
    /// file's, else peer.
    fn build(&self) -> Result<(Config, BusMode), BusError> {
        for endpoint in &self.listen {
            check_endpoint("--listen", endpoint)?;
        }
        for endpoint in &self.connect {
            check_endpoint("--connect", endpoint)?;
        }
        let mut config = self.base_config()?;
        let mode = self
            .mode
            .or_else(|| configured_mode(&config))
            .unwrap_or_default();
        if mode == BusMode::Client
            && self.connect.is_empty()
            && self.config_file.is_none()
            && !self.multicast_scouting
        {
            return Err(BusError::Flag {
                flag: "--connect",
                reason: "a client talks only through a router: name it, e.g. --connect tcp/ROUTER_HOST:7447".into(),
            });
        }
        let set = |config: &mut Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|source| BusError::Config {
                    setting: format!("{key} = {value}"),
                    source,
                })
        };
        set(&mut config, "mode", format!("\"{mode}\""))?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        // The lockstep round trip is latency-bound: sensor frames, commands and
        // the bench's pings go out unbatched.
        set(&mut config, "qos/publication", EXPRESS_KEYS.into())?;
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", json_list(&self.connect))?;
        }
        if unset(&config, "connect/timeout_ms") {
            set(&mut config, "connect/timeout_ms", CONNECT_TIMEOUT.into())?;
        }
        if unset(&config, "connect/retry") {
            set(&mut config, "connect/retry", CONNECT_RETRY.into())?;
        }
        Ok((config, mode))
    }

    /// Opens the session. A client returns once its router answers (it
    /// waits for as long as it takes, and says so in the log).
    pub async fn open(&self) -> Result<Session, BusError> {
        let (config, mode) = self.build()?;
        if mode == BusMode::Client && !self.connect.is_empty() {
            tracing::info!(
                "client mode: waiting for a router at {} (retrying until one answers)",
                self.connect.join(", ")
            );
        }
        let listen = listen_endpoints(&config, mode);
        zenoh::open(config).await.map_err(|source| BusError::Open {
            mode,
            listen: if listen.is_empty() {
                "none".into()
            } else {
                listen.join(", ")
            },
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(config: &Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&config.get_json(key).unwrap()).unwrap()
    }

    fn flag_error(config: &BusConfig) -> (&'static str, String) {
        match config.zenoh_config() {
            Err(BusError::Flag { flag, reason }) => (flag, reason),
            other => panic!("expected a flag error, got {other:?}"),
        }
    }

    #[test]
    fn endpoints_and_scouting_reach_the_zenoh_config() {
        let c = BusConfig::loopback(
            Some("tcp/127.0.0.1:0".into()),
            Some("tcp/127.0.0.1:7447".into()),
        )
        .zenoh_config()
        .unwrap();
        let json = format!("{c}");
        assert!(json.contains("tcp/127.0.0.1:7447"), "{json}");
        assert_eq!(get(&c, "scouting/multicast/enabled"), false);
        let bad = BusConfig {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..BusConfig::default()
        };
        assert!(matches!(bad.zenoh_config(), Err(BusError::Config { .. })));
    }

    #[test]
    fn the_mode_reaches_the_zenoh_config_and_loopback_stays_a_peer() {
        let peer = BusConfig::loopback(Some("tcp/127.0.0.1:0".into()), None);
        assert_eq!(peer.mode, None);
        assert_eq!(get(&peer.zenoh_config().unwrap(), "mode"), "peer");
        let client = BusConfig::client("tcp/127.0.0.1:7447");
        assert_eq!(get(&client.zenoh_config().unwrap(), "mode"), "client");
        let router = BusConfig {
            mode: Some(BusMode::Router),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            ..BusConfig::default()
        };
        let c = router.zenoh_config().unwrap();
        assert_eq!(get(&c, "mode"), "router");
        assert_eq!(
            listen_endpoints(&c, BusMode::Router),
            ["tcp/127.0.0.1:7447"]
        );
        // The express keys whatever the mode.
        assert!(format!("{c}").contains("**/runs/*/sensor"));
    }

    #[test]
    fn every_mode_waits_for_its_endpoints_and_redials_them_quickly() {
        for mode in [BusMode::Peer, BusMode::Client, BusMode::Router] {
            let c = BusConfig {
                mode: Some(mode),
                connect: vec!["tcp/127.0.0.1:7447".into()],
                ..BusConfig::default()
            }
            .zenoh_config()
            .unwrap();
            assert_eq!(get(&c, "connect/timeout_ms"), -1, "{mode}");
            assert_eq!(get(&c, "connect/retry")["period_init_ms"], 250, "{mode}");
            assert_eq!(get(&c, "connect/retry")["period_max_ms"], 2000, "{mode}");
        }
    }

    #[test]
    fn a_config_file_keeps_its_mode_and_retry_settings_unless_told() {
        let dir = std::env::temp_dir().join(format!("aic-session-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("client.json5");
        std::fs::write(
            &path,
            r#"{mode: "client", connect: {endpoints: ["tcp/10.0.0.1:7447"], timeout_ms: 5000, retry: {period_init_ms: 100}}}"#,
        )
        .unwrap();
        let from_file = BusConfig {
            config_file: Some(path.clone()),
            ..BusConfig::default()
        };
        let c = from_file.zenoh_config().unwrap();
        assert_eq!(get(&c, "mode"), "client");
        assert_eq!(get(&c, "connect/timeout_ms"), 5000);
        assert_eq!(get(&c, "connect/retry")["period_init_ms"], 100);
        let told = BusConfig {
            mode: Some(BusMode::Peer),
            ..from_file
        };
        assert_eq!(get(&told.zenoh_config().unwrap(), "mode"), "peer");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_bad_mode_names_the_flag() {
        for mode in BusMode::NAMES {
            assert_eq!(mode.parse::<BusMode>().unwrap().as_str(), mode);
        }
        let e = "server".parse::<BusMode>().unwrap_err().to_string();
        assert!(e.starts_with("--mode: `server`"), "{e}");
        assert!(e.contains("peer, client or router"), "{e}");
    }

    #[test]
    fn a_client_without_a_router_names_connect() {
        let lonely = BusConfig {
            mode: Some(BusMode::Client),
            ..BusConfig::default()
        };
        let (flag, reason) = flag_error(&lonely);
        assert_eq!(flag, "--connect");
        assert!(reason.contains("router"), "{reason}");
        // Scouting can find one.
        let scouting = BusConfig {
            multicast_scouting: true,
            ..lonely
        };
        assert!(scouting.zenoh_config().is_ok());
    }

    #[test]
    fn bad_endpoints_name_their_flag() {
        let cases = [
            ("localhost:7447", "is not an endpoint"),
            ("tcp/", "is not an endpoint"),
            ("quic/127.0.0.1:7447", "tcp and udp only"),
            ("tcp/127.0.0.1", "not HOST:PORT"),
            ("tcp/127.0.0.1:http", "not HOST:PORT"),
            ("tcp/:7447", "not HOST:PORT"),
        ];
        for (endpoint, why) in cases {
            let listen = BusConfig::loopback(Some(endpoint.into()), None);
            let (flag, reason) = flag_error(&listen);
            assert_eq!(flag, "--listen", "{endpoint}");
            assert!(
                reason.contains(endpoint) && reason.contains(why),
                "{reason}"
            );
            let connect = BusConfig::client(endpoint);
            let (flag, reason) = flag_error(&connect);
            assert_eq!(flag, "--connect", "{endpoint}");
            assert!(reason.contains(why), "{reason}");
        }
        for good in ["tcp/[::]:7447", "udp/0.0.0.0:7447", "tcp/router.lan:7447"] {
            BusConfig::client(good).zenoh_config().unwrap();
        }
        let e = BusConfig::client("tcp/x")
            .zenoh_config()
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("--connect: `tcp/x`"), "{e}");
    }
}
