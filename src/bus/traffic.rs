//! What a service put on the bus and received from it, per key of a run
//! (`sensor`, `command`, `truth`, `telemetry`, `status`, `control`): messages
//! and payload bytes each way, for `aic bench --sweep` to say what a step
//! costs on the wire. The services count at the sites that put and receive
//! ([`Traffic`], relaxed atomic adds, a few nanoseconds beside a frame's
//! microseconds); a plant service reports its counts in its load reply
//! ([`TrafficCounts`], `…/plants/{id}/load`), and the bench takes the
//! difference of two readings.
//!
//! The bytes are the payloads' (the JSON), not zenoh's framing around them.
//! A service on the same session as its peer (`aic up`) counts the same
//! frames: a local put reaches a local subscriber without a socket, but it is
//! still put and received.

use std::sync::atomic::{AtomicU64, Ordering};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The keys of a run whose traffic is counted.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FrameKey {
    Sensor,
    Command,
    Truth,
    Telemetry,
    Status,
    Control,
}

impl FrameKey {
    pub const ALL: [FrameKey; 6] = [
        FrameKey::Sensor,
        FrameKey::Command,
        FrameKey::Truth,
        FrameKey::Telemetry,
        FrameKey::Status,
        FrameKey::Control,
    ];

    /// Its name on the bus: the last chunk of `…/runs/{run}/{key}`
    /// ([`KeySpace::run_key`](super::keys::KeySpace::run_key) builds the key from it).
    pub fn as_str(self) -> &'static str {
        match self {
            FrameKey::Sensor => "sensor",
            FrameKey::Command => "command",
            FrameKey::Truth => "truth",
            FrameKey::Telemetry => "telemetry",
            FrameKey::Status => "status",
            FrameKey::Control => "control",
        }
    }
}

/// Which way a count went, as the service that counted it sees it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Put by the service.
    Sent,
    /// Delivered to one of its subscribers.
    Received,
}

#[derive(Debug, Default)]
struct Counter {
    messages: AtomicU64,
    bytes: AtomicU64,
}

impl Counter {
    fn add(&self, bytes: usize) {
        self.messages.fetch_add(1, Ordering::Relaxed);
        self.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
    }
    fn read(&self) -> Count {
        Count {
            messages: self.messages.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
        }
    }
}

/// One direction's counters, indexed by [`FrameKey`] in the order of [`FrameKey::ALL`].
#[derive(Debug, Default)]
struct PerKey([Counter; 6]);

impl PerKey {
    fn of(&self, key: FrameKey) -> &Counter {
        &self.0[key as usize]
    }
    fn read(&self) -> KeyCounts {
        let mut counts = KeyCounts::default();
        for key in FrameKey::ALL {
            *counts.get_mut(key) = self.of(key).read();
        }
        counts
    }
}

/// A service's counters, shared by its runs; read at any time.
#[derive(Debug, Default)]
pub struct Traffic {
    sent: PerKey,
    received: PerKey,
}

impl Traffic {
    /// One message of `bytes` bytes put on `key`.
    pub fn sent(&self, key: FrameKey, bytes: usize) {
        self.sent.of(key).add(bytes);
    }
    /// One message of `bytes` bytes received on `key`.
    pub fn received(&self, key: FrameKey, bytes: usize) {
        self.received.of(key).add(bytes);
    }
    /// The counts so far. Each counter is read on its own: a reading while
    /// frames flow may be a message apart between keys, which a difference
    /// over thousands of steps does not see.
    pub fn counts(&self) -> TrafficCounts {
        TrafficCounts {
            sent: self.sent.read(),
            received: self.received.read(),
        }
    }
}

/// Messages and their payload bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Count {
    pub messages: u64,
    pub bytes: u64,
}

impl Count {
    fn minus(self, before: Self) -> Self {
        Self {
            messages: self.messages.saturating_sub(before.messages),
            bytes: self.bytes.saturating_sub(before.bytes),
        }
    }
    fn plus(self, other: Self) -> Self {
        Self {
            messages: self.messages + other.messages,
            bytes: self.bytes + other.bytes,
        }
    }
}

/// Messages and bytes per key; a key a reply leaves out counts zero.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct KeyCounts {
    #[serde(default)]
    pub sensor: Count,
    #[serde(default)]
    pub command: Count,
    #[serde(default)]
    pub truth: Count,
    #[serde(default)]
    pub telemetry: Count,
    #[serde(default)]
    pub status: Count,
    #[serde(default)]
    pub control: Count,
}

impl KeyCounts {
    pub fn get(&self, key: FrameKey) -> Count {
        match key {
            FrameKey::Sensor => self.sensor,
            FrameKey::Command => self.command,
            FrameKey::Truth => self.truth,
            FrameKey::Telemetry => self.telemetry,
            FrameKey::Status => self.status,
            FrameKey::Control => self.control,
        }
    }
    fn get_mut(&mut self, key: FrameKey) -> &mut Count {
        match key {
            FrameKey::Sensor => &mut self.sensor,
            FrameKey::Command => &mut self.command,
            FrameKey::Truth => &mut self.truth,
            FrameKey::Telemetry => &mut self.telemetry,
            FrameKey::Status => &mut self.status,
            FrameKey::Control => &mut self.control,
        }
    }
    fn zip(&self, other: &Self, f: impl Fn(Count, Count) -> Count) -> Self {
        let mut out = Self::default();
        for key in FrameKey::ALL {
            *out.get_mut(key) = f(self.get(key), other.get(key));
        }
        out
    }
}

/// What a service put (`sent`) and received since it started, per key: the
/// `traffic` of a plant's load reply.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TrafficCounts {
    #[serde(default)]
    pub sent: KeyCounts,
    #[serde(default)]
    pub received: KeyCounts,
}

impl TrafficCounts {
    pub fn of(&self, direction: Direction) -> &KeyCounts {
        match direction {
            Direction::Sent => &self.sent,
            Direction::Received => &self.received,
        }
    }
    /// What was counted from `before` to these counts (zero for a counter
    /// that went back: another service under the same id).
    pub fn since(&self, before: &Self) -> Self {
        Self {
            sent: self.sent.zip(&before.sent, Count::minus),
            received: self.received.zip(&before.received, Count::minus),
        }
    }
    /// Two services' counts as one.
    pub fn plus(&self, other: &Self) -> Self {
        Self {
            sent: self.sent.zip(&other.sent, Count::plus),
            received: self.received.zip(&other.received, Count::plus),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_add_up_per_key_and_direction() {
        let traffic = Traffic::default();
        traffic.sent(FrameKey::Sensor, 100);
        traffic.sent(FrameKey::Sensor, 120);
        traffic.sent(FrameKey::Truth, 400);
        traffic.received(FrameKey::Command, 60);
        let before = traffic.counts();
        assert_eq!(
            before.sent.sensor,
            Count {
                messages: 2,
                bytes: 220
            }
        );
        assert_eq!(before.of(Direction::Sent).get(FrameKey::Truth).bytes, 400);
        assert_eq!(before.received.command.messages, 1);
        assert_eq!(before.received.sensor, Count::default());
        traffic.sent(FrameKey::Sensor, 80);
        traffic.received(FrameKey::Control, 30);
        let d = traffic.counts().since(&before);
        assert_eq!(
            d.sent.sensor,
            Count {
                messages: 1,
                bytes: 80
            }
        );
        assert_eq!(d.sent.truth, Count::default());
        assert_eq!(d.received.control.bytes, 30);
        // Two services: 3 + 1 sensor frames of 220 + 80 bytes … and back to zero.
        let both = before.plus(&d);
        assert_eq!(
            both.sent.sensor,
            Count {
                messages: 3,
                bytes: 300
            }
        );
        assert_eq!(before.since(&both), TrafficCounts::default());
    }

    #[test]
    fn the_wire_form_names_each_key_and_leaves_out_nothing_it_needs() {
        let mut counts = TrafficCounts::default();
        counts.sent.sensor = Count {
            messages: 5,
            bytes: 500,
        };
        let json = serde_json::to_value(counts).unwrap();
        assert_eq!(json["sent"]["sensor"]["bytes"], 500);
        assert_eq!(json["received"]["control"]["messages"], 0);
        assert_eq!(
            serde_json::from_value::<TrafficCounts>(json).unwrap(),
            counts
        );
        // A reader of an older or smaller writer: missing keys count zero.
        let sparse: TrafficCounts =
            serde_json::from_str(r#"{"sent": {"truth": {"messages": 1, "bytes": 9}}}"#).unwrap();
        assert_eq!(sparse.sent.truth.bytes, 9);
        assert_eq!(sparse.received, KeyCounts::default());
        let names: Vec<_> = FrameKey::ALL.iter().map(|k| k.as_str()).collect();
        assert_eq!(
            names,
            [
                "sensor",
                "command",
                "truth",
                "telemetry",
                "status",
                "control"
            ]
        );
        assert_eq!(
            serde_json::to_value(FrameKey::Telemetry).unwrap(),
            "telemetry"
        );
    }
}
