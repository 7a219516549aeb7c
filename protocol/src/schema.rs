//! The wire contract as data: every field of every sample with its offset, type, unit and
//! meaning, every channel with its type, QoS and consumers, every status bit. `docs/stages.md`
//! is generated from here ([`stages_md`]), and tests check that these tables cover each struct
//! exactly (offsets and sizes from the compiler), so the document cannot drift from the code.

use crate::{
    ActuatorCommand, AttitudeSetpoint, EnvelopeStatus, Header, Heartbeat, PlantSample,
    ReferenceCommand, SensorSample, StateEstimate, WireType, flags, sensor,
};
use std::fmt::Write;

/// One field of a sample type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: &'static str,
    /// Rust type (`[f64; 3]`, `u64`, …).
    pub ty: &'static str,
    /// Byte offset in the `#[repr(C)]` struct.
    pub offset: usize,
    /// Size, bytes.
    pub size: usize,
    /// Unit.
    pub unit: &'static str,
    /// Meaning, frame and range.
    pub doc: &'static str,
}

/// Size and type name of the field a projection returns.
fn shape<T, F>(_: fn(&T) -> &F) -> (usize, &'static str) {
    (size_of::<F>(), short(std::any::type_name::<F>()))
}

/// `protocol::Header` → `Header`.
fn short(name: &'static str) -> &'static str {
    name.rsplit("::").next().unwrap_or(name)
}

macro_rules! fields {
    ($t:ty { $($f:ident: $unit:literal, $doc:literal;)* }) => {
        vec![$({
            let (size, ty) = shape(|s: &$t| &s.$f);
            Field {
                name: stringify!($f),
                ty,
                offset: core::mem::offset_of!($t, $f),
                size,
                unit: $unit,
                doc: $doc,
            }
        },)*]
    };
}

/// A sample type's table.
#[derive(Clone, Debug)]
pub struct TypeDoc {
    /// Rust name.
    pub name: &'static str,
    /// Wire type name (iceoryx2's `type_name`; carries the protocol version).
    pub type_name: &'static str,
    /// `size_of`, bytes.
    pub size: usize,
    /// `align_of`, bytes.
    pub align: usize,
    /// What it is.
    pub about: &'static str,
    /// Its fields, in memory order.
    pub fields: Vec<Field>,
}

fn type_doc<T: WireType>(name: &'static str, about: &'static str, fields: Vec<Field>) -> TypeDoc {
    TypeDoc {
        name,
        type_name: T::TYPE_NAME,
        size: size_of::<T>(),
        align: align_of::<T>(),
        about,
        fields,
    }
}

/// `Header.stage`'s meaning from the stage registry, so a new stage needs no doc edit here.
fn with_stage_doc(mut t: TypeDoc) -> TypeDoc {
    for f in t.fields.iter_mut().filter(|f| f.name == "stage") {
        f.doc = crate::stages::wire_values_doc();
    }
    t
}

/// Every type on the wire.
pub fn types() -> Vec<TypeDoc> {
    vec![
        with_stage_doc(type_doc::<Header>(
            "Header",
            "First field of every sample.",
            fields!(Header {
                sequence: "", "per-publisher count from 0, +1 per published cycle (evaluations repeat it); a repeat or a step back is rejected, a restart (0 again) is accepted on a newer cycle";
                cycle: "", "control cycle k the sample belongs to; never goes back on a channel; at most the flight's last cycle";
                t: "s", "flight time of the cycle (k × period)";
                publish_time_ns: "ns", "CLOCK_MONOTONIC when published; later than the receiver's clock by more than `validation.max_clock_skew_s` is rejected";
                source_time_ns: "ns", "CLOCK_MONOTONIC of the plant sample this one derives from (end-to-end latency)";
                scheduled_time_ns: "ns", "when the producer should have started the cycle (tick deadline, or the input's publish time)";
                wake_time_ns: "ns", "when the producer started the cycle";
                stage: "", "(from the stage registry)";
                flags: "", "status bits, see the flags table";
            }),
        )),
        type_doc::<PlantSample>(
            "PlantSample",
            "The plant's true state at tick k: ground truth for the logger (and the estimator's ground-truth mode).",
            fields!(PlantSample {
                header: "", "header";
                position: "m", "η = (x, y, z), world frame, z up; components within ± `validation.max_position_m`";
                velocity: "m/s", "η̇, world frame; components within ± `validation.max_speed_m_s`";
                euler: "rad", "ξ = (ψ, θ, φ), ZYX, unwrapped; components within ± `validation.max_angle_rad`";
                euler_rates: "rad/s", "ξ̇; components within ± `validation.max_rate_rad_s`";
                quaternion: "", "body→world (w, x, y, z), unit to `validation.quaternion_norm_tolerance`";
                body_rates: "rad/s", "ω = W_n ξ̇, body frame (x forward, z up)";
                rotor_speeds: "rad/s", "actual rotor speeds (zero on the reduced plant), up to 8";
            }),
        ),
        type_doc::<SensorSample>(
            "SensorSample",
            "What the sensors deliver at tick k: the estimator's input.",
            fields!(SensorSample {
                header: "", "header";
                gyro: "rad/s", "body angular rate, mean over the last `imu_dt`, body frame";
                accel: "m/s²", "specific force Rᵀ(η̈ + g e₃), mean over `imu_dt`, body frame";
                imu_dt: "s", "interval of the IMU means, in [0, 1] (0 at the first tick)";
                fix_position: "m", "position fix η_m, world frame (valid bit POSITION)";
                fix_quaternion: "", "attitude fix body→world (w, x, y, z) (valid bit ATTITUDE)";
                fix_cycle: "", "cycle the fix was measured at, ≤ `header.cycle` (the difference is its latency)";
                fix_t: "s", "flight time the fix was measured at, ≤ `header.t`";
                mag: "", "earth field in body axes, units of its magnitude (valid bit MAG)";
                valid: "", "sensor bits, see the sensor table";
                reserved: "", "padding, zero";
            }),
        ),
        type_doc::<StateEstimate>(
            "StateEstimate",
            "The estimator's output: what the controllers fly on.",
            fields!(StateEstimate {
                header: "", "header";
                position: "m", "η̂, world frame";
                velocity: "m/s", "η̇̂, world frame";
                euler: "rad", "ξ̂ = (ψ, θ, φ), unwrapped";
                euler_rates: "rad/s", "ξ̇̂ (the inner loop's (21) needs them)";
                quaternion: "", "attitude body→world (w, x, y, z), unit";
                gyro_bias: "rad/s", "estimated gyroscope bias (zero in ground-truth mode)";
                accel_bias: "m/s²", "estimated accelerometer bias (zero in ground-truth mode)";
                variance: "SI²", "diagonal of the error-state covariance: δη (m²), δη̇ (m²/s²), δθ body (rad²), δb_g, δb_a; never negative";
            }),
        ),
        type_doc::<AttitudeSetpoint>(
            "AttitudeSetpoint",
            "The outer loop's output: the attitude the inner loop tracks and the translational input.",
            fields!(AttitudeSetpoint {
                header: "", "header";
                xi_d: "rad", "ξ_d";
                xi_d_dot: "rad/s", "ξ̇_d, exact";
                xi_d_ddot: "rad/s²", "ξ̈_d, exact";
                xi_d_dddot: "rad/s³", "ξ⃛_d: exact on the law's model with the attitude on ξ_d (ξ̈ = ξ̈_d in its η⁗); zero from the laws that do not carry it";
                thrust: "N", "collective thrust u along body z (34) (octorotor: u_z)";
                force_body: "N", "U = (u_x, u_y, u_z), body frame (39); (0, 0, u) for the quadrotor";
                position_d: "m", "reference η_d (logs, monitors)";
                position_error: "m", "e = η_d − η";
            }),
        ),
        type_doc::<ActuatorCommand>(
            "ActuatorCommand",
            "The inner loop's output: what the actuators must do.",
            fields!(ActuatorCommand {
                header: "", "header";
                tau_tilde: "rad/s²", "τ̃: the ξ̈ the command gives on (10), ξ̈ = τ̃ (computed torque: (21); SO(3) law: from its torque; motor law: the (21) its ξ̈ approaches at rate λ)";
                tau: "N·m", "generalised moments τ = C ξ̇ + J τ̃ (11)";
                torque_body: "N·m", "body torque W_n⁻ᵀ τ";
                force_body: "N", "U, from the setpoint";
                rotor_speeds: "rad/s", "mixer output (zero without a mixer); beyond the rotors' range it is clamped by the actuator side and flagged ROTOR_SATURATED";
            }),
        ),
        type_doc::<Heartbeat>(
            "Heartbeat",
            "Every stage, every 200 ms and at each lifecycle change, to the supervisor.",
            fields!(Heartbeat {
                header: "", "header (`stage` says who)";
                state: "", "lifecycle: 1 READY (services open), 2 RUNNING, 3 DONE, 4 FAILED";
                protocol_version: "", "`PROTOCOL_VERSION` of the sender; a mismatch stops the flight";
                pid: "", "OS process id";
                reserved: "", "padding, zero";
                cycles: "", "cycles processed";
                overruns: "", "cycles that ended after their deadline";
                dropped: "", "input samples lost (sequence gaps)";
                max_step_ns: "ns", "longest step";
                cpu_ns: "ns", "CPU time the process has used since its first heartbeat (user + system; start-up not counted)";
                rejected: "", "input samples rejected, by reason: non_finite, out_of_range, repeated, back_in_time, from_the_future";
            }),
        ),
        type_doc::<ReferenceCommand>(
            "ReferenceCommand",
            "A new reference for the outer loop, from a ground station through the Zenoh bridge (key `cascade/<vehicle>/reference`, refused unless inside `[telemetry.zenoh.envelope]`).",
            fields!(ReferenceCommand {
                header: "", "header (`sequence` counts the sender's references)";
                position: "m", "where to fly to and hold, world frame";
                yaw: "rad", "ψ_d to hold";
                speed_m_s: "m/s", "largest speed along the transfer (0: the envelope's `max_speed_m_s`)";
            }),
        ),
        type_doc::<EnvelopeStatus>(
            "EnvelopeStatus",
            "Where the vehicle is against its flight envelope, from one estimate: the envelope monitor's output (the template's second example stage, `cascade/examples/envelope_monitor`).",
            fields!(EnvelopeStatus {
                header: "", "header (the estimate's cycle and time)";
                distance_m: "m", "signed distance from η to the box's nearest wall: positive inside, negative outside";
                speed_m_s: "m/s", "‖η̇‖";
                speed_margin_m_s: "m/s", "the speed limit less ‖η̇‖ (negative: too fast)";
                breach_cycles: "", "cycles so far outside the box or above the speed limit";
            }),
        ),
    ]
}

/// A status bit.
#[derive(Clone, Copy, Debug)]
pub struct Bit {
    /// Constant name.
    pub name: &'static str,
    /// Value.
    pub value: u32,
    /// Who sets it, and what it means.
    pub doc: &'static str,
}

/// Every bit of [`Header::flags`].
pub const FLAGS: [Bit; 14] = [
    Bit {
        name: "SINGULAR",
        value: flags::SINGULAR,
        doc: "outer loop: singular command, the setpoint is a defined fallback",
    },
    Bit {
        name: "NEGATIVE_THRUST",
        value: flags::NEGATIVE_THRUST,
        doc: "outer loop: the exact law asks for negative thrust",
    },
    Bit {
        name: "INVALID_INPUT",
        value: flags::INVALID_INPUT,
        doc: "an input value was not finite; the output is a defined fallback",
    },
    Bit {
        name: "ROTOR_SATURATED",
        value: flags::ROTOR_SATURATED,
        doc: "inner loop: the wrench did not fit the rotors; yaw torque given up first, then roll/pitch, then thrust",
    },
    Bit {
        name: "DEAD_RECKONING",
        value: flags::DEAD_RECKONING,
        doc: "estimator: no position fix within `fix_timeout_s`",
    },
    Bit {
        name: "SENSOR_SATURATED",
        value: flags::SENSOR_SATURATED,
        doc: "an IMU axis at its range (sensor), or propagated through one (estimate)",
    },
    Bit {
        name: "FAILSAFE",
        value: flags::FAILSAFE,
        doc: "plant: flies its failsafe (every sample while it lasts); inner loop: asks for it on a command",
    },
    Bit {
        name: "STALE_INPUT",
        value: flags::STALE_INPUT,
        doc: "made from a stale, missing or rejected input; a hold, not the law",
    },
    Bit {
        name: "EVALUATION",
        value: flags::EVALUATION,
        doc: "lock-step, continuous-time configs: an intermediate RK4 evaluation, not a cycle",
    },
    Bit {
        name: "TILT_SATURATED",
        value: flags::TILT_SATURATED,
        doc: "outer loop: the demand cut back altitude first to `controller.max_tilt_deg` (horizontal shortened; vertical never above what is asked)",
    },
    Bit {
        name: "THRUST_SATURATED",
        value: flags::THRUST_SATURATED,
        doc: "outer loop: the demand cut back altitude first to `controller.max_thrust_n` (vertical first, horizontal gets what is left)",
    },
    Bit {
        name: "REFERENCE_TAKEN",
        value: flags::REFERENCE_TAKEN,
        doc: "outer loop: took a reference from outside this cycle; its transfer, inside the envelope throughout, is flown from here",
    },
    Bit {
        name: "REFERENCE_REFUSED",
        value: flags::REFERENCE_REFUSED,
        doc: "outer loop: refused a reference from outside this cycle (no transfer to it keeps inside the envelope and its speed limit); the reference flown is unchanged",
    },
    Bit {
        name: "GUARD_ENGAGED",
        value: flags::GUARD_ENGAGED,
        doc: "inner loop: its guard saw the attitude error or the rotors' saturation run away and flies its conservative fallback law from then on (`controller.guard`)",
    },
];

/// Every bit of [`SensorSample::valid`].
pub const SENSOR_BITS: [Bit; 5] = [
    Bit {
        name: "POSITION",
        value: sensor::POSITION,
        doc: "the sample carries a position fix",
    },
    Bit {
        name: "ATTITUDE",
        value: sensor::ATTITUDE,
        doc: "the sample carries an attitude fix",
    },
    Bit {
        name: "MAG",
        value: sensor::MAG,
        doc: "the sample carries a magnetometer reading",
    },
    Bit {
        name: "GYRO_SATURATED",
        value: sensor::GYRO_SATURATED,
        doc: "a gyro axis read at its range",
    },
    Bit {
        name: "ACCEL_SATURATED",
        value: sensor::ACCEL_SATURATED,
        doc: "an accelerometer axis read at its range",
    },
];

const PROSE_TOP: &str = "# The stage contract

Generated from `protocol/src/schema.rs` by `cargo test -p protocol --test stages_doc` with
`CASCADE_BLESS=1`; the same test fails when this file and the code disagree. Units are SI,
angles radians, vectors world-frame (z up) unless the field says `body` (x forward, z up).

A stage is a process that opens its services under `cascade/<domain>/`, takes its inputs and
publishes its output as the `#[repr(C)]` types below over iceoryx2 shared memory (the
supervisor passes `--config F --domain D --out DIR`, and `--lockstep`, `--duration S` and
`--inject FAULT` when they apply; DIR is the flight's output folder, where a stage may write
its own report). Any stage can be another executable: `[stages.<name>] executable = \"…\"`,
`args = [...]` (appended).
";

const PROSE_ZENOH: &str = "## On Zenoh

The same bytes travel over Zenoh (the `network` crate, docs/network.md): each sample is one
put of the type's bytes above, in this layout (little-endian, no padding), with its type name
(`cascade.StateEstimate.v6`, …) as the Zenoh encoding. A receiver refuses another encoding or
size; only these plain types are ever rebuilt from network bytes.

| key | carries |
|---|---|
| `cascade/<vehicle>/state`, `/setpoint`, `/command`, `/truth`, `/sensors` | the bridge's telemetry: every `decimation`-th sample of the channel |
| `cascade/<vehicle>/status` | the bridge's status document, JSON (`application/json`): `vehicle`, `t`, `cycle`, `position`, `velocity`, `position_d`, `failsafe`, `state_flags`, `stages` (per stage: `state`, `cycles`, `overruns`, `dropped`, `rejected`, `age_s`), `published` (per channel), `references_received`, `references_taken` (flown by the outer loop), `refused` (per reason: `wrong_type`, `wrong_size`, `non_finite`, `outside_envelope`, and `path_outside_envelope` from the outer loop), `references_dropped` (the bridge's queue full), `references_pending` (queued or not yet answered); received = taken + refused + dropped + pending |
| `cascade/<vehicle>/reference` | in: a `ReferenceCommand` for the bridge, checked against `[telemetry.zenoh.envelope]` |
| `cascade/<domain>/pipeline/<channel path>` | a flight's own data channels when a stage is remote (or `transport = \"zenoh\"`) |
| `cascade/<domain>/pipeline/heartbeat/<stage>` | a remote stage's heartbeats, to the supervisor's router |

";

const PROSE_TIMING: &str = "## Timing

- The plant clocks the flight: sample k at tick k (absolute `clock_nanosleep`), period k flown
  with the newest command at tick k, i.e. the command of cycle k − 1 when the chain is on time
  (one-cycle actuator delay, as on hardware). A command of cycle > k is rejected.
- Fresh: a command is fresh while `k − cycle ≤ failsafe.command_timeout_s × rate`; the inner
  loop's setpoints and estimates are fresh within `setpoint_timeout_s` / `estimate_timeout_s`,
  counted in plant cycles (the newest sample of the estimator's input), never in wall time.
- Each event-driven stage publishes one output per input, stamped with the input's cycle; the
  estimator's input wakes it, the outer loop is woken by estimates, the inner loop by setpoints
  (it polls estimates and the plant's channel). The logger polls everything.
- Lock-step (`--lockstep`): the plant publishes sample k and waits for the command of cycle k
  before stepping; no deadline applies. Continuous-time configs send intermediate samples
  flagged EVALUATION; a stage answers each with its output (same flag), changing no state.

## Readiness and heartbeats

A stage publishes a Heartbeat READY once its services are open, RUNNING every 200 ms, DONE on
a clean end. The supervisor starts logger, inner loop, outer loop, estimator, then the plant,
each after the previous one reported READY; a stage silent for `failsafe.heartbeat_timeout_s`
is hung (killed), one that exits non-zero failed; `failsafe.on_stage_failure` decides
(fly_failsafe | restart | stop). A stage must exit on SIGTERM/SIGINT and should ask for SIGTERM
on its parent's death (PR_SET_PDEATHSIG). A protocol mismatch refuses to connect: the type names
carry the version.

## Duties of a stage that replaces another

- Validate every input before use (`protocol::validate::Gate`): reject and count NaN/Inf,
  out-of-range values, repeats, cycles going back, publish times from the future; publish
  nothing for a rejected input. Never publish a non-finite value.
- Keep the sequence numbers of your output counting from 0, one per cycle; stamp `cycle` and
  `t` of the input you answer, and the timing fields.
- Replacing the plant (a vehicle driver): apply no command older than the deadline, none
  flagged FAILSAFE, none non-finite — fly your own failsafe instead and flag FAILSAFE on every
  sample while it lasts; publish the sensor channel (and the truth channel if you have one).
- Replacing the inner loop: hold level when setpoints stop, ask for the failsafe (FAILSAFE on a
  command) when the estimate is stale.
- Beat every 200 ms with your counters.
";

/// `docs/stages.md`.
pub fn stages_md() -> String {
    let mut s = String::from(PROSE_TOP);
    s.push_str("\n## Channels\n\nThe graph, from `protocol::topology::GRAPH` (the supervisor, the transports and the logger read the same table). Readers in delivery order: the last is woken, the others poll; *(lock-step)*: woken only in lock-step.\n\n| service (under `cascade/<domain>/`) | type | publisher | readers | rate | recorded per cycle | publishers / subscribers / buffer |\n|---|---|---|---|---|---|---|\n");
    for e in &crate::topology::GRAPH {
        let readers: Vec<String> = e
            .readers
            .iter()
            .map(|r| {
                let how = match r.take {
                    crate::topology::Take::Trigger => " (woken)",
                    crate::topology::Take::Polled => "",
                    crate::topology::Take::TriggerInLockstep => " (lock-step)",
                };
                format!("{}{how}", r.stage.name())
            })
            .collect();
        let q = e.qos;
        let _ = writeln!(
            s,
            "| `{}` | `{}` | {} | {} | {} | {} | {} / {} / {} |",
            e.path,
            e.sample,
            e.publisher.map_or("every stage", |p| p.name()),
            readers.join(", "),
            e.rate,
            if e.recorded {
                format!("bit {}", crate::topology::recorded_index(e.channel))
            } else {
                "no".into()
            },
            q.max_publishers,
            q.max_subscribers,
            q.buffer
        );
    }
    s.push_str(&format!(
        "\nProtocol version {}; every sample is `#[repr(C)]`, `Copy`, `ZeroCopySend`. A subscriber \
that cannot keep up loses the oldest samples (never blocks the publisher): losses show as \
sequence gaps.\n",
        crate::PROTOCOL_VERSION
    ));
    for t in types() {
        let _ = write!(
            s,
            "\n## `{}`\n\n{} iceoryx2 type name `{}`, {} bytes, alignment {}.\n\n| offset | field | type | unit | meaning |\n|---|---|---|---|---|\n",
            t.name, t.about, t.type_name, t.size, t.align
        );
        for f in &t.fields {
            let _ = writeln!(
                s,
                "| {} | `{}` | `{}` | {} | {} |",
                f.offset, f.name, f.ty, f.unit, f.doc
            );
        }
    }
    for (title, bits) in [
        ("Status bits (`Header::flags`)", &FLAGS[..]),
        ("Sensor bits (`SensorSample::valid`)", &SENSOR_BITS[..]),
    ] {
        let _ = write!(
            s,
            "\n## {title}\n\n| bit | value | meaning |\n|---|---|---|\n"
        );
        for b in bits {
            let _ = writeln!(s, "| `{}` | {:#x} | {} |", b.name, b.value, b.doc);
        }
    }
    s.push('\n');
    s.push_str(PROSE_ZENOH);
    s.push_str(PROSE_TIMING);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tables_cover_every_struct_exactly() {
        for t in types() {
            // fields in memory order, back to back (padding is explicit in these types)
            let mut at = 0;
            for f in &t.fields {
                assert_eq!(
                    f.offset, at,
                    "{}.{}: a field is missing before it",
                    t.name, f.name
                );
                at += f.size;
            }
            assert_eq!(at, t.size, "{}: fields missing at the end", t.name);
        }
    }

    #[test]
    fn every_channel_of_the_graph_carries_a_documented_type() {
        let names: Vec<&str> = types().iter().map(|t| t.name).collect();
        for e in &crate::topology::GRAPH {
            assert!(names.contains(&e.sample), "{} is not documented", e.sample);
        }
    }

    #[test]
    fn the_bits_are_distinct_single_bits() {
        for bits in [&FLAGS[..], &SENSOR_BITS[..]] {
            let mut seen = 0u32;
            for b in bits {
                assert_eq!(b.value.count_ones(), 1, "{}", b.name);
                assert_eq!(seen & b.value, 0, "{} reused", b.name);
                seen |= b.value;
            }
        }
    }
}
