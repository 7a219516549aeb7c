//! The stage registry: every stage of the contract with its wire id, its process (and CLI)
//! name, what it is, the config that adds it and where the supervisor starts it. What each
//! reads and publishes is [`crate::topology::GRAPH`]'s ([`inputs`], [`outputs`]). `StageId`'s
//! names, its wire values, the start order, `cascade stage <name>` and the `Header.stage` line
//! of docs/stages.md all come from this one table; a new stage is one line here (plus its
//! runner in the pipeline's table and its config section).

use crate::Channel;
use crate::topology::GRAPH;

/// When the supervisor starts a stage's process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// In every flight, at this slot (smaller first).
    Always(u8),
    /// At this slot when the config asks for it (the registry names the key).
    WhenConfigured(u8),
    /// At this slot when the config's `[stages.<key>]` names its executable: a stage with no
    /// built-in runner (a user's own, the template's examples).
    External(u8),
    /// Not a process the supervisor starts.
    Never,
}

/// One stage of the registry.
#[derive(Clone, Copy, Debug)]
pub struct StageInfo {
    /// Its wire id (`Header.stage`).
    pub id: StageId,
    /// Its process name, as `cascade stage <name>` takes it and the heartbeats report it.
    pub name: &'static str,
    /// What it is, one line.
    pub about: &'static str,
    /// The config that adds it, for an optional stage (`""` otherwise).
    pub config: &'static str,
    /// Its process settings' section, `[stages.<key>]` (`""`: it has none, and runs with the
    /// defaults).
    pub key: &'static str,
    /// Its place in the cycle's data flow (plant 0 … inner loop 3), for the control chain.
    pub chain: Option<u8>,
    /// When and where in the start order: the readers of a channel start before its
    /// publisher, so no sample of a cycle finds its reader missing, and the plant, whose first
    /// tick starts the flight, starts last.
    pub start: Start,
}

/// The registry: each line makes a [`StageId`] variant (at its wire value, documented by its
/// `about`) and its [`StageInfo`] in [`STAGES`], in wire-id order. A new stage is one line.
macro_rules! registry {
    ($( $id:ident = $wire:literal : $name:literal, $about:literal, config $config:literal,
        key $key:literal, chain $chain:expr, $start:expr; )*) => {
        /// Which stage produced a sample (stored as `u32` in [`crate::Header::stage`], so a
        /// corrupt value can never be an invalid enum). Made with [`STAGES`], from one line per
        /// stage.
        #[repr(u32)]
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum StageId {
            $( #[doc = $about] $id = $wire, )*
        }

        /// The registry, in wire-id order (the index of an entry is its id's wire value).
        pub const STAGES: &[StageInfo] = &[
            $( StageInfo {
                id: StageId::$id,
                name: $name,
                about: $about,
                config: $config,
                key: $key,
                chain: $chain,
                start: $start,
            }, )*
        ];
    };
}

use Start::{Always, External, Never, WhenConfigured};

registry! {
    Unknown = 0: "unknown", "not set", config "", key "", chain None, Never;
    Plant = 1: "plant-sim", "plant simulator (or the driver in its place)",
        config "", key "plant", chain Some(0), Always(9);
    Estimator = 2: "estimator", "state estimator",
        config "", key "estimator", chain Some(1), Always(8);
    OuterLoop = 3: "outer-loop", "position outer loop",
        config "", key "outer_loop", chain Some(2), Always(6);
    InnerLoop = 4: "inner-loop", "attitude inner loop",
        config "", key "inner_loop", chain Some(3), Always(5);
    Logger = 5: "logger", "flight logger", config "", key "logger", chain None, Always(0);
    Supervisor = 6: "supervisor", "supervisor", config "", key "", chain None, Never;
    Fanout = 7: "fanout", "extra state-channel subscribers (the bench's fan-out)",
        config "pipeline.fanout", key "", chain None, WhenConfigured(3);
    Camera = 8: "camera", "the bench's camera: image-like frames on a side channel",
        config "pipeline.payload_bytes", key "", chain None, WhenConfigured(2);
    Vision = 9: "vision", "the bench's vision front-end, woken by each camera frame",
        config "pipeline.payload_bytes", key "", chain None, WhenConfigured(1);
    Bridge = 10: "bridge", "the Zenoh bridge: telemetry out, validated references in",
        config "telemetry.zenoh", key "bridge", chain None, WhenConfigured(7);
    Monitor = 11: "monitor", "the envelope monitor, an example stage (cascade/examples/envelope_monitor)",
        config "stages.monitor.executable", key "monitor", chain None, External(4);
}

impl Default for StageId {
    /// Not set.
    fn default() -> Self {
        StageId::Unknown
    }
}

impl StageId {
    /// All stages that publish heartbeats, in start order of the supervisor.
    pub const PROCESSES: [StageId; 5] = crate::topology::PROCESSES;

    /// The wire value.
    pub const fn wire(self) -> u32 {
        self as u32
    }
}

impl StageId {
    /// Its registry entry.
    pub fn info(self) -> &'static StageInfo {
        &STAGES[self as usize]
    }

    /// The stage of wire value `v`, if there is one.
    pub fn from_wire(v: u32) -> Option<StageId> {
        STAGES.get(v as usize).map(|s| s.id)
    }

    /// The stage whose process is named `name`.
    pub fn from_name(name: &str) -> Option<StageId> {
        STAGES.iter().find(|s| s.name == name).map(|s| s.id)
    }

    /// Process name.
    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// Position in the data flow of a cycle (plant 0 … inner loop 3); `None` off the cycle.
    pub fn chain_index(self) -> Option<usize> {
        self.info().chain.map(usize::from)
    }
}

/// The built-in stage processes, by name (`cascade stage <name>`).
pub fn process_names() -> impl Iterator<Item = &'static str> {
    STAGES
        .iter()
        .filter(|s| matches!(s.start, Always(_) | WhenConfigured(_)))
        .map(|s| s.name)
}

/// The processes of a flight in the supervisor's start order: every `Always` stage, and each
/// optional one for which `configured` says its config asks for it.
pub fn start_order(configured: impl Fn(StageId) -> bool) -> Vec<StageId> {
    let mut v: Vec<(u8, StageId)> = STAGES
        .iter()
        .filter_map(|s| match s.start {
            Always(slot) => Some((slot, s.id)),
            WhenConfigured(slot) | External(slot) if configured(s.id) => Some((slot, s.id)),
            _ => None,
        })
        .collect();
    v.sort_unstable_by_key(|&(slot, _)| slot);
    v.into_iter().map(|(_, id)| id).collect()
}

/// The channels `id` reads.
pub fn inputs(id: StageId) -> impl Iterator<Item = Channel> {
    GRAPH
        .iter()
        .filter(move |e| e.readers.iter().any(|r| r.stage == id))
        .map(|e| e.channel)
}

/// The channels `id` publishes (the heartbeats: every stage).
pub fn outputs(id: StageId) -> impl Iterator<Item = Channel> {
    GRAPH
        .iter()
        .filter(move |e| e.publisher.is_none_or(|p| p == id))
        .map(|e| e.channel)
}

/// The `[stages.<key>]` sections there are.
pub fn config_keys() -> impl Iterator<Item = &'static str> {
    STAGES.iter().map(|s| s.key).filter(|k| !k.is_empty())
}

/// `Header.stage`'s meaning, from the registry (docs/stages.md).
pub fn wire_values_doc() -> &'static str {
    static DOC: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
        let ids: Vec<String> = STAGES
            .iter()
            .skip(1)
            .map(|s| format!("{} {}", s.id.wire(), s.name))
            .collect();
        format!("producer, `StageId` wire value ({})", ids.join(", "))
    });
    &DOC
}

#[cfg(test)]
mod tests {
    use super::*;
    use StageId::*;

    #[test]
    fn each_entry_sits_at_its_wire_value_with_a_distinct_name_and_slot() {
        for (i, s) in STAGES.iter().enumerate() {
            assert_eq!(s.id.wire() as usize, i, "{}", s.name);
            assert_eq!(StageId::from_wire(i as u32), Some(s.id));
            assert_eq!(StageId::from_name(s.name), Some(s.id));
            for t in &STAGES[i + 1..] {
                assert_ne!(s.name, t.name);
                let slot = |x: &StageInfo| match x.start {
                    Always(n) | WhenConfigured(n) | External(n) => Some(n),
                    Never => None,
                };
                assert!(
                    slot(s).is_none() || slot(s) != slot(t),
                    "{} {}",
                    s.name,
                    t.name
                );
            }
            // an optional stage names what adds it
            assert_eq!(
                matches!(s.start, WhenConfigured(_) | External(_)),
                !s.config.is_empty()
            );
            // an external one is added by its own section
            if let External(_) = s.start {
                assert_eq!(s.config, format!("stages.{}.executable", s.key));
            }
        }
        assert_eq!(StageId::from_wire(STAGES.len() as u32), None);
    }

    #[test]
    fn the_control_chain_is_the_cycle_in_order() {
        let chain: Vec<StageId> = (0..4)
            .map(|i| STAGES.iter().find(|s| s.chain == Some(i)).unwrap().id)
            .collect();
        assert_eq!(chain, [Plant, Estimator, OuterLoop, InnerLoop]);
    }

    #[test]
    fn every_stage_a_flight_starts_reads_or_publishes_a_channel() {
        for id in start_order(|_| true) {
            assert!(
                inputs(id).chain(outputs(id)).next().is_some(),
                "{}",
                id.name()
            );
        }
        assert!(inputs(InnerLoop).any(|c| c == Channel::Setpoint));
        assert!(outputs(InnerLoop).any(|c| c == Channel::Command));
        assert!(!outputs(Logger).any(|c| c == Channel::Command));
    }
}
