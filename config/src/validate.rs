//! Range and consistency checks: each failure names the field, the value and what is allowed.

use crate::{ConfigError, FlightConfig, GainPair, PlantModel, TrajectoryConfig, VehicleKind};
use outer_loop::{Airframe, LAWS, LawEntry, law_named};
use vehicle::RotorLayout;

/// The longest flight with a set duration, s (longer: `inf`, until stopped).
const MAX_DURATION_S: f64 = 3600.0;

type R = Result<(), ConfigError>;

/// `lo < v <= hi` (or `lo <= v` when `closed_low`).
fn range(field: &str, v: f64, lo: f64, hi: f64, closed_low: bool) -> R {
    let ok = v.is_finite() && (if closed_low { v >= lo } else { v > lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        let open = if closed_low { '[' } else { '(' };
        Err(ConfigError::invalid(
            field,
            v,
            format!("allowed range {open}{lo}, {hi}]"),
        ))
    }
}

fn finite(field: &str, v: &[f64]) -> R {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(ConfigError::invalid(
            format!("{field}[{i}]"),
            v[i],
            "must be a finite number",
        )),
    }
}

/// K_i with K_p, K_v: finite, and the third-order error dynamics
/// e⃛ = −K_v ë − K_p ė − K_i e stable.
fn integral(field: &str, g: &GainPair, ki: &nalgebra::Matrix3<f64>) -> R {
    finite(&format!("{field}.ki"), ki.as_slice())?;
    let pd = g.pd();
    let mut a = nalgebra::SMatrix::<f64, 9, 9>::zeros();
    let i3 = nalgebra::Matrix3::identity();
    a.fixed_view_mut::<3, 3>(0, 3).copy_from(&i3);
    a.fixed_view_mut::<3, 3>(3, 6).copy_from(&i3);
    a.fixed_view_mut::<3, 3>(6, 0).copy_from(&(-ki));
    a.fixed_view_mut::<3, 3>(6, 3).copy_from(&(-pd.kp));
    a.fixed_view_mut::<3, 3>(6, 6).copy_from(&(-pd.kv));
    let largest = nalgebra::Schur::try_new(a, f64::EPSILON, 100_000)
        .map(|s| {
            s.complex_eigenvalues()
                .iter()
                .map(|c| c.re)
                .fold(f64::NEG_INFINITY, f64::max)
        })
        .unwrap_or(f64::NAN);
    if largest < 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            format!("{field}.ki"),
            format!("{:?}", ki.as_slice()),
            format!(
                "with kp and kv the error dynamics e''' = -Kv e'' - Kp e' - Ki e must be stable (per axis 0 < ki < kp kv); largest Re = {largest:.4}"
            ),
        ))
    }
}

fn gains(field: &str, g: &GainPair) -> R {
    let Some(pd) = g.resolved else {
        return Err(ConfigError::invalid(
            field,
            "unresolved",
            "gains must be resolved before validation",
        ));
    };
    finite(&format!("{field}.kp"), pd.kp.as_slice())?;
    finite(&format!("{field}.kv"), pd.kv.as_slice())?;
    let a = pd.spectral_abscissa();
    if a < 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            format!("kp = {:?}, kv = {:?}", pd.kp.as_slice(), pd.kv.as_slice()),
            format!(
                "the error dynamics ë = −Kp e − Kv ė must be stable (all poles Re < 0); largest Re = {a:.4})"
            ),
        ))
    }
}

impl FlightConfig {
    /// Checks every value against its allowed range and the sections against each other.
    pub fn validate(&self) -> R {
        self.validate_vehicle()?;
        self.validate_plant_and_controller()?;
        self.validate_run_and_stages()?;
        self.validate_pipeline_and_failsafe()?;
        self.validate_telemetry()?;
        self.validate_value_limits()?;
        self.validate_sensors()?;
        self.validate_estimator()?;
        self.trajectory.validate()
    }

    /// `[vehicle]`: mass, drag, inertia, rotors and their layout, against the law.
    fn validate_vehicle(&self) -> R {
        let v = &self.vehicle;
        range("vehicle.mass_kg", v.mass_kg, 0.0, 1000.0, false)?;
        range(
            "vehicle.linear_drag_n_s_m",
            v.linear_drag_n_s_m,
            0.0,
            1000.0,
            true,
        )?;
        let law = self.outer_law()?;
        if v.linear_drag_n_s_m != 0.0 && !law.models_drag {
            return Err(ConfigError::invalid(
                "vehicle.linear_drag_n_s_m",
                v.linear_drag_n_s_m,
                format!(
                    "controller.outer = \"{}\" does not model drag: 0 (the laws that do: {})",
                    law.name,
                    names(|l| l.models_drag)
                ),
            ));
        }
        range("vehicle.gravity_m_s2", v.gravity_m_s2, 0.0, 100.0, false)?;
        for (i, x) in v.inertia_kg_m2.iter().enumerate() {
            range(
                &format!("vehicle.inertia_kg_m2[{i}]"),
                *x,
                0.0,
                100.0,
                false,
            )?;
        }
        range("vehicle.arm_length_m", v.arm_length_m, 0.0, 20.0, false)?;
        let rotors = self.vehicle_params().rotors;
        range(
            "vehicle.rotors.thrust_coefficient",
            rotors.thrust_coefficient,
            0.0,
            1.0,
            false,
        )?;
        range(
            "vehicle.rotors.moment_coefficient",
            rotors.moment_coefficient,
            0.0,
            1.0,
            false,
        )?;
        range(
            "vehicle.rotors.speed_max_rad_s",
            rotors.speed_max_rad_s,
            0.0,
            1e5,
            false,
        )?;
        range(
            "vehicle.rotors.speed_min_rad_s",
            rotors.speed_min_rad_s,
            0.0,
            rotors.speed_max_rad_s,
            true,
        )?;
        range(
            "vehicle.rotors.time_constant_s",
            rotors.time_constant_s,
            0.0,
            1.0,
            true,
        )?;
        range("vehicle.rotors.tilt_deg", rotors.tilt_deg, 0.0, 60.0, true)?;
        let layout_ok = match v.kind {
            VehicleKind::Quadrotor => {
                matches!(rotors.layout, RotorLayout::QuadPlus | RotorLayout::QuadX)
            }
            VehicleKind::Octorotor => matches!(
                rotors.layout,
                RotorLayout::OctoFlat | RotorLayout::OctoTilted
            ),
        };
        if !layout_ok {
            return Err(ConfigError::invalid(
                "vehicle.rotors.layout",
                format!("{:?}", rotors.layout),
                format!(
                    "a {:?} takes quad_plus or quad_x; an octorotor octo_flat or octo_tilted",
                    v.kind
                ),
            ));
        }

        Ok(())
    }

    /// `[plant]`, `[controller]` and `[gains]`: step, rate, the law for the airframe, limits, gains.
    fn validate_plant_and_controller(&self) -> R {
        let v = &self.vehicle;
        let law = self.outer_law()?;
        let rotors = self.vehicle_params().rotors;
        let p = &self.plant;
        range("plant.step_s", p.step_s, 1e-6, 1e-2, true)?;
        finite("plant.initial.position_m", &p.initial.position_m)?;
        finite("plant.initial.velocity_m_s", &p.initial.velocity_m_s)?;
        finite("plant.initial.euler_rad", &p.initial.euler_rad)?;
        finite(
            "plant.initial.euler_rates_rad_s",
            &p.initial.euler_rates_rad_s,
        )?;

        let c = &self.controller;
        range("controller.rate_hz", c.rate_hz, 0.0, 100_000.0, false)?;
        if let Some(t) = c.max_tilt_deg {
            range("controller.max_tilt_deg", t, 0.0, 90.0, false)?;
        }
        if let Some(u) = c.max_thrust_n {
            // a limit below the weight cannot even hover: unsafe, refused
            let w = v.mass_kg * v.gravity_m_s2;
            if !(u.is_finite() && u > w) {
                return Err(ConfigError::invalid(
                    "controller.max_thrust_n",
                    u,
                    format!("more than the hover thrust m g = {w:.3} N"),
                ));
            }
        }
        if let Some(l) = c.disturbance_observer_rad_s {
            let max = crate::schema::MAX_OBSERVER_BANDWIDTH_PER_HZ * c.rate_hz;
            range("controller.disturbance_observer_rad_s", l, 0.0, max, false)?;
            if c.continuous {
                return Err(ConfigError::invalid(
                    "controller.disturbance_observer_rad_s",
                    l,
                    "the observer advances once per control cycle: it needs controller.continuous = false",
                ));
            }
        }
        let inner = self.inner_law()?;
        if inner.needs_rotors && p.model != PlantModel::RigidBody {
            return Err(ConfigError::invalid(
                "controller.inner",
                inner.name,
                "commands rotor speeds through a motor model: it needs plant.model = \"rigid_body\"",
            ));
        }
        if let Some(g) = &c.guard {
            range(
                "controller.guard.max_attitude_error_deg",
                g.max_attitude_error_deg,
                0.0,
                180.0,
                false,
            )?;
            range(
                "controller.guard.max_saturated_s",
                g.max_saturated_s,
                0.0,
                self.simulation.duration_s.max(1.0),
                false,
            )?;
            let fallback = self.guard_fallback()?.expect("a guard is configured");
            if fallback.law == inner.law {
                return Err(ConfigError::invalid(
                    "controller.guard.fallback",
                    &g.fallback,
                    "is the law already flown (controller.inner): the guard must switch to another",
                ));
            }
            if fallback.needs_rotors && p.model != PlantModel::RigidBody {
                return Err(ConfigError::invalid(
                    "controller.guard.fallback",
                    &g.fallback,
                    "commands rotor speeds through a motor model: it needs plant.model = \"rigid_body\"",
                ));
            }
        }
        if let Some(i) = &c.indi {
            // the bilinear transform prewarps by tan(π f_c h), which diverges at Nyquist
            let max_filter = crate::schema::MAX_INDI_FILTER_PER_HZ * c.rate_hz;
            range(
                "controller.indi.filter_hz",
                i.filter_hz,
                0.0,
                max_filter,
                false,
            )?;
            if let Some(r) = i.actuator_rate {
                range(
                    "controller.indi.actuator_rate",
                    r,
                    0.0,
                    c.rate_hz / 2.0,
                    false,
                )?;
            }
        }
        if let Some(m) = &c.motor {
            if let Some(t) = m.time_constant_s {
                range("controller.motor.time_constant_s", t, 0.0, 1.0, true)?;
            }
            let max = c.rate_hz / 2.0;
            range(
                "controller.motor.torque_rate",
                m.torque_rate,
                0.0,
                max,
                false,
            )?;
            range(
                "controller.motor.thrust_rate",
                m.thrust_rate,
                0.0,
                max,
                false,
            )?;
            if let Some(l) = m.observer_rad_s {
                let max = crate::schema::MAX_OBSERVER_BANDWIDTH_PER_HZ * c.rate_hz;
                range("controller.motor.observer_rad_s", l, 0.0, max, false)?;
            }
        }
        let ratio = 1.0 / (c.rate_hz * p.step_s);
        if ratio < 0.999_999 || (ratio - ratio.round()).abs() > 1e-6 {
            return Err(ConfigError::invalid(
                "plant.step_s",
                p.step_s,
                format!(
                    "must divide the control period 1/controller.rate_hz = {} s a whole number of times",
                    1.0 / c.rate_hz
                ),
            ));
        }
        let airframe = match v.kind {
            VehicleKind::Quadrotor => Airframe::Quadrotor,
            VehicleKind::Octorotor => Airframe::Octorotor,
        };
        if law.airframe != airframe {
            return Err(ConfigError::invalid(
                "controller.outer",
                &c.outer,
                format!(
                    "vehicle.kind = {:?} takes {}",
                    v.kind,
                    names(|l| l.airframe == airframe)
                ),
            ));
        }
        if p.model == PlantModel::RigidBody
            && v.kind == VehicleKind::Octorotor
            && rotors.layout != RotorLayout::OctoTilted
        {
            return Err(ConfigError::invalid(
                "vehicle.rotors.layout",
                format!("{:?}", rotors.layout),
                "the octorotor laws command a lateral body force; on the rigid-body plant use octo_tilted (tilt_deg > 0)",
            ));
        }
        if p.model == PlantModel::RigidBody
            && rotors.layout == RotorLayout::OctoTilted
            && rotors.tilt_deg <= 0.0
        {
            return Err(ConfigError::invalid(
                "vehicle.rotors.tilt_deg",
                rotors.tilt_deg,
                "octo_tilted needs tilt_deg in (0, 60]",
            ));
        }

        gains("gains.position", &self.gains.position)?;
        gains("gains.attitude", &self.gains.attitude)?;
        if self.gains.attitude.ki.is_some() {
            return Err(ConfigError::invalid(
                "gains.attitude.ki",
                "given",
                "integral action is for the position loop only (gains.position.ki)",
            ));
        }
        if let Some(ki) = &self.gains.position.ki {
            integral("gains.position", &self.gains.position, &ki.matrix())?;
            if self.controller.continuous {
                return Err(ConfigError::invalid(
                    "gains.position.ki",
                    "given",
                    "the integral advances once per control cycle: it needs controller.continuous = false",
                ));
            }
        }

        Ok(())
    }

    /// `[simulation]`, `[summary]` and `[stages]`.
    fn validate_run_and_stages(&self) -> R {
        // `inf`: until stopped (a real-time `fly` only; `simulate` refuses it)
        if self.simulation.duration_s != f64::INFINITY {
            range(
                "simulation.duration_s",
                self.simulation.duration_s,
                0.0,
                MAX_DURATION_S,
                false,
            )
            .map_err(|_| {
                ConfigError::invalid(
                    "simulation.duration_s",
                    self.simulation.duration_s,
                    format!("allowed range (0, {MAX_DURATION_S}] s, or inf (fly until stopped)"),
                )
            })?;
        }
        let [w0, w1] = self.summary.window_s;
        range(
            "summary.window_s[0]",
            w0,
            0.0,
            self.simulation.duration_s,
            true,
        )?;
        if !(w1 > w0 && w1 <= self.simulation.duration_s + 1e-9) {
            return Err(ConfigError::invalid(
                "summary.window_s[1]",
                w1,
                format!(
                    "allowed range ({w0}, simulation.duration_s = {}]",
                    self.simulation.duration_s
                ),
            ));
        }
        range(
            "summary.limits_after_s",
            self.summary.limits_after_s,
            0.0,
            self.simulation.duration_s,
            true,
        )?;
        for name in self.stages.0.keys() {
            if !protocol::stages::config_keys().any(|k| k == name) {
                let keys: Vec<&str> = protocol::stages::config_keys().collect();
                return Err(ConfigError::invalid(
                    format!("stages.{name}"),
                    "a section",
                    format!("no such stage (allowed: {})", keys.join(", ")),
                ));
            }
        }
        for s in protocol::stages::STAGES {
            let external = matches!(s.start, protocol::stages::Start::External(_));
            if external
                && self
                    .stages
                    .0
                    .get(s.key)
                    .is_some_and(|c| c.executable.is_none())
            {
                return Err(ConfigError::invalid(
                    format!("stages.{}.executable", s.key),
                    "missing",
                    format!("{} has no built-in runner: name its executable", s.name),
                ));
            }
        }
        for (name, st) in &self.stages.0 {
            if let Some(p) = st.fifo_priority
                && !(1..=99).contains(&p)
            {
                return Err(ConfigError::invalid(
                    format!("stages.{name}.fifo_priority"),
                    p,
                    "allowed range [1, 99]",
                ));
            }
            if let Some(c) = st.core {
                // cores online, not this process's affinity (a stage inherits its supervisor's)
                // SAFETY: plain sysconf query.
                let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
                if c >= n {
                    return Err(ConfigError::invalid(
                        format!("stages.{name}.core"),
                        c,
                        format!("this machine has cores 0..{}", n - 1),
                    ));
                }
            }
            if let Some(exe) = &st.executable
                && exe.trim().is_empty()
            {
                return Err(ConfigError::invalid(
                    format!("stages.{name}.executable"),
                    "\"\"",
                    "a path or a command name",
                ));
            }
        }
        Ok(())
    }

    /// `[pipeline]` and `[failsafe]`.
    /// `[telemetry.zenoh]` (its endpoints are checked when the bridge opens its session:
    /// `network::Link::check`).
    fn validate_telemetry(&self) -> R {
        let Some(z) = &self.telemetry.zenoh else {
            return Ok(());
        };
        let name_ok = (1..=64).contains(&z.vehicle.len())
            && z.vehicle
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !name_ok {
            return Err(ConfigError::invalid(
                "telemetry.zenoh.vehicle",
                format!("{:?}", z.vehicle),
                "1 to 64 of A-Z a-z 0-9 _ - (it is a Zenoh key chunk)",
            ));
        }
        // the channels recorded per cycle, by their network key (the graph's)
        let keys: Vec<&str> = protocol::topology::telemetry().map(|(k, _)| k).collect();
        if let Some(c) = z.channels.iter().find(|c| !keys.contains(&c.as_str())) {
            return Err(ConfigError::invalid(
                "telemetry.zenoh.channels",
                format!("{c:?}"),
                format!("one of {keys:?}"),
            ));
        }
        if !(1..=100_000).contains(&z.decimation) {
            return Err(ConfigError::invalid(
                "telemetry.zenoh.decimation",
                z.decimation,
                "allowed range [1, 100000]",
            ));
        }
        range(
            "telemetry.zenoh.status_period_s",
            z.status_period_s,
            0.0,
            10.0,
            false,
        )?;
        let e = &z.envelope;
        finite("telemetry.zenoh.envelope.min_m", &e.min_m)?;
        finite("telemetry.zenoh.envelope.max_m", &e.max_m)?;
        for i in 0..3 {
            if e.min_m[i] >= e.max_m[i] {
                return Err(ConfigError::invalid(
                    format!("telemetry.zenoh.envelope.max_m[{i}]"),
                    e.max_m[i],
                    format!("must be above min_m[{i}] = {}", e.min_m[i]),
                ));
            }
        }
        range(
            "telemetry.zenoh.envelope.max_speed_m_s",
            e.max_speed_m_s,
            0.0,
            50.0,
            false,
        )?;
        if self.pipeline.transport != crate::TransportChoice::Iceoryx2 {
            return Err(ConfigError::invalid(
                "pipeline.transport",
                format!("{:?}", self.pipeline.transport).to_lowercase(),
                "\"iceoryx2\" with [telemetry.zenoh]: the bridge taps the channels in shared memory (it is no named reader of the socket transports)",
            ));
        }
        Ok(())
    }

    fn validate_pipeline_and_failsafe(&self) -> R {
        let pl = &self.pipeline;
        for (name, sc) in &self.stages.0 {
            if ["logger", "bridge"].contains(&name.as_str()) && sc.remote {
                return Err(ConfigError::invalid(
                    format!("stages.{name}.remote"),
                    true,
                    "false: it reads the channels in shared memory (plant, estimator, outer_loop, inner_loop may be remote)",
                ));
            }
        }
        if !self.remote_stages().is_empty() && pl.transport != crate::TransportChoice::Iceoryx2 {
            return Err(ConfigError::invalid(
                "pipeline.transport",
                format!("{:?}", pl.transport).to_lowercase(),
                "\"iceoryx2\" with a remote stage (shared memory here, Zenoh to the remote one); or no stage `remote` with \"zenoh\"",
            ));
        }
        if pl.transport == crate::TransportChoice::Zenoh && pl.payload_bytes != 0 {
            return Err(ConfigError::invalid(
                "pipeline.payload_bytes",
                pl.payload_bytes,
                "0 with transport = \"zenoh\" (the payload sweep's frames go over iceoryx2, UDS or UDP)",
            ));
        }
        if !(1..=96).contains(&pl.fifo_priority) {
            return Err(ConfigError::invalid(
                "pipeline.fifo_priority",
                pl.fifo_priority,
                "allowed range [1, 96] (the stages use it to +3)",
            ));
        }
        range("pipeline.spin_lead_us", pl.spin_lead_us, 0.0, 1e5, true)?;
        range("pipeline.spin_budget_us", pl.spin_budget_us, 0.0, 1e5, true)?;
        range(
            "pipeline.logger_poll_ms",
            pl.logger_poll_ms,
            0.0,
            100.0,
            false,
        )?;
        if pl.fanout > protocol::MAX_FANOUT {
            return Err(ConfigError::invalid(
                "pipeline.fanout",
                pl.fanout,
                format!("allowed range [0, {}]", protocol::MAX_FANOUT),
            ));
        }
        let frame =
            runtime::transport::frames::HEADER_BYTES..=runtime::transport::frames::MAX_BYTES;
        if pl.payload_bytes != 0 && !frame.contains(&pl.payload_bytes) {
            return Err(ConfigError::invalid(
                "pipeline.payload_bytes",
                pl.payload_bytes,
                format!("0 (no camera) or [{}, {}]", frame.start(), frame.end()),
            ));
        }
        range(
            "pipeline.payload_rate_hz",
            pl.payload_rate_hz,
            0.0,
            self.controller.rate_hz,
            false,
        )?;
        let f = &self.failsafe;
        let period = 1.0 / self.controller.rate_hz;
        range("failsafe.command_timeout_s", f.command_timeout_s, 2.0 * period, 10.0, true)
            .map_err(|_| {
                ConfigError::invalid(
                    "failsafe.command_timeout_s",
                    f.command_timeout_s,
                    format!("allowed range [{}, 10] s (at least two control periods: every command is one period old when applied)", 2.0 * period),
                )
            })?;
        range("failsafe.hold_s", f.hold_s, 0.0, 3600.0, true)?;
        range(
            "failsafe.descent_rate_m_s",
            f.descent_rate_m_s,
            0.0,
            5.0,
            false,
        )?;
        range("failsafe.vertical_gain", f.vertical_gain, 0.0, 50.0, false)?;
        range(
            "failsafe.max_restarts",
            f.max_restarts as f64,
            0.0,
            100.0,
            true,
        )?;
        // at least two heartbeat periods, or a single late beat would kill a stage
        range(
            "failsafe.heartbeat_timeout_s",
            f.heartbeat_timeout_s,
            0.4,
            600.0,
            true,
        )?;
        if let Some(r) = f.release_after_s {
            range("failsafe.release_after_s", r, 0.0, 3600.0, false)?;
        }
        for (name, t) in [
            ("failsafe.setpoint_timeout_s", f.setpoint_timeout_s),
            ("failsafe.estimate_timeout_s", f.estimate_timeout_s),
        ] {
            // the inner loop must act before the actuator side's own deadline
            if !(t.is_finite() && t >= 2.0 * period && t < f.command_timeout_s) {
                return Err(ConfigError::invalid(
                    name,
                    t,
                    format!(
                        "allowed range [{}, {}) s: at least two control periods and less than failsafe.command_timeout_s, or the actuator side's failsafe comes first",
                        2.0 * period,
                        f.command_timeout_s
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `[validation]`: the value ranges of the stages' input gates.
    fn validate_value_limits(&self) -> R {
        let v = &self.validation;
        for (name, x) in [
            ("validation.max_position_m", v.max_position_m),
            ("validation.max_speed_m_s", v.max_speed_m_s),
            ("validation.max_angle_rad", v.max_angle_rad),
            ("validation.max_rate_rad_s", v.max_rate_rad_s),
            ("validation.max_accel", v.max_accel),
            ("validation.max_force_n", v.max_force_n),
        ] {
            range(name, x, 0.0, 1e12, false)?;
        }
        range(
            "validation.quaternion_norm_tolerance",
            v.quaternion_norm_tolerance,
            0.0,
            0.5,
            false,
        )?;
        range(
            "validation.max_clock_skew_s",
            v.max_clock_skew_s,
            0.0,
            1.0,
            true,
        )?;
        Ok(())
    }

    fn validate_sensors(&self) -> R {
        let s = &self.sensors;
        let rate = self.controller.rate_hz;
        for (name, n) in [("gyro", &s.gyro), ("accel", &s.accel)] {
            let f = |k: &str| format!("sensors.{name}.{k}");
            range(&f("noise_density"), n.noise_density, 0.0, 10.0, true)?;
            range(&f("bias_random_walk"), n.bias_random_walk, 0.0, 10.0, true)?;
            range(
                &f("initial_bias_sigma"),
                n.initial_bias_sigma,
                0.0,
                10.0,
                true,
            )?;
            if let Some(r) = n.range {
                range(&f("range"), r, 0.0, 1e4, false)?;
            }
        }
        divides("sensors.fix.rate_hz", s.fix.rate_hz, rate)?;
        range("sensors.fix.latency_s", s.fix.latency_s, 0.0, 2.0, true)?;
        range(
            "sensors.fix.position_sigma_m",
            s.fix.position_sigma_m,
            0.0,
            100.0,
            true,
        )?;
        if let Some(a) = s.fix.attitude_sigma_rad {
            range("sensors.fix.attitude_sigma_rad", a, 0.0, 1.0, true)?;
        }
        for (i, [a, b]) in s.fix.gaps_s.iter().enumerate() {
            if !(a.is_finite() && b.is_finite() && a < b) {
                return Err(ConfigError::invalid(
                    format!("sensors.fix.gaps_s[{i}]"),
                    format!("[{a}, {b}]"),
                    "an interval [start, end] of flight time with start < end",
                ));
            }
        }
        if let Some(m) = &s.mag {
            divides("sensors.mag.rate_hz", m.rate_hz, rate)?;
            range("sensors.mag.sigma", m.sigma, 0.0, 10.0, true)?;
            finite("sensors.mag.inclination_rad", &[m.inclination_rad])?;
            range(
                "sensors.mag.inclination_rad",
                m.inclination_rad.abs(),
                0.0,
                1.5,
                true,
            )?;
            finite("sensors.mag.declination_rad", &[m.declination_rad])?;
        }
        Ok(())
    }

    fn validate_estimator(&self) -> R {
        let e = &self.estimator;
        if e.kind != crate::EstimatorKind::Eskf {
            return Ok(());
        }
        if self.controller.continuous {
            return Err(ConfigError::invalid(
                "estimator.kind",
                "\"eskf\"",
                "a discrete-time filter cannot be evaluated inside the RK4 stages of `controller.continuous = true`; use kind = \"truth\" or continuous = false",
            ));
        }
        range("estimator.fix_timeout_s", e.fix_timeout_s, 0.0, 60.0, false)?;
        range("estimator.stuck_imu_s", e.stuck_imu_s, 0.0, 10.0, true)?;
        range(
            "estimator.max_dead_reckoning_s",
            e.max_dead_reckoning_s,
            0.0,
            3600.0,
            true,
        )?;
        range(
            "estimator.max_fix_latency_s",
            e.max_fix_latency_s,
            0.0,
            2.0,
            true,
        )?;
        if e.max_fix_latency_s < self.sensors.fix.latency_s {
            return Err(ConfigError::invalid(
                "estimator.max_fix_latency_s",
                e.max_fix_latency_s,
                format!(
                    "at least sensors.fix.latency_s = {} (older fixes are dropped: none would be used)",
                    self.sensors.fix.latency_s
                ),
            ));
        }
        range(
            "estimator.innovation_gate",
            e.innovation_gate,
            0.0,
            1e12,
            false,
        )?;
        let i = &e.initial_sigma;
        range(
            "estimator.initial_sigma.position_m",
            i.position_m,
            0.0,
            1e3,
            false,
        )?;
        range(
            "estimator.initial_sigma.velocity_m_s",
            i.velocity_m_s,
            0.0,
            1e3,
            false,
        )?;
        range(
            "estimator.initial_sigma.attitude_rad",
            i.attitude_rad,
            0.0,
            3.2,
            false,
        )?;
        let p = self.eskf_params();
        // the filter's tuning must be positive where it is used, or P collapses to singular
        let n = &p.noise;
        let tuned = |k: &str, v: f64, src: &str| {
            range(&format!("estimator.noise.{k}"), v, 0.0, 100.0, false).map_err(|_| {
                ConfigError::invalid(
                    format!("estimator.noise.{k}"),
                    v,
                    format!("the filter needs a positive value (allowed range (0, 100]); absent, it is taken from {src}"),
                )
            })
        };
        tuned(
            "gyro_noise_density",
            n.gyro_noise_density,
            "sensors.gyro.noise_density",
        )?;
        tuned(
            "accel_noise_density",
            n.accel_noise_density,
            "sensors.accel.noise_density",
        )?;
        tuned(
            "position_sigma_m",
            n.position_sigma_m,
            "sensors.fix.position_sigma_m",
        )?;
        range(
            "estimator.noise.gyro_bias_random_walk",
            n.gyro_bias_random_walk,
            0.0,
            10.0,
            true,
        )?;
        range(
            "estimator.noise.accel_bias_random_walk",
            n.accel_bias_random_walk,
            0.0,
            10.0,
            true,
        )?;
        range(
            "estimator.initial_sigma.gyro_bias_rad_s",
            p.initial_sigma.gyro_bias_rad_s,
            0.0,
            10.0,
            false,
        )
        .map_err(|_| {
            ConfigError::invalid(
                "estimator.initial_sigma.gyro_bias_rad_s",
                p.initial_sigma.gyro_bias_rad_s,
                "allowed range (0, 10]; absent, it is sensors.gyro.initial_bias_sigma",
            )
        })?;
        range(
            "estimator.initial_sigma.accel_bias_m_s2",
            p.initial_sigma.accel_bias_m_s2,
            0.0,
            10.0,
            false,
        )
        .map_err(|_| {
            ConfigError::invalid(
                "estimator.initial_sigma.accel_bias_m_s2",
                p.initial_sigma.accel_bias_m_s2,
                "allowed range (0, 10]; absent, it is sensors.accel.initial_bias_sigma",
            )
        })?;
        if self.sensors.fix.attitude_sigma_rad.is_some() {
            tuned(
                "attitude_sigma_rad",
                n.attitude_sigma_rad,
                "sensors.fix.attitude_sigma_rad",
            )?;
        }
        if self.sensors.mag.is_some() {
            tuned("mag_sigma", n.mag_sigma, "sensors.mag.sigma")?;
        }
        Ok(())
    }
}

/// `rate` is positive, at most `control`, and divides it.
fn divides(field: &str, rate: f64, control: f64) -> R {
    range(field, rate, 0.0, control, false)?;
    let n = control / rate;
    if (n - n.round()).abs() > 1e-9 * n {
        return Err(ConfigError::invalid(
            field,
            rate,
            format!(
                "must divide controller.rate_hz = {control} (measured every whole number of ticks)"
            ),
        ));
    }
    Ok(())
}

impl TrajectoryConfig {
    fn validate(&self) -> R {
        finite("trajectory.yaw_rad", &[self.yaw_rad()])?;
        match self {
            TrajectoryConfig::Hover { position_m, .. } => {
                finite("trajectory.position_m", position_m)
            }
            TrajectoryConfig::Sinusoids {
                offset_m, x, y, z, ..
            } => {
                finite("trajectory.offset_m", offset_m)?;
                for (axis, hs) in [("x", x), ("y", y), ("z", z)] {
                    for (i, h) in hs.iter().enumerate() {
                        finite(&format!("trajectory.{axis}[{i}].sin/cos"), &[h.sin, h.cos])?;
                        range(
                            &format!("trajectory.{axis}[{i}].omega"),
                            h.omega.abs(),
                            0.0,
                            1000.0,
                            true,
                        )?;
                    }
                }
                Ok(())
            }
            TrajectoryConfig::Circle {
                center_m,
                radius_m,
                omega_rad_s,
                phase_rad,
                hold_s,
                entry_s,
                ..
            } => {
                finite("trajectory.center_m", center_m)?;
                range("trajectory.radius_m", *radius_m, 0.0, 1e4, false)?;
                finite("trajectory.omega_rad_s", &[*omega_rad_s])?;
                finite("trajectory.phase_rad", &[*phase_rad])?;
                range("trajectory.hold_s", *hold_s, 0.0, 3600.0, true)?;
                range("trajectory.entry_s", *entry_s, 0.0, 3600.0, true)
            }
            TrajectoryConfig::Lemniscate {
                center_m,
                size_m,
                omega_rad_s,
                hold_s,
                entry_s,
                ..
            } => {
                finite("trajectory.center_m", center_m)?;
                range("trajectory.size_m", *size_m, 0.0, 1e4, false)?;
                finite("trajectory.omega_rad_s", &[*omega_rad_s])?;
                range("trajectory.hold_s", *hold_s, 0.0, 3600.0, true)?;
                range("trajectory.entry_s", *entry_s, 0.0, 3600.0, true)
            }
            TrajectoryConfig::Waypoints {
                points_m, times_s, ..
            } => {
                if points_m.len() < 2 || points_m.len() != times_s.len() {
                    return Err(ConfigError::invalid(
                        "trajectory.points_m",
                        format!("{} points, {} times", points_m.len(), times_s.len()),
                        "at least 2 points and exactly one time per point",
                    ));
                }
                for (i, p) in points_m.iter().enumerate() {
                    finite(&format!("trajectory.points_m[{i}]"), p)?;
                }
                finite("trajectory.times_s", times_s)?;
                for i in 1..times_s.len() {
                    if times_s[i] <= times_s[i - 1] {
                        return Err(ConfigError::invalid(
                            format!("trajectory.times_s[{i}]"),
                            times_s[i],
                            format!(
                                "must be greater than times_s[{}] = {}",
                                i - 1,
                                times_s[i - 1]
                            ),
                        ));
                    }
                }
                Ok(())
            }
        }
    }
}

/// The names of the laws for which `keep` holds, for messages.
fn names(keep: impl Fn(&LawEntry) -> bool) -> String {
    let v: Vec<&str> = LAWS.iter().filter(|l| keep(l)).map(|l| l.name).collect();
    v.join(" or ")
}

impl FlightConfig {
    /// The attitude law `controller.inner` names, else the one the outer law flies with.
    pub fn inner_law(&self) -> Result<&'static inner_loop::InnerLawEntry, ConfigError> {
        let Some(name) = &self.controller.inner else {
            let law = self.outer_law()?.inner;
            return Ok(inner_loop::entry_of(law));
        };
        inner_loop::law_named(name).ok_or_else(|| {
            let all = inner_loop::LAWS.iter().map(|l| (l.name, l.summary));
            ConfigError::invalid("controller.inner", name, one_of(all))
        })
    }

    /// The law `controller.guard.fallback` names, when a guard is configured.
    pub fn guard_fallback(
        &self,
    ) -> Result<Option<&'static inner_loop::InnerLawEntry>, ConfigError> {
        let Some(g) = &self.controller.guard else {
            return Ok(None);
        };
        inner_loop::law_named(&g.fallback).map(Some).ok_or_else(|| {
            let all = inner_loop::LAWS.iter().map(|l| (l.name, l.summary));
            ConfigError::invalid("controller.guard.fallback", &g.fallback, one_of(all))
        })
    }

    /// The law `controller.outer` names.
    pub fn outer_law(&self) -> Result<&'static LawEntry, ConfigError> {
        let name = &self.controller.outer;
        law_named(name).ok_or_else(|| {
            let all = LAWS.iter().map(|l| (l.name, l.summary));
            ConfigError::invalid("controller.outer", name, one_of(all))
        })
    }
}

/// "one of "a" (what a is), "b" (…)": the allowed names of a registry, for messages.
fn one_of<'a>(entries: impl Iterator<Item = (&'a str, &'a str)>) -> String {
    let all: Vec<String> = entries
        .map(|(name, summary)| format!("\"{name}\" ({summary})"))
        .collect();
    format!("one of {}", all.join(", "))
}
