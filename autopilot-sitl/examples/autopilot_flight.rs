//! One flight of a real autopilot on our plant: the nominal vehicle of a flight config
//! (default configs/default.toml), the autopilot's whole stack flying its path — ArduCopter in
//! GUIDED through its JSON physics backend, or PX4 in OFFBOARD through simulator_mavlink.
//!
//! ARDUPILOT_SITL_DIR=… cargo run --release -p autopilot-sitl --example autopilot_flight ardupilot [CONFIG]
//! PX4_SITL_DIR=… cargo run --release -p autopilot-sitl --example autopilot_flight px4 [CONFIG]

use analysis::campaign::{Draw, Uncertainty};
use anyhow::Result;
use autopilot_sitl::ardupilot::ArduPilotSitl;
use autopilot_sitl::px4::Px4Sitl;

fn main() -> Result<()> {
    let which = std::env::args().nth(1).unwrap_or_default();
    let path = std::env::args()
        .nth(2)
        .unwrap_or_else(|| "configs/default.toml".into());
    let cfg = config::FlightConfig::load(std::path::Path::new(&path))
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let draw = Draw::nominal(&cfg);
    // instances clear of a campaign's (ArduPilot 20, 21, …; PX4 4, 5, …) and the tests'
    // (ArduPilot 40, 42; PX4 7, 8)
    let (f, start) = match which.as_str() {
        "ardupilot" => (
            ArduPilotSitl::from_env()?.fly_draw(&cfg, &draw, &Uncertainty::default(), 44)?,
            autopilot_sitl::ardupilot::PATH_START_S,
        ),
        "px4" => (
            Px4Sitl::from_env()?.fly_draw(&cfg, &draw, &Uncertainty::default(), 9)?,
            autopilot_sitl::px4::PATH_START_S,
        ),
        other => anyhow::bail!("autopilot {other:?}: allowed ardupilot or px4"),
    };
    if let Ok(p) = std::env::var("CASCADE_DUMP") {
        // the truth of every frame, for comparing flights bit for bit
        let mut out = String::new();
        for r in &f.log.records {
            let p = r.plant.position;
            out += &format!("{:e} {:e} {:e} {:e}\n", r.plant.header.t, p[0], p[1], p[2]);
        }
        std::fs::write(p, out)?;
    }
    if let Some(why) = &f.facts.failure {
        println!("{which} armed but did not fly the path: {why}");
    }
    // the tracking, tilt and thrust of the summary (ArduCopter's estimate is not logged)
    let s = analysis::summary::summarize(&which, &cfg, &f.log);
    println!(
        "{which} on our plant, {path}: tracking error over [{}, {}] s RMS {:.3} m, max {:.3} m; max tilt {:.1} deg, peak thrust {:.1} N",
        s.window_s[0],
        s.window_s[1],
        s.rms_position_error_m,
        s.max_position_error_m,
        s.max_tilt_deg,
        s.peak_thrust_n
    );
    let x = &f.facts;
    println!(
        "{which}'s own estimate against our truth over the window: RMS {:.3} m ({} samples)",
        f.facts.estimate_rms_m(),
        f.facts.estimate_samples
    );
    println!(
        "{which}: {} frames at {} Hz, {:.1} s of physics in {:.1} s of wall clock ({:.1}x real time); in its offboard mode (GUIDED, OFFBOARD) at {:?} s, armed at {:?} s, take-off accepted at {:?} s, the path from {start} s; EKF origin {:?} m NED from home; {} heartbeats, {} position targets",
        x.frames,
        x.frame_rate_hz,
        x.sim_s,
        x.wall_s,
        x.sim_s / x.wall_s,
        x.guided_at_s,
        x.armed_at_s,
        x.takeoff_at_s,
        x.origin_ned_m,
        x.heartbeats,
        x.position_targets
    );
    for t in &x.status_texts {
        println!("  {t}");
    }
    Ok(())
}
