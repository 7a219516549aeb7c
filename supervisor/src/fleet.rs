//! A fleet: `cascade fly` of a config with a `[fleet]` table flies N vehicles at once on this
//! machine, each a whole pipeline in its own domain under its own name, each with a Zenoh
//! bridge that connects to the fleet's ground station (`cascade ground --listen <ground>`).
//!
//! ```toml
//! [fleet]
//! config = "default.toml"            # every vehicle's flight, relative to this file
//! vehicles = ["alpha", "bravo"]      # names: their keys cascade/<name>/…
//! spacing_m = 12.0                   # vehicle i flies its path shifted by i × spacing in x
//! ground = "tcp/127.0.0.1:7447"      # the bridges connect here
//! ```

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The `[fleet]` table, if `path` has one.
pub fn fleet_table(path: &Path) -> Result<Option<toml_edit::Table>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let doc: toml_edit::DocumentMut = text
        .parse()
        .with_context(|| format!("{}: not valid TOML", path.display()))?;
    Ok(doc.get("fleet").and_then(|f| f.as_table()).cloned())
}

/// One vehicle of the fleet.
struct Member {
    name: String,
    out: PathBuf,
    child: Child,
}

fn shift(doc: &mut toml_edit::DocumentMut, path: &[&str], dx: f64) {
    let mut item = doc.as_item_mut();
    for k in path {
        match item.get_mut(k) {
            Some(i) => item = i,
            None => return,
        }
    }
    if let Some(a) = item.as_array_mut()
        && let Some(x) = a
            .get(0)
            .and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64)))
    {
        a.replace(0, x + dx);
    }
}

/// Flies the fleet of `path` (its `[fleet]` table is `fleet`): every vehicle's files in
/// `out/<name>/`, its supervisor's output in `out/<name>/fly.log`.
pub fn fly_fleet(
    path: &Path,
    fleet: &toml_edit::Table,
    duration: Option<f64>,
    out: &Path,
) -> Result<()> {
    let field = |k: &str| {
        fleet
            .get(k)
            .with_context(|| format!("config field `fleet.{k}` is missing"))
    };
    let base = field("config")?
        .as_str()
        .context("config field `fleet.config`: a file name")?;
    let base = path.parent().unwrap_or(Path::new(".")).join(base);
    let names: Vec<String> = field("vehicles")?
        .as_array()
        .context("config field `fleet.vehicles`: a list of names")?
        .iter()
        .map(|v| v.as_str().map(str::to_string))
        .collect::<Option<_>>()
        .context("config field `fleet.vehicles`: names are strings")?;
    if names.is_empty() || names.len() > 16 {
        bail!(
            "config field `fleet.vehicles`: {} names; allowed 1 to 16",
            names.len()
        );
    }
    for (i, n) in names.iter().enumerate() {
        if !network::bridge::valid_vehicle_name(n) {
            bail!("config field `fleet.vehicles[{i}]` = {n:?}: 1 to 64 of A-Z a-z 0-9 _ -");
        }
        if names[..i].contains(n) {
            bail!("config field `fleet.vehicles[{i}]` = {n:?}: named twice");
        }
    }
    let spacing = fleet
        .get("spacing_m")
        .and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64)))
        .unwrap_or(0.0);
    if !spacing.is_finite() || spacing.abs() > 1000.0 {
        bail!("config field `fleet.spacing_m` = {spacing}: allowed range [-1000, 1000] m");
    }
    let ground = field("ground")?
        .as_str()
        .context("config field `fleet.ground`: an endpoint like \"tcp/127.0.0.1:7447\"")?
        .to_string();
    let text = std::fs::read_to_string(&base)
        .with_context(|| format!("cannot read {} (fleet.config)", base.display()))?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let exe = std::env::current_exe().context("cannot find the cascade executable")?;
    let mut members = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let mut doc: toml_edit::DocumentMut = text
            .parse()
            .with_context(|| format!("{}: not valid TOML", base.display()))?;
        // the vehicle's bridge: its name, and it calls the ground station (it listens on
        // nothing, so N vehicles need no ports)
        doc["telemetry"]["zenoh"]["vehicle"] = toml_edit::value(name.as_str());
        doc["telemetry"]["zenoh"]["listen"] = toml_edit::value(toml_edit::Array::new());
        let mut c = toml_edit::Array::new();
        c.push(ground.as_str());
        doc["telemetry"]["zenoh"]["connect"] = toml_edit::value(c);
        // the envelope moves with the path: written out when the base leaves it default
        if doc["telemetry"]["zenoh"].get("envelope").is_none() {
            let e = config::EnvelopeConfig::default();
            let arr = |v: [f64; 3]| toml_edit::value(toml_edit::Array::from_iter(v));
            doc["telemetry"]["zenoh"]["envelope"]["min_m"] = arr(e.min_m);
            doc["telemetry"]["zenoh"]["envelope"]["max_m"] = arr(e.max_m);
            doc["telemetry"]["zenoh"]["envelope"]["max_speed_m_s"] =
                toml_edit::value(e.max_speed_m_s);
        }
        let dx = spacing * i as f64;
        for p in [
            &["plant", "initial", "position_m"][..],
            &["trajectory", "center_m"],
            &["telemetry", "zenoh", "envelope", "min_m"],
            &["telemetry", "zenoh", "envelope", "max_m"],
        ] {
            shift(&mut doc, p, dx);
        }
        let dir = out.join(name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let cfg_path = dir.join("vehicle.toml");
        std::fs::write(&cfg_path, doc.to_string())
            .with_context(|| format!("cannot write {}", cfg_path.display()))?;
        // the same checks as a single flight, before anything starts
        config::FlightConfig::load_for_flight(&cfg_path, duration)
            .with_context(|| format!("vehicle {name} ({})", cfg_path.display()))?;
        let log = std::fs::File::create(dir.join("fly.log"))?;
        let mut cmd = Command::new(&exe);
        cmd.arg("fly")
            .arg("--config")
            .arg(&cfg_path)
            .arg("--out")
            .arg(&dir);
        if let Some(d) = duration {
            cmd.arg("--duration").arg(d.to_string());
        }
        let child = cmd
            .stdout(log.try_clone()?)
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start vehicle {name}"))?;
        eprintln!(
            "fleet: {name} flying (pid {}), path shifted {dx} m in x, its bridge calls {ground}; log {}",
            child.id(),
            dir.join("fly.log").display()
        );
        members.push(Member {
            name: name.clone(),
            out: dir,
            child,
        });
    }
    println!(
        "{:<10} {:>8} {:>14} {:>12} {:>12} {:>10}",
        "vehicle", "result", "rms error mm", "e2e p50 us", "e2e p99 us", "failsafe"
    );
    let mut failed = 0;
    for mut m in members {
        let st = m.child.wait()?;
        let s: Option<serde_json::Value> = std::fs::read(m.out.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let num = |f: &dyn Fn(&serde_json::Value) -> Option<f64>| {
            s.as_ref()
                .and_then(f)
                .map_or("-".to_string(), |x| format!("{x:.1}"))
        };
        println!(
            "{:<10} {:>8} {:>14} {:>12} {:>12} {:>10}",
            m.name,
            if st.success() { "flew" } else { "FAILED" },
            num(&|s| s["rms_position_error_m"].as_f64().map(|x| x * 1e3)),
            num(&|s| s["pipeline"]["latency_us"]["p50"].as_f64()),
            num(&|s| s["pipeline"]["latency_us"]["p99"].as_f64()),
            s.as_ref()
                .map_or("-".to_string(), |s| if s["failsafe"].is_null() {
                    "no".into()
                } else {
                    "YES".into()
                }),
        );
        if !st.success() {
            failed += 1;
        }
    }
    if failed > 0 {
        bail!("{failed} vehicle(s) of the fleet failed: see their fly.log");
    }
    Ok(())
}
