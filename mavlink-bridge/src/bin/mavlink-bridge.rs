//! The MAVLink bridge stage: a PX4 vehicle on a UDP link in plant-sim's place
//! ([`mavlink_bridge::source`] says what it does). This `main` only parses the command line and
//! opens the transport the config names.
//!
//! ```toml
//! [stages.plant]
//! executable = "target/release/mavlink-bridge"
//! args = ["--listen", "127.0.0.1:14540"]
//! [estimator]
//! kind = "truth"
//! ```

use anyhow::{Result, bail};
use clap::Parser;
use config::TransportChoice;
use mavlink_bridge::source::{Options, run};
use protocol::StageId;
use runtime::transport::{Iceoryx2, SocketKind, Sockets};
use runtime::{StageArgs, StageProcess};

#[derive(Parser)]
#[command(about = "MAVLink bridge stage: a PX4 vehicle in plant-sim's place")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
    #[command(flatten)]
    bridge: Options,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let (a, o) = (&args.stage, &args.bridge);
    if a.lockstep {
        bail!("the MAVLink bridge flies a real vehicle: it cannot run in lock-step");
    }
    let cfg = config::FlightConfig::load_for_flight(&a.config, a.duration)?;
    let id = StageId::Plant;
    let mut p = StageProcess::new(id, &a.domain, &cfg.process_options(id, false))?;
    let (out, path) = (a.out.as_deref(), a.config.as_path());
    match cfg.pipeline.transport {
        TransportChoice::Iceoryx2 => {
            let x = Iceoryx2::new(p.node.clone(), &a.domain, cfg.wake())?;
            run(&mut p, &x, o, &cfg, path, out)?
        }
        TransportChoice::Uds => {
            let x = Sockets::new(SocketKind::Unix, &a.domain, cfg.pipeline.fanout)?;
            run(&mut p, &x, o, &cfg, path, out)?
        }
        TransportChoice::Udp => {
            let x = Sockets::new(SocketKind::Udp, &a.domain, cfg.pipeline.fanout)?;
            run(&mut p, &x, o, &cfg, path, out)?
        }
        TransportChoice::Zenoh => bail!(
            "config field `pipeline.transport` = \"zenoh\": the MAVLink bridge runs on \"iceoryx2\", \"uds\" or \"udp\" (it sits beside the vehicle's link; run the other stages remote with `[stages.<key>] remote = true` instead)"
        ),
    };
    Ok(())
}
