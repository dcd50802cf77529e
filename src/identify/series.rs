//! A flight's streams on one uniform grid of vehicle time: body velocities `nu = (u, v, r)`
//! interpolated from ATTITUDE and LOCAL_POSITION_NED (each at its own rate), and the thruster
//! commands held from one MANUAL_CONTROL (or HIL_ACTUATOR_CONTROLS) to the next.

use super::log::{AttitudeSample, CommandSample, Flight, VelocitySample, MAX_GAP_S};
use super::IdentifyError;

/// The grid step: finer than any stream (ATTITUDE 25 Hz, MANUAL_CONTROL 20 Hz), so the lag
/// and the latency are resolved to 20 ms.
pub const GRID_DT_S: f64 = 0.02;

/// Flight before the first and after the last non-neutral command that is kept: the vehicle
/// still moving (or still at rest) there tells the model as much.
const MARGIN_BEFORE_S: f64 = 2.0;
const MARGIN_AFTER_S: f64 = 10.0;

/// One flight on the grid.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    /// Grid times, vehicle clock, s.
    pub time_s: Vec<f64>,
    /// Body velocity (u m/s, v m/s, r rad/s) at each grid time.
    pub nu: Vec<[f64; 3]>,
    /// The flight's commands (sorted by time): the thrust model samples them with its latency.
    pub commands: Vec<CommandSample>,
    pub yaw_open_loop: bool,
}

impl Series {
    /// The thruster commands in force at `time_s` (zero before the first).
    pub fn commands_at(&self, time_s: f64, hint: &mut usize) -> Option<&[f64]> {
        while *hint + 1 < self.commands.len() && self.commands[*hint + 1].time_s <= time_s {
            *hint += 1;
        }
        let sample = self.commands.get(*hint)?;
        (sample.time_s <= time_s).then_some(sample.thrusters.as_slice())
    }
}

/// The flight on the grid, over the span where every stream has data and the inputs move;
/// refused when a stream falls silent for longer than [`MAX_GAP_S`] in that span.
pub fn to_series(flight: &Flight) -> Result<Series, IdentifyError> {
    let active: Vec<f64> = flight
        .commands
        .iter()
        .filter(|c| c.thrusters.iter().any(|&t| t != 0.0))
        .map(|c| c.time_s)
        .collect();
    let (Some(&first), Some(&last)) = (active.first(), active.last()) else {
        return Err(IdentifyError::Excitation {
            axis: "every axis".to_string(),
            detail: format!(
                "{}: every command is neutral (or the vehicle was disarmed)",
                flight.name
            ),
        });
    };
    let start_s = (first - MARGIN_BEFORE_S)
        .max(flight.attitude[0].time_s)
        .max(flight.velocity[0].time_s)
        .max(flight.commands[0].time_s);
    let end_s = (last + MARGIN_AFTER_S)
        .min(flight.attitude[flight.attitude.len() - 1].time_s)
        .min(flight.velocity[flight.velocity.len() - 1].time_s)
        .min(flight.commands[flight.commands.len() - 1].time_s);
    if end_s - start_s < 10.0 {
        return Err(IdentifyError::Excitation {
            axis: "every axis".to_string(),
            detail: format!(
                "{}: the commands and the state streams overlap for {:.1} s only",
                flight.name,
                (end_s - start_s).max(0.0)
            ),
        });
    }
    let times = |samples: &mut dyn Iterator<Item = f64>| samples.collect::<Vec<f64>>();
    check_gaps(
        &flight.name,
        "ATTITUDE",
        &times(&mut flight.attitude.iter().map(|s| s.time_s)),
        start_s,
        end_s,
    )?;
    check_gaps(
        &flight.name,
        "LOCAL_POSITION_NED",
        &times(&mut flight.velocity.iter().map(|s| s.time_s)),
        start_s,
        end_s,
    )?;
    let command_stream = match flight.link {
        super::log::LinkKind::ArduSub { .. } => "MANUAL_CONTROL",
        super::log::LinkKind::Hil => "HIL_ACTUATOR_CONTROLS",
    };
    check_gaps(
        &flight.name,
        command_stream,
        &times(&mut flight.commands.iter().map(|s| s.time_s)),
        start_s,
        end_s,
    )?;
    let count = ((end_s - start_s) / GRID_DT_S).floor() as usize + 1;
    let time_s: Vec<f64> = (0..count).map(|k| start_s + k as f64 * GRID_DT_S).collect();
    let yaw = unwrapped_yaw(&flight.attitude);
    let nu = time_s
        .iter()
        .map(|&t| body_velocity(t, &flight.attitude, &yaw, &flight.velocity))
        .collect();
    Ok(Series {
        name: flight.name.clone(),
        time_s,
        nu,
        commands: flight.commands.clone(),
        yaw_open_loop: flight.yaw_open_loop,
    })
}

/// Refuses a silence longer than [`MAX_GAP_S`] between `start_s` and `end_s`.
fn check_gaps(
    file: &str,
    stream: &str,
    times: &[f64],
    start_s: f64,
    end_s: f64,
) -> Result<(), IdentifyError> {
    let inside: Vec<f64> = times
        .iter()
        .copied()
        .filter(|&t| t >= start_s - MAX_GAP_S && t <= end_s + MAX_GAP_S)
        .collect();
    let mut previous = start_s;
    for &t in inside.iter().chain(std::iter::once(&end_s)) {
        if t - previous > MAX_GAP_S {
            return Err(IdentifyError::Gap {
                file: file.to_string(),
                stream: stream.to_string(),
                at_s: previous,
                length_s: t - previous,
            });
        }
        previous = previous.max(t);
    }
    Ok(())
}

/// ATTITUDE's yaw made continuous (no 2 pi steps), so that it interpolates.
fn unwrapped_yaw(attitude: &[AttitudeSample]) -> Vec<f64> {
    let mut out = Vec::with_capacity(attitude.len());
    let mut previous: Option<f64> = None;
    for sample in attitude {
        let yaw = match previous {
            None => sample.yaw_rad,
            Some(last) => last + auvpilot_core::maths::wrap_angle_rad(sample.yaw_rad - last),
        };
        out.push(yaw);
        previous = Some(yaw);
    }
    out
}

/// Linear interpolation of `value(k)` over sample times `times` at `t` (held at the ends).
fn interpolate(times: &[f64], t: f64, value: impl Fn(usize) -> f64) -> f64 {
    let after = times.partition_point(|&s| s <= t);
    if after == 0 {
        return value(0);
    }
    if after >= times.len() {
        return value(times.len() - 1);
    }
    let (t0, t1) = (times[after - 1], times[after]);
    let weight = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
    value(after - 1) * (1.0 - weight) + value(after) * weight
}

/// `nu = (u, v, r)` at `t`: the NED velocity turned into the body frame by the heading at `t`
/// (`u = vn cos psi + ve sin psi`, `v = -vn sin psi + ve cos psi`), `r` from ATTITUDE.
fn body_velocity(
    t: f64,
    attitude: &[AttitudeSample],
    yaw: &[f64],
    velocity: &[VelocitySample],
) -> [f64; 3] {
    let heading = interpolate_by(attitude, |s| s.time_s, t, |k| yaw[k]);
    let yaw_rate = interpolate_by(attitude, |s| s.time_s, t, |k| attitude[k].yaw_rate_rad_s);
    let north = interpolate_by(velocity, |s| s.time_s, t, |k| velocity[k].north_m_s);
    let east = interpolate_by(velocity, |s| s.time_s, t, |k| velocity[k].east_m_s);
    let (sin, cos) = heading.sin_cos();
    [
        north * cos + east * sin,
        -north * sin + east * cos,
        yaw_rate,
    ]
}

/// [`interpolate`] over samples of any kind, found by binary search on their time.
fn interpolate_by<S>(
    samples: &[S],
    time: impl Fn(&S) -> f64,
    t: f64,
    value: impl Fn(usize) -> f64,
) -> f64 {
    let after = samples.partition_point(|s| time(s) <= t);
    let from = after.saturating_sub(1);
    let to = (after + 1).min(samples.len());
    let times: Vec<f64> = samples[from..to].iter().map(&time).collect();
    interpolate(&times, t, |k| value(from + k))
}
