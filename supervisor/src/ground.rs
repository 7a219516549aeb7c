//! `cascade ground`: a ground station on Zenoh. Lists every vehicle it sees (state, health,
//! failsafe, what its bridge refused) and sends one of them a new reference.

use anyhow::{Context, Result, bail};
use network::Link;
use network::ground::{Ground, Vehicle};
use protocol::ReferenceCommand;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What `cascade ground` was asked.
pub struct Request {
    /// Endpoints and TLS.
    pub link: Link,
    /// How long to watch, s (`None`: until Ctrl-C).
    pub watch_s: Option<f64>,
    /// Table refreshes per second.
    pub hz: f64,
    /// A reference to send: vehicle, position, yaw, speed, after how many seconds.
    pub send: Option<(String, [f64; 3], f64, f64, f64)>,
    /// A malformed reference to send instead (checks that the bridge refuses it).
    pub invalid: Option<Invalid>,
    /// Where to write what was seen (JSON).
    pub report: Option<PathBuf>,
}

/// A malformed reference, as a faulty or hostile sender would send it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Invalid {
    /// The bytes of a reference under another type name.
    WrongType,
    /// One byte short.
    Short,
    /// A NaN coordinate.
    Nan,
    /// A point outside any sane envelope (1 km up).
    Outside,
}

fn row(name: &str, v: &Vehicle) -> String {
    let st = v.status.as_ref();
    let num = |k: &str| st.and_then(|s| s.get(k)).and_then(|x| x.as_f64());
    let t = num("t").unwrap_or(f64::NAN);
    let p = v.state.map(|s| s.position).unwrap_or([f64::NAN; 3]);
    let pd: Vec<f64> = st
        .and_then(|s| s.get("position_d"))
        .and_then(|x| x.as_array())
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_else(|| vec![f64::NAN; 3]);
    let err = (0..3).map(|i| (pd[i] - p[i]).powi(2)).sum::<f64>().sqrt();
    let failsafe = st
        .and_then(|s| s.get("failsafe"))
        .and_then(|x| x.as_bool())
        .map_or("?", |f| if f { "FAILSAFE" } else { "ok" });
    let stages = st.and_then(|s| s.get("stages")).and_then(|x| x.as_object());
    let running = stages.map_or(0, |m| {
        m.values()
            .filter(|h| {
                h.get("state").and_then(|x| x.as_str()) == Some("running")
                    && h.get("age_s")
                        .and_then(|x| x.as_f64())
                        .is_some_and(|a| a < 1.0)
            })
            .count()
    });
    let total = stages.map_or(0, |m| m.len());
    let refused: u64 = st
        .and_then(|s| s.get("refused"))
        .and_then(|x| x.as_object())
        .map_or(0, |m| m.values().filter_map(|x| x.as_u64()).sum());
    format!(
        "{name:<12} {t:>8.2} {:>7.2} {:>7.2} {:>7.2} {err:>8.3} {failsafe:>9} {running:>3}/{total:<3} {:>8} {:>5} {refused:>8}",
        p[0], p[1], p[2], v.states, v.gaps
    )
}

fn table(g: &Ground) -> String {
    let mut s = format!(
        "{:<12} {:>8} {:>7} {:>7} {:>7} {:>8} {:>9} {:>7} {:>8} {:>5} {:>8}\n",
        "vehicle",
        "t s",
        "x m",
        "y m",
        "z m",
        "|e| m",
        "failsafe",
        "stages",
        "states",
        "gaps",
        "refused"
    );
    for (name, v) in &g.vehicles {
        s.push_str(&row(name, v));
        s.push('\n');
    }
    if g.vehicles.is_empty() {
        s.push_str("(no vehicle seen yet)\n");
    }
    s
}

fn report(g: &Ground) -> serde_json::Value {
    let vehicles: serde_json::Map<String, serde_json::Value> = g
        .vehicles
        .iter()
        .map(|(name, v)| {
            (
                name.clone(),
                serde_json::json!({
                    "states": v.states,
                    "gaps": v.gaps,
                    "first_sequence": v.first_sequence,
                    "last_sequence": v.last_sequence,
                    "sequence_step": v.step,
                    "unreadable": v.unreadable,
                    "position": v.state.map(|s| s.position),
                    "t": v.state.map(|s| s.header.t),
                    "status": v.status,
                }),
            )
        })
        .collect();
    serde_json::json!({ "vehicles": vehicles })
}

/// Runs the station.
pub fn ground(r: &Request) -> Result<()> {
    if !(r.hz > 0.0 && r.hz <= 100.0) {
        bail!("--hz = {}: allowed range (0, 100]", r.hz);
    }
    let mut g = Ground::open(&r.link)?;
    eprintln!(
        "ground: listening on {:?}, connecting to {:?}{}",
        r.link.listen,
        r.link.connect,
        if r.link.tls.is_some() {
            " (mutual TLS)"
        } else {
            " (loopback only)"
        }
    );
    let t0 = Instant::now();
    let mut sent = r.send.is_none();
    let period = Duration::from_secs_f64(1.0 / r.hz);
    let mut next_print = t0;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        g.poll();
        let now = t0.elapsed().as_secs_f64();
        if !sent
            && let Some((vehicle, pos, yaw, speed, after)) = &r.send
            && now >= *after
        {
            let cmd = ReferenceCommand {
                position: *pos,
                yaw: *yaw,
                speed_m_s: *speed,
                ..Default::default()
            };
            match r.invalid {
                None => g.send_reference(vehicle, &cmd)?,
                Some(kind) => send_invalid(&g, vehicle, cmd, kind)?,
            }
            // 0 asks for the envelope's speed, which the vehicle knows and the station does not
            let at = if *speed == 0.0 {
                "at the vehicle's envelope speed".to_string()
            } else {
                format!("at {speed} m/s")
            };
            eprintln!(
                "ground: t = {now:.2} s: sent {} to {vehicle}: {pos:?} {at}",
                r.invalid.map_or("a reference".to_string(), |k| format!(
                    "an invalid reference ({k:?})"
                ))
            );
            sent = true;
        }
        if Instant::now() >= next_print {
            next_print += period;
            print!("{}", table(&g));
            println!();
        }
        // without --for it runs until Ctrl-C
        if r.watch_s.is_some_and(|w| now >= w) {
            break;
        }
    }
    print!("{}", table(&g));
    if let Some(path) = &r.report {
        std::fs::write(path, serde_json::to_string_pretty(&report(&g))?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

fn send_invalid(g: &Ground, vehicle: &str, mut cmd: ReferenceCommand, kind: Invalid) -> Result<()> {
    use protocol::Plain;
    let name = network::codec::type_name::<ReferenceCommand>();
    match kind {
        Invalid::WrongType => g.send_raw(vehicle, "cascade.StateEstimate.v6", cmd.as_bytes())?,
        Invalid::Short => {
            let b = cmd.as_bytes();
            g.send_raw(vehicle, name, &b[..b.len() - 1])?
        }
        Invalid::Nan => {
            cmd.position[0] = f64::NAN;
            g.send_raw(vehicle, name, cmd.as_bytes())?
        }
        Invalid::Outside => {
            cmd.position[2] = 1000.0;
            g.send_raw(vehicle, name, cmd.as_bytes())?
        }
    }
    Ok(())
}
