//! A ground station: every vehicle seen on Zenoh (`cascade/*/status`, `cascade/*/state`) with
//! its state, health and failsafe, and references sent to one of them. `cascade ground` is its
//! command line; this is the library, so a user's own station starts from it.

use crate::codec::{decode, type_name};
use crate::link::{Link, Mode};
use crate::{NetError, zerr};
use protocol::{Plain, ReferenceCommand, StateEstimate};
use std::collections::BTreeMap;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::RingChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

/// The config field of the ground station's endpoints (in error messages).
pub const FIELD: &str = "ground";

/// What the station knows of one vehicle.
#[derive(Clone, Debug, Default)]
pub struct Vehicle {
    /// The newest status document.
    pub status: Option<serde_json::Value>,
    /// The newest state.
    pub state: Option<StateEstimate>,
    /// States received.
    pub states: u64,
    /// States missing between those received, from the sequence numbers and the decimation
    /// (the difference between consecutive ones, taken as the first one seen).
    pub gaps: u64,
    /// Sequence number of the first and the newest state.
    pub first_sequence: Option<u64>,
    /// Newest sequence number.
    pub last_sequence: Option<u64>,
    /// Sequence step between published states (the bridge's decimation), once seen.
    pub step: Option<u64>,
    /// Samples on its keys this station could not read (another type or size).
    pub unreadable: u64,
}

/// A ground station's session and what it has seen.
pub struct Ground {
    session: zenoh::Session,
    states: Subscriber<RingChannelHandler<Sample>>,
    statuses: Subscriber<RingChannelHandler<Sample>>,
    /// The vehicles seen, by name.
    pub vehicles: BTreeMap<String, Vehicle>,
}

/// The vehicle name of `cascade/<vehicle>/<suffix>`.
fn vehicle_of(key: &str) -> Option<&str> {
    key.strip_prefix("cascade/")?.split('/').next()
}

impl Ground {
    /// Opens a peer session on `link` and subscribes to every vehicle's state and status.
    pub fn open(link: &Link) -> Result<Self, NetError> {
        let session = link.open(FIELD, Mode::Peer)?;
        let sub = |k: &str| {
            session
                .declare_subscriber(k.to_string())
                .with(zenoh::handlers::RingChannel::new(4096))
                .wait()
                .map_err(|e| zerr(&format!("cannot subscribe to {k}"), e))
        };
        let states = sub("cascade/*/state")?;
        let statuses = sub("cascade/*/status")?;
        Ok(Self {
            session,
            states,
            statuses,
            vehicles: BTreeMap::new(),
        })
    }

    /// Takes everything that arrived.
    pub fn poll(&mut self) {
        while let Ok(Some(s)) = self.states.try_recv() {
            let Some(name) = vehicle_of(s.key_expr().as_str()) else {
                continue;
            };
            let v = self.vehicles.entry(name.to_string()).or_default();
            let bytes = s.payload().to_bytes();
            match decode::<StateEstimate>(&s.encoding().to_string(), &bytes) {
                Ok(st) => {
                    let seq = st.header.sequence;
                    if let Some(last) = v.last_sequence {
                        let d = seq.saturating_sub(last);
                        let step = *v.step.get_or_insert(d.max(1));
                        if d > step {
                            v.gaps += d / step - 1;
                        }
                    }
                    v.first_sequence.get_or_insert(seq);
                    v.last_sequence = Some(seq);
                    v.states += 1;
                    v.state = Some(st);
                }
                Err(_) => v.unreadable += 1,
            }
        }
        while let Ok(Some(s)) = self.statuses.try_recv() {
            let Some(name) = vehicle_of(s.key_expr().as_str()) else {
                continue;
            };
            let v = self.vehicles.entry(name.to_string()).or_default();
            match serde_json::from_slice(&s.payload().to_bytes()) {
                Ok(doc) => v.status = Some(doc),
                Err(_) => v.unreadable += 1,
            }
        }
    }

    /// Sends `r` to `vehicle`'s bridge.
    pub fn send_reference(&self, vehicle: &str, r: &ReferenceCommand) -> Result<(), NetError> {
        self.send_raw(vehicle, type_name::<ReferenceCommand>(), r.as_bytes())
    }

    /// Sends any bytes with any encoding to `vehicle`'s reference key (what a faulty or
    /// hostile sender would: the bridge must refuse it).
    pub fn send_raw(&self, vehicle: &str, encoding: &str, bytes: &[u8]) -> Result<(), NetError> {
        self.put(&crate::bridge::key(vehicle, "reference"), encoding, bytes)
    }

    /// Puts any bytes with any encoding on any key (a spoofer's telemetry, in tests).
    pub fn put(&self, key: &str, encoding: &str, bytes: &[u8]) -> Result<(), NetError> {
        let k = key;
        self.session
            .put(k, bytes)
            .encoding(Encoding::from(encoding))
            // a reference is never dropped on the way out (Zenoh's default for puts is to
            // drop under congestion): the bridge accounts for every one that arrives
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| zerr(&format!("cannot send to {k}"), e))
    }
}
