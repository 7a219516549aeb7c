//! What the two ground stations ([`crate::ardupilot`], [`crate::px4`]) do alike: the
//! messages both take the same way, the autopilot's estimate held against our truth, and our
//! reference as a position target from the autopilot's EKF origin.

use crate::ardupilot::Facts;
use mavlink::common::MavMessage;
use mavlink_bridge::frames::ned_enu;
use mavlink_bridge::setpoint::{PositionTarget, ned_of_geodetic, position_target};
use nalgebra::Vector3;
use outer_loop::trajectory::Trajectory;

/// ArduCopter's and PX4's STATUSTEXTs kept, the last ones.
const STATUS_TEXTS: usize = 20;

/// What a ground station heard that both autopilots send alike.
#[derive(Default)]
pub(crate) struct Heard {
    /// The EKF origin (GPS_GLOBAL_ORIGIN): latitude, longitude (deg), altitude (m).
    pub origin: Option<[f64; 3]>,
    /// The latest LOCAL_POSITION_NED not yet compared, m.
    local: Option<[f64; 3]>,
}

impl Heard {
    /// Takes `m`, heard at `t`, if it is GPS_GLOBAL_ORIGIN, LOCAL_POSITION_NED or STATUSTEXT
    /// (kept in `facts`); false for any other message.
    pub fn take(&mut self, m: &MavMessage, t: f64, facts: &mut Facts) -> bool {
        match m {
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                self.origin = Some([
                    f64::from(o.latitude) * 1e-7,
                    f64::from(o.longitude) * 1e-7,
                    f64::from(o.altitude) * 1e-3,
                ]);
            }
            MavMessage::LOCAL_POSITION_NED(l) => {
                self.local = Some([f64::from(l.x), f64::from(l.y), f64::from(l.z)]);
            }
            MavMessage::STATUSTEXT(s) => {
                let text = String::from_utf8_lossy(&s.text[..]);
                if facts.status_texts.len() == STATUS_TEXTS {
                    facts.status_texts.pop_front();
                }
                facts
                    .status_texts
                    .push_back(format!("{t:.1} s: {}", text.trim_end_matches('\0')));
            }
            _ => return false,
        }
        true
    }

    /// Holds the autopilot's latest estimate (from its origin, our world's origin at `home`)
    /// against the truth it was made on — the previous frame's, `prev` (time, position) — when
    /// that frame is in `window` of the path's clock, which starts at `path_start_s`.
    pub fn compare(
        &mut self,
        home: [f64; 3],
        prev: Option<(f64, [f64; 3])>,
        window: [f64; 2],
        path_start_s: f64,
        facts: &mut Facts,
    ) {
        if let (Some(l), Some(o), Some((tp, p))) = (self.local.take(), self.origin, prev)
            && (window[0]..=window[1]).contains(&(tp - path_start_s))
        {
            let o = Vector3::from(ned_of_geodetic(home, o));
            let ekf = ned_enu(&(Vector3::from(l) + o));
            facts.estimate_error_sq_m2 += (ekf - Vector3::from(p)).norm_squared();
            facts.estimate_samples += 1;
        }
    }
}

/// Our reference at path time `tau` (held at its start before it) as a position target in
/// the autopilot's LOCAL_NED, which is from its EKF origin, `origin_ned` m NED from home.
pub(crate) fn target(
    trajectory: &Trajectory,
    tau: f64,
    yaw: f64,
    origin_ned: &Vector3<f64>,
) -> PositionTarget {
    let r = trajectory.sample(tau.max(0.0), yaw);
    let mut t = position_target(&[r.pos[0], r.pos[1], r.pos[2]], r.yaw[0]);
    for (p, o) in t.position.iter_mut().zip(origin_ned.iter()) {
        *p -= o;
    }
    t
}
