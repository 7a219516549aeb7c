//! The config's network side in the `network` crate's terms: the bridge's settings, the
//! pipeline's Zenoh endpoints, TLS.

use config::{FlightConfig, TlsConfig};
use network::bridge::{BridgeSettings, Envelope};
use network::{Link, Tls};
use std::time::Duration;

fn tls(t: &Option<TlsConfig>) -> Option<Tls> {
    t.as_ref().map(|t| Tls {
        root_ca: t.root_ca.clone().into(),
        cert: t.cert.clone().into(),
        key: t.key.clone().into(),
    })
}

/// The envelope of `[telemetry.zenoh.envelope]` (`None` without a bridge).
pub fn envelope(cfg: &FlightConfig) -> Option<Envelope> {
    cfg.telemetry.zenoh.as_ref().map(|z| Envelope {
        min_m: z.envelope.min_m,
        max_m: z.envelope.max_m,
        max_speed_m_s: z.envelope.max_speed_m_s,
    })
}

/// The bridge of `[telemetry.zenoh]` (`None` without one).
pub fn bridge_settings(cfg: &FlightConfig) -> Option<BridgeSettings> {
    let z = cfg.telemetry.zenoh.as_ref()?;
    Some(BridgeSettings {
        vehicle: z.vehicle.clone(),
        channels: protocol::topology::telemetry()
            .filter(|(k, _)| z.channels.iter().any(|c| c == k))
            .map(|(_, c)| c)
            .collect(),
        decimation: z.decimation,
        status_period: Duration::from_secs_f64(z.status_period_s),
        poll_period: Duration::from_secs_f64(cfg.pipeline.logger_poll_ms * 1e-3),
        link: Link {
            listen: z.listen.clone(),
            connect: z.connect.clone(),
            tls: tls(&z.tls),
        },
        envelope: envelope(cfg)?,
        last_cycle: cfg.cycles(),
    })
}

/// The flight's Zenoh router (`[pipeline.zenoh]`): where it listens.
pub fn router_link(cfg: &FlightConfig) -> Link {
    let z = &cfg.pipeline.zenoh;
    Link {
        listen: z.listen.clone(),
        connect: Vec::new(),
        tls: tls(&z.tls),
    }
}

/// Where a stage connects to the router: `connect`, or else `listen`.
pub fn stage_link(cfg: &FlightConfig) -> Link {
    let z = &cfg.pipeline.zenoh;
    Link {
        listen: Vec::new(),
        connect: if z.connect.is_empty() {
            z.listen.clone()
        } else {
            z.connect.clone()
        },
        tls: tls(&z.tls),
    }
}

/// The bridge's runner: `[telemetry.zenoh]`'s bridge on the flight's transport.
pub(crate) fn run<X: runtime::transport::Transport>(
    p: &mut runtime::StageProcess,
    x: &X,
    cfg: &FlightConfig,
    _args: &crate::pipeline::StageArgs,
) -> anyhow::Result<runtime::Exit> {
    use anyhow::Context;
    let s =
        bridge_settings(cfg).context("the bridge runs only with a [telemetry.zenoh] section")?;
    Ok(network::bridge::run(p, x, &s)?)
}
