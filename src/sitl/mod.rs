//! The headless SITL run: the simulator and the autopilot in lockstep, a report at the end.
//! The in-process transport passes the same `StateSample`/`Setpoint` structs the vehicle link
//! carries (AUV_STATE's f64 fields and microsecond stamps, made by `endpoint::state_sample`;
//! f32 thruster commands), so it rounds exactly as MAVLink does and the UDP lockstep gives the
//! same bits.

pub mod figures;
pub mod metrics;
pub mod paper;
pub mod realistic;
pub mod report;
pub mod udp;

use std::time::Instant;

use nalgebra::{Matrix3, Vector3};

use crate::config::LoadedScenario;
use crate::endpoint::state_sample;
use auvpilot_core::control::{pose_error, ControlError, TrackingError, VehicleState};
use auvpilot_core::guidance::Reference;
use auvpilot_core::maths::rotation;
use auvpilot_core::pilot::{Pilot, StepOutput};
use auvpilot_sim::{PlantState, Simulator, VehicleError};
use metrics::MetricsAccumulator;
use report::{Report, ReportHeader, RunTransport, TraceRow};

#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
    #[error("{0}")]
    Transport(String),
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    pub report: Report,
    pub trace: Vec<TraceRow>,
}

/// Everything a run needs, built from a scenario: the simulator and the pilot.
pub struct RunSetup {
    pub simulator: Simulator,
    pub pilot: Pilot,
    pub steps: u64,
}

impl RunSetup {
    pub fn new(loaded: &LoadedScenario) -> Result<Self, SitlError> {
        let scenario = &loaded.scenario;
        let initial = PlantState {
            eta_ned: Vector3::from(scenario.plant.initial.eta),
            nu_body: Vector3::from(scenario.plant.initial.nu),
        };
        // The plant flies its own vehicle; the pilot (below) the autopilot's model of it.
        let simulator = Simulator::new(
            &loaded.plant_vehicle,
            scenario.plant.environment.clone(),
            initial,
            scenario.plant.dt_s,
        )?;
        let pilot = loaded.pilot()?;
        let steps = (scenario.run.duration_s / scenario.plant.dt_s).round() as u64;
        Ok(RunSetup {
            simulator,
            pilot,
            steps,
        })
    }
}

/// Collects metrics and the decimated trace from the truth and the pilot's outputs.
pub struct RunRecorder {
    pub metrics: MetricsAccumulator,
    pub trace: Vec<TraceRow>,
    trace_every: u64,
    lambda: f64,
}

impl RunRecorder {
    pub fn new(loaded: &LoadedScenario, steps: u64) -> Self {
        let run = &loaded.scenario.run;
        let trace_every = u64::from(run.trace_every);
        RunRecorder {
            metrics: MetricsAccumulator::new(
                loaded.scenario.plant.dt_s,
                run.metric_start_s,
                run.quiet_window_s,
            ),
            trace: Vec::with_capacity((steps / trace_every + 2) as usize),
            trace_every,
            lambda: loaded.scenario.autopilot.controller.lambda,
        }
    }

    /// Records step `index` at `time_s`: `truth` is the plant's state at that time.
    // Each argument is one thing the report needs from a different owner (truth from the
    // simulator, outputs from the pilot); a struct bundling them would be built every step.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn record(
        &mut self,
        index: u64,
        time_s: f64,
        truth: &PlantState,
        output: &StepOutput,
        gain: &Vector3<f64>,
        sliding_surface: &Vector3<f64>,
        simulator: &Simulator,
    ) {
        let reference = &output.guidance.reference;
        // Metrics need only the pose error; the full tracking error only for trace rows.
        let error = pose_error(&truth.eta_ned, reference);
        let setpoint = &output.setpoint;
        self.metrics
            .record(time_s, &error, &setpoint.wrench, gain, setpoint.saturated);
        if index.is_multiple_of(self.trace_every) {
            let tracking =
                TrackingError::new(&VehicleState::new(truth.eta_ned, truth.nu_body), reference);
            let lumped =
                lumped_disturbance(simulator, time_s, truth, reference, &tracking, self.lambda);
            self.trace.push(TraceRow {
                time_s,
                eta: truth.eta_ned.into(),
                eta_reference: reference.eta.into(),
                error: tracking.error.into(),
                nu: truth.nu_body.into(),
                tau: setpoint.wrench.into(),
                sliding_surface: (*sliding_surface).into(),
                gain: (*gain).into(),
                lumped_disturbance: lumped.abs().into(),
                saturated: setpoint.saturated,
            });
        }
    }
}

/// `d` of eq. (23): `J_dot nu + J M^-1 (tau_E - C nu - D nu) - eta_d_ddot + Lambda e_dot`.
fn lumped_disturbance(
    simulator: &Simulator,
    time_s: f64,
    truth: &PlantState,
    reference: &Reference,
    tracking: &TrackingError,
    lambda: f64,
) -> Vector3<f64> {
    let yaw = truth.eta_ned[2];
    let yaw_rate = truth.nu_body[2];
    let (sin, cos) = yaw.sin_cos();
    let rotation_rate = Matrix3::new(-sin, -cos, 0.0, cos, -sin, 0.0, 0.0, 0.0, 0.0) * yaw_rate;
    // The plant's acceleration without thrust: M^-1 (tau_E - C nu - D nu).
    let unforced = simulator.plant.derivative(
        truth,
        &Vector3::zeros(),
        &simulator.environment.disturbance_force(time_s),
        &simulator.environment.current_ned(),
    );
    rotation_rate * truth.nu_body + rotation(yaw) * unforced.nu_body - reference.eta_ddot
        + tracking.error_rate * lambda
}

/// Options of one run.
#[derive(Default)]
pub struct RunOptions<'a> {
    /// Called now and then with (steps done, steps in all).
    pub progress: Option<&'a mut dyn FnMut(u64, u64)>,
}

/// What both in-process loops share: the plant, the pilot, the recorder, the setpoint the
/// thrusters hold (a lost sample, or a plant step between control ticks, leaves it in place),
/// the progress calls and the report.
pub(crate) struct Lockstep<'a> {
    pub simulator: Simulator,
    pub pilot: Pilot,
    pub steps: u64,
    pub recorder: RunRecorder,
    pub held: Option<StepOutput>,
    channels: usize,
    options: RunOptions<'a>,
    progress_every: u64,
    // Steps until the next progress call (a countdown, not a 64-bit division every step).
    progress_in: u64,
    started: Instant,
}

impl<'a> Lockstep<'a> {
    pub fn new(loaded: &LoadedScenario, options: RunOptions<'a>) -> Result<Self, SitlError> {
        let RunSetup {
            simulator,
            pilot,
            steps,
        } = RunSetup::new(loaded)?;
        Ok(Lockstep {
            recorder: RunRecorder::new(loaded, steps),
            channels: simulator.allocation.channels,
            simulator,
            pilot,
            steps,
            held: None,
            options,
            progress_every: (steps / 100).max(1),
            progress_in: 0,
            started: Instant::now(),
        })
    }

    /// The end of plant step `index` (at `time_s`): records it with the held setpoint, applies
    /// that setpoint for the step, and reports progress every hundredth of the run.
    #[inline]
    pub fn apply_held(&mut self, index: u64, time_s: f64) {
        let Some(output) = &self.held else {
            unreachable!("a setpoint is held from the first step on")
        };
        let telemetry = self.pilot.controller.telemetry_ref();
        self.recorder.record(
            index,
            time_s,
            self.simulator.state(),
            output,
            &telemetry.adaptive_gain,
            &telemetry.sliding_surface,
            &self.simulator,
        );
        self.simulator
            .step_with_commands(&output.setpoint.controls[..self.channels]);
        if self.progress_in == 0 {
            self.progress_in = self.progress_every;
            if let Some(progress) = self.options.progress.as_mut() {
                progress(index, self.steps);
            }
        }
        self.progress_in -= 1;
    }

    /// The last progress call and the run's report (in-process transport).
    pub fn finish(mut self, loaded: &LoadedScenario) -> RunOutcome {
        let wall_time_s = self.started.elapsed().as_secs_f64();
        if let Some(progress) = self.options.progress.as_mut() {
            progress(self.steps, self.steps);
        }
        let header = ReportHeader::of(loaded, RunTransport::Inproc);
        let summary = self.recorder.metrics.summary();
        RunOutcome {
            report: Report::new(&header, &summary, self.steps, wall_time_s),
            trace: self.recorder.trace,
        }
    }
}

/// Runs `loaded` in-process, in lockstep, at full CPU speed.
pub fn run_inprocess(
    loaded: &LoadedScenario,
    options: RunOptions,
) -> Result<RunOutcome, SitlError> {
    if !loaded.scenario.is_ideal_loop() {
        return realistic::run_realistic(loaded, options);
    }
    let mut run = Lockstep::new(loaded, options)?;
    for index in 0..run.steps {
        let time_s = run.simulator.time_s();
        let measured = run.simulator.measure();
        let lost = run.simulator.environment.sample_lost();
        // A lost sample never reaches the controller: the thrusters hold the last setpoint.
        // (The pilot's output is written straight into `held`: no further copies per step.)
        if !lost || run.held.is_none() {
            run.held = Some(run.pilot.step(&state_sample(&measured), None)?);
        }
        run.apply_held(index, time_s);
    }
    Ok(run.finish(loaded))
}
