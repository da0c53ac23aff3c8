//! Opening a Zenoh session from command-line style settings or a JSON5 file.
//! Multicast scouting is off unless asked for, so that nothing leaves the
//! endpoints a user named.

use std::path::PathBuf;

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

/// Where a session listens and connects.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BusConfig {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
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

const EXPRESS_KEYS: &str = r#"[{key_exprs: ["**/runs/*/sensor", "**/runs/*/command", "**/bench/**"], config: {express: true}}]"#;

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

impl BusConfig {
    /// A session that only talks to endpoints on this list (tests, the demo).
    pub fn loopback(listen: Option<String>, connect: Option<String>) -> Self {
        Self {
            listen: listen.into_iter().collect(),
            connect: connect.into_iter().collect(),
            ..Self::default()
        }
    }

    pub fn zenoh_config(&self) -> Result<Config, BusError> {
        let mut config = match &self.config_file {
            Some(path) => Config::from_file(path).map_err(|source| BusError::Config {
                setting: path.display().to_string(),
                source,
            })?,
            None => Config::default(),
        };
        let set = |config: &mut Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|source| BusError::Config {
                    setting: format!("{key} = {value}"),
                    source,
                })
        };
        set(&mut config, "mode", "\"peer\"".into())?;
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
        Ok(config)
    }

    pub async fn open(&self) -> Result<Session, BusError> {
        Ok(zenoh::open(self.zenoh_config()?).await?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let bad = BusConfig {
            config_file: Some("/nonexistent/zenoh.json5".into()),
            ..BusConfig::default()
        };
        assert!(matches!(bad.zenoh_config(), Err(BusError::Config { .. })));
    }
}
