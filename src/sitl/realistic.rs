//! The realistic loop in-process, in lockstep: the plant integrates at `run.dt_s`; its sensor
//! streams sample on their own schedules and arrive late; the autopilot steps at
//! `run.control_rate_hz`, at each control instant (a tick carrying simulation time) fusing what
//! has arrived, predicting to the instant and commanding the thrusters, which the plant applies
//! through its thruster dynamics. Messages travel as the wire's types (f32 fields, ms stamps),
//! so the UDP transport gives the same bits.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::{Lockstep, RunOptions, RunOutcome, SitlError};
use crate::config::LoadedScenario;
use crate::output::table::{Align, TextTable};
use auvpilot_core::allocation::Allocation;
use auvpilot_core::guidance::{MissionItem, Reference};
use auvpilot_core::maths::wrap_angle_rad;
use auvpilot_core::nav::{Health, NavConfig, NavCounters, NavModel, Navigator, ThrustModel};
use auvpilot_core::pilot::{
    time_s_from_usec, time_usec_from_s, Setpoint, StateSample, StepOutput, CONTROL_CHANNELS,
};
use auvpilot_sim::sensors::SensorStreams;
use auvpilot_sim::{PlantState, VehicleSpec};

/// The realistic loop's own figures in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopFigures {
    pub control_rate_hz: f64,
    /// From this time on (the circle captured).
    pub capture_s: f64,
    /// True distance from the circle's centre minus its radius.
    pub radial_error_rms_m: f64,
    pub radial_error_max_m: f64,
    /// True heading against the circle's tangent at the vehicle.
    pub heading_error_rms_rad: f64,
    pub heading_error_max_rad: f64,
    /// Total variation per second of each thruster's normalised command, after capture.
    pub thruster_tv_per_s: Vec<f64>,
    /// The filter's estimate at the control instants against the truth, after capture.
    pub filter_position_error_rms_m: f64,
    pub filter_position_error_max_m: f64,
    pub filter_velocity_error_rms_m_s: f64,
    pub filter_heading_error_rms_rad: f64,
    pub filter_heading_error_max_rad: f64,
    /// Control instants without a flyable estimate (failsafe, zero thrust).
    pub failsafe_steps: u64,
    pub dead_reckoning_steps: u64,
    pub messages_fused: u64,
    pub out_of_sequence: u64,
    pub outliers: u64,
    pub rejected: u64,
    /// Refusals that widened the filter's gate, and runs of them that re-anchored a stream.
    pub inflations: u64,
    pub re_anchors: u64,
    /// Mean normalised innovation squared of the fused heading measurements (heading, yaw
    /// rate: 2 when consistent) and position ones (position, velocity: 4), the whole run.
    pub nis_heading_mean: Option<f64>,
    pub nis_position_mean: Option<f64>,
    /// The water current (north, east) after capture: the scenario's, the filter's estimate,
    /// the rms of their difference.
    pub current_true_mean_m_s: [f64; 2],
    pub current_estimated_mean_m_s: [f64; 2],
    pub current_error_rms_m_s: f64,
}

impl LoopFigures {
    pub fn render(&self) -> String {
        let mut out = format!(
            "Loop at {:.0} Hz, after {} s (truth against the circle; the filter's estimate against the truth):\n",
            self.control_rate_hz, self.capture_s
        );
        out.push_str(&self.error_table());
        out.push_str(&self.counts());
        out
    }

    /// The rms and max of each error, one row each.
    fn error_table(&self) -> String {
        let mut table = TextTable::new(&[
            ("error", Align::Left),
            ("rms", Align::Right),
            ("max", Align::Right),
        ]);
        let cells = |name: &str, rms: f64, max: Option<f64>| {
            [
                name.to_string(),
                format!("{rms:.4}"),
                max.map_or_else(String::new, |max| format!("{max:.4}")),
            ]
        };
        table
            .row(cells(
                "radial (m)",
                self.radial_error_rms_m,
                Some(self.radial_error_max_m),
            ))
            .row(cells(
                "heading (rad)",
                self.heading_error_rms_rad,
                Some(self.heading_error_max_rad),
            ))
            .row(cells(
                "filter position (m)",
                self.filter_position_error_rms_m,
                Some(self.filter_position_error_max_m),
            ))
            .row(cells(
                "filter velocity (m/s)",
                self.filter_velocity_error_rms_m_s,
                None,
            ))
            .row(cells(
                "filter heading (rad)",
                self.filter_heading_error_rms_rad,
                Some(self.filter_heading_error_max_rad),
            ));
        table.render("  ")
    }

    /// The thruster command variation and the failsafe and filter counts.
    fn counts(&self) -> String {
        let tv: Vec<String> = self
            .thruster_tv_per_s
            .iter()
            .map(|v| format!("{v:.3}"))
            .collect();
        let nis = |mean: Option<f64>| mean.map_or_else(|| "-".to_string(), |m| format!("{m:.2}"));
        let [true_north, true_east] = self.current_true_mean_m_s;
        let [north, east] = self.current_estimated_mean_m_s;
        format!(
            "Thruster command TV [{}] /s; failsafe {} and dead-reckoning {} control steps\n\
             Filter: {} fused, {} out of sequence, {} outliers, {} refused; {} inflations, {} \
             re-anchors; NIS mean heading {} (2 if consistent), position {} (4)\n\
             Current (N, E): true [{true_north:.3}, {true_east:.3}] m/s, estimated \
             [{north:.3}, {east:.3}] m/s, error rms {:.3} m/s\n",
            tv.join(", "),
            self.failsafe_steps,
            self.dead_reckoning_steps,
            self.messages_fused,
            self.out_of_sequence,
            self.outliers,
            self.rejected,
            self.inflations,
            self.re_anchors,
            nis(self.nis_heading_mean),
            nis(self.nis_position_mean),
            self.current_error_rms_m_s,
        )
    }
}

/// Means of the true and the estimated current and the rms of their difference.
#[derive(Debug, Clone, Copy, Default)]
struct CurrentRecord {
    true_sum: [f64; 2],
    estimated_sum: [f64; 2],
    error: RmsMax,
}

impl CurrentRecord {
    fn add(&mut self, true_ned: [f64; 2], estimated_ned: [f64; 2]) {
        for axis in 0..2 {
            self.true_sum[axis] += true_ned[axis];
            self.estimated_sum[axis] += estimated_ned[axis];
        }
        self.error
            .add((estimated_ned[0] - true_ned[0]).hypot(estimated_ned[1] - true_ned[1]));
    }

    fn means(&self) -> ([f64; 2], [f64; 2]) {
        let n = self.error.count.max(1) as f64;
        (
            self.true_sum.map(|sum| sum / n),
            self.estimated_sum.map(|sum| sum / n),
        )
    }
}

/// rms and max of a stream of magnitudes.
#[derive(Debug, Clone, Copy, Default)]
pub struct RmsMax {
    sum_squares: f64,
    max: f64,
    count: u64,
}

impl RmsMax {
    pub fn add(&mut self, value: f64) {
        self.sum_squares += value * value;
        self.max = self.max.max(value.abs());
        self.count += 1;
    }

    /// The largest magnitude added (0 when none was).
    pub fn max(&self) -> f64 {
        self.max
    }

    /// How many values were added.
    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn rms(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum_squares / self.count as f64).sqrt()
        }
    }
}

/// Accumulates [`LoopFigures`] from the truth, the estimate and the commands.
#[derive(Debug, Clone)]
pub struct LoopRecorder {
    circle: Option<([f64; 2], f64)>,
    capture_s: f64,
    radial: RmsMax,
    heading: RmsMax,
    filter_position: RmsMax,
    filter_velocity: RmsMax,
    filter_heading: RmsMax,
    previous_controls: Option<[f32; CONTROL_CHANNELS]>,
    total_variation: [f64; CONTROL_CHANNELS],
    first_s: Option<f64>,
    last_s: f64,
    channels: usize,
    current: CurrentRecord,
    pub failsafe_steps: u64,
    pub dead_reckoning_steps: u64,
}

impl LoopRecorder {
    pub fn new(loaded: &LoadedScenario, channels: usize) -> Self {
        let scenario = &loaded.scenario;
        let circle = scenario
            .autopilot
            .mission
            .items
            .iter()
            .find_map(|item| match item {
                MissionItem::Circle {
                    center_m, radius_m, ..
                } => Some((*center_m, *radius_m)),
                _ => None,
            });
        LoopRecorder {
            circle,
            capture_s: scenario
                .run
                .capture_s
                .unwrap_or(scenario.run.metric_start_s),
            radial: RmsMax::default(),
            heading: RmsMax::default(),
            filter_position: RmsMax::default(),
            filter_velocity: RmsMax::default(),
            filter_heading: RmsMax::default(),
            previous_controls: None,
            total_variation: [0.0; CONTROL_CHANNELS],
            first_s: None,
            last_s: 0.0,
            channels,
            current: CurrentRecord::default(),
            failsafe_steps: 0,
            dead_reckoning_steps: 0,
        }
    }

    /// One control instant: the truth, the reference, the estimate flown on (if any), the
    /// commands sent.
    pub fn record(
        &mut self,
        time_s: f64,
        truth: &PlantState,
        reference: &Reference,
        estimate: Option<&StateSample>,
        controls: &[f32; CONTROL_CHANNELS],
    ) {
        if time_s < self.capture_s {
            return;
        }
        self.first_s.get_or_insert(time_s);
        self.last_s = time_s;
        let eta = &truth.eta_ned;
        if let Some((center, radius)) = self.circle {
            let (dn, de) = (eta[0] - center[0], eta[1] - center[1]);
            self.radial.add(dn.hypot(de) - radius);
            // The tangent at the vehicle, in the direction the reference moves.
            let (mut tn, mut te) = (-de, dn);
            if tn * reference.eta_dot[0] + te * reference.eta_dot[1] < 0.0 {
                (tn, te) = (-tn, -te);
            }
            self.heading.add(wrap_angle_rad(eta[2] - te.atan2(tn)));
        }
        if let Some(estimate) = estimate {
            let (sin, cos) = eta[2].sin_cos();
            let nu = &truth.nu_body;
            let (vn, ve) = (cos * nu[0] - sin * nu[1], sin * nu[0] + cos * nu[1]);
            self.filter_position
                .add((estimate.north_m - eta[0]).hypot(estimate.east_m - eta[1]));
            self.filter_velocity
                .add((estimate.north_velocity_m_s - vn).hypot(estimate.east_velocity_m_s - ve));
            self.filter_heading
                .add(wrap_angle_rad(estimate.yaw_rad - eta[2]));
        }
        if let Some(previous) = &self.previous_controls {
            for channel in 0..self.channels {
                self.total_variation[channel] +=
                    f64::from((controls[channel] - previous[channel]).abs());
            }
        }
        self.previous_controls = Some(*controls);
    }

    /// One control instant's water current: the scenario's and, when the filter has one, the
    /// filter's estimate.
    pub fn record_current(&mut self, time_s: f64, true_ned: [f64; 2], estimated: Option<[f64; 2]>) {
        if let (true, Some(estimated)) = (time_s >= self.capture_s, estimated) {
            self.current.add(true_ned, estimated);
        }
    }

    pub fn figures(&self, control_rate_hz: f64, nav: &NavCounters) -> LoopFigures {
        let (current_true, current_estimated) = self.current.means();
        let span = self.first_s.map_or(0.0, |first| self.last_s - first);
        let per_second = |tv: f64| if span > 0.0 { tv / span } else { 0.0 };
        LoopFigures {
            control_rate_hz,
            capture_s: self.capture_s,
            radial_error_rms_m: self.radial.rms(),
            radial_error_max_m: self.radial.max,
            heading_error_rms_rad: self.heading.rms(),
            heading_error_max_rad: self.heading.max,
            thruster_tv_per_s: self.total_variation[..self.channels]
                .iter()
                .map(|tv| per_second(*tv))
                .collect(),
            filter_position_error_rms_m: self.filter_position.rms(),
            filter_position_error_max_m: self.filter_position.max,
            filter_velocity_error_rms_m_s: self.filter_velocity.rms(),
            filter_heading_error_rms_rad: self.filter_heading.rms(),
            filter_heading_error_max_rad: self.filter_heading.max,
            failsafe_steps: self.failsafe_steps,
            dead_reckoning_steps: self.dead_reckoning_steps,
            messages_fused: nav.filter.fused,
            out_of_sequence: nav.filter.out_of_sequence,
            outliers: nav.filter.outliers,
            rejected: nav.rejected(),
            inflations: nav.filter.inflations,
            re_anchors: nav.filter.resets,
            nis_heading_mean: nav.filter.nis[0].mean(),
            nis_position_mean: nav.filter.nis[1].mean(),
            current_true_mean_m_s: current_true,
            current_estimated_mean_m_s: current_estimated,
            current_error_rms_m_s: self.current.error.rms(),
        }
    }
}

/// The autopilot's navigator: the vehicle's model, the allocation, and the scenario's
/// `[navigation]`.
pub fn navigator_for(
    config: NavConfig,
    vehicle: &VehicleSpec,
    allocation: Allocation,
) -> Navigator {
    Navigator::new(
        config,
        NavModel::from_spec(vehicle),
        ThrustModel {
            allocation,
            time_constant_s: config.thruster_time_constant_s,
            dead_band: config.thruster_dead_band,
            rate_limit_per_s: config.thruster_rate_limit_per_s,
        },
    )
}

/// The control side of one control instant: fuse nothing more (the caller delivered the
/// messages), check health, estimate, step the pilot, remember the command.
pub struct ControlStep {
    pub output: StepOutput,
    /// The estimate at the instant (the controller flew on the one `lead_s` ahead of it).
    pub estimate: Option<StateSample>,
    /// The filter's water current (north, east) at the instant.
    pub current_ned_m_s: Option<[f64; 2]>,
    pub health: Health,
}

/// Runs the pilot at `time_s` on the navigator's estimate (zero thrust when it is not flyable
/// or the controller refuses).
pub fn control_at(
    navigator: &mut Navigator,
    pilot: &mut auvpilot_core::pilot::Pilot,
    time_s: f64,
    last_reference: &Reference,
) -> Result<ControlStep, SitlError> {
    let time_usec = time_usec_from_s(time_s);
    let health = navigator.health(time_s);
    let lead_s = navigator.config().lead_s();
    let estimates = health
        .is_flyable()
        .then(|| navigator.estimates(time_s, lead_s))
        .flatten();
    // The current the filter has learnt, for the controller's model feed-forward (the
    // commands do not move it: the same figure after `on_command`).
    let current_ned_m_s = navigator.current_estimate();
    let output = match &estimates {
        Some((_, ahead)) => pilot.step(ahead, current_ned_m_s)?,
        None => StepOutput {
            setpoint: Setpoint::zero(time_usec),
            guidance: auvpilot_core::guidance::GuidanceSample {
                reference: *last_reference,
                mission_index: None,
                finished: false,
            },
        },
    };
    navigator.on_command(time_s, &output.setpoint.controls);
    Ok(ControlStep {
        output,
        estimate: estimates.map(|(now, _)| now),
        current_ned_m_s,
        health,
    })
}

/// What the realistic loop adds to the shared [`Lockstep`]: the navigator between the plant and
/// the pilot, the sensor streams that feed it, and the loop's own figures.
struct RealisticLoop {
    navigator: Navigator,
    streams: SensorStreams,
    ideal_sensors: bool,
    steps_per_control: u64,
    control_rate_hz: f64,
    last_reference: Reference,
    recorder: LoopRecorder,
}

impl RealisticLoop {
    fn new(loaded: &LoadedScenario, run: &Lockstep) -> Self {
        let scenario = &loaded.scenario;
        // The filter models the thrust through the autopilot's allocation (its vehicle file),
        // not the plant's: with a `[plant]` vehicle the two differ.
        let allocation = &run.pilot.allocation;
        let steps_per_control = scenario.steps_per_control();
        RealisticLoop {
            navigator: navigator_for(
                scenario.autopilot.navigation,
                &loaded.vehicle,
                allocation.clone(),
            ),
            streams: SensorStreams::new(&scenario.plant.sensors, scenario.plant.environment.seed),
            ideal_sensors: scenario.plant.sensors.is_ideal(),
            steps_per_control,
            control_rate_hz: 1.0 / (steps_per_control as f64 * scenario.plant.dt_s),
            last_reference: Reference::hold(Vector3::from(scenario.plant.initial.eta)),
            recorder: LoopRecorder::new(loaded, allocation.channels),
        }
    }

    /// The sensor streams sample the truth when a sample is due.
    fn sample_sensors(&mut self, run: &mut Lockstep, time_s: f64) {
        if !self.ideal_sensors && time_s + 1e-9 >= self.streams.next_sample_s() {
            let truth = run.simulator.measure();
            self.streams.sample(time_s, &truth);
        }
    }

    /// What has arrived at the tick reaches the navigator: the full state (unless lost), or
    /// the sensor messages due.
    fn receive(&mut self, run: &mut Lockstep, time_s: f64) {
        let navigator = &mut self.navigator;
        if self.ideal_sensors {
            let measured = run.simulator.measure();
            let lost = run.simulator.environment.sample_lost();
            if !lost || run.held.is_none() {
                navigator.on_full_state(&super::state_sample(&measured));
            }
        } else {
            self.streams.deliver_due(time_s, |message| {
                navigator.on_message(&crate::endpoint::stream_message(message));
            });
        }
    }

    /// The control tick at `time_s`: what has arrived, then the control step at this instant,
    /// whose setpoint the thrusters hold until the next tick.
    fn tick(&mut self, run: &mut Lockstep, time_s: f64) -> Result<(), SitlError> {
        self.receive(run, time_s);
        // The autopilot's instant as the wire's AUV_LOCKSTEP_TICK carries it (whole us), so
        // that the UDP lockstep gives the same bits.
        let instant_s = time_s_from_usec(time_usec_from_s(time_s));
        let step = control_at(
            &mut self.navigator,
            &mut run.pilot,
            instant_s,
            &self.last_reference,
        )?;
        match step.health {
            Health::Good => {}
            Health::DeadReckoning { .. } => self.recorder.dead_reckoning_steps += 1,
            _ => self.recorder.failsafe_steps += 1,
        }
        self.last_reference = step.output.guidance.reference;
        // The filter's error is judged at the instant itself.
        self.recorder.record(
            time_s,
            run.simulator.state(),
            &step.output.guidance.reference,
            step.estimate.as_ref(),
            &step.output.setpoint.controls,
        );
        let true_current = run.simulator.environment.current_ned();
        self.recorder
            .record_current(time_s, true_current, step.current_ned_m_s);
        run.held = Some(step.output);
        Ok(())
    }

    fn figures(&self) -> LoopFigures {
        let counters = self.navigator.counters();
        self.recorder.figures(self.control_rate_hz, &counters)
    }
}

/// Runs a realistic-loop scenario in-process.
pub fn run_realistic(
    loaded: &LoadedScenario,
    options: RunOptions,
) -> Result<RunOutcome, SitlError> {
    let mut run = Lockstep::new(loaded, options)?;
    let mut realistic = RealisticLoop::new(loaded, &run);
    for index in 0..run.steps {
        let time_s = run.simulator.time_s();
        realistic.sample_sensors(&mut run, time_s);
        if index.is_multiple_of(realistic.steps_per_control) {
            realistic.tick(&mut run, time_s)?;
        }
        run.apply_held(index, time_s);
    }
    let mut outcome = run.finish(loaded);
    outcome.report.realistic_loop = Some(realistic.figures());
    Ok(outcome)
}
