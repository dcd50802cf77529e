//! The vehicle side of the autopilot as a sans-IO state machine: a state sample in (exactly
//! what the vehicle link carries), a thruster setpoint out. Guidance, the controller and the
//! allocation run here, on the time the state carries; the links and the SITL runner only move
//! these structs.

use nalgebra::Vector3;

use crate::allocation::Allocation;
use crate::control::{ControlError, Controller, ControllerConfig, VehicleState};
use crate::guidance::join::Join;
use crate::guidance::{GuidanceSample, Reference, Trajectory};
use crate::maths::{rotation_from, SinCosGrid, Wrench};
use crate::nav::NavModel;

/// Number of actuator channels HIL_ACTUATOR_CONTROLS carries.
pub const CONTROL_CHANNELS: usize = 16;

/// One state sample as the vehicle link carries it. The bundled simulator sends our dialect's
/// AUV_STATE (double-precision pose, time in microseconds) next to the standard ATTITUDE and
/// LOCAL_POSITION_NED; a bridge that only sends the standard pair gives f32 values and ms stamps.
/// The in-process SITL rounds through this struct exactly as AUV_STATE does, so that a socket is
/// the only difference between the transports. (f32 positions would not do for the controller:
/// at 100 m their 7.6 um steps alone add about 7 N/s of total variation to the wrench.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    pub time_usec: u64,
    pub north_m: f64,
    pub east_m: f64,
    pub yaw_rad: f64,
    pub north_velocity_m_s: f64,
    pub east_velocity_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

impl StateSample {
    #[inline]
    pub fn time_s(&self) -> f64 {
        time_s_from_usec(self.time_usec)
    }

    pub fn is_finite(&self) -> bool {
        [
            self.north_m,
            self.east_m,
            self.north_velocity_m_s,
            self.east_velocity_m_s,
            self.yaw_rad,
            self.yaw_rate_rad_s,
        ]
        .iter()
        .all(|v| v.is_finite())
    }

    /// `eta` and `nu = J(psi)^T [vx, vy, r]` from the sample, `J(psi)` by `SinCosGrid` (the
    /// same bits as the pilot's step, which keeps its grid from sample to sample).
    pub fn vehicle_state(&self) -> VehicleState {
        self.vehicle_state_with_heading(SinCosGrid::new().sin_cos(self.yaw_rad))
    }

    /// As `vehicle_state`, with `(sin psi, cos psi)` of the sample's heading already known.
    #[inline]
    pub fn vehicle_state_with_heading(&self, heading_sin_cos: (f64, f64)) -> VehicleState {
        let (sin, cos) = heading_sin_cos;
        let (north, east) = (self.north_velocity_m_s, self.east_velocity_m_s);
        VehicleState {
            eta_ned: Vector3::new(self.north_m, self.east_m, self.yaw_rad),
            // J(psi)^T of eq. (2) written out (a full 3x3 product would multiply six zeros).
            nu_body: Vector3::new(
                cos * north + sin * east,
                -sin * north + cos * east,
                self.yaw_rate_rad_s,
            ),
            rotation: rotation_from(sin, cos),
            model_force_body: None,
        }
    }
}

/// A state time in seconds as the link carries it, whole microseconds (rounded to nearest, half
/// up; negative and NaN times are 0, times beyond `u64` saturate): the one conversion from
/// seconds that both ends of the vehicle link, the filter and the SITL runners use.
#[inline]
pub fn time_usec_from_s(time_s: f64) -> u64 {
    round_to_u64(time_s * 1e6)
}

/// A state time in microseconds as seconds: the one conversion back (exact below 2^53 us, some
/// 285 years).
#[inline]
pub fn time_s_from_usec(time_usec: u64) -> f64 {
    time_usec as f64 / 1e6
}

/// `value.round() as u64`, bit for bit, without the call to libm's `round` (baseline x86-64 has
/// no rounding instruction; this runs once per state sample). The cast truncates and
/// saturates; below 2^52 the fraction `value - trunc` is exact, above it `value` is integral.
#[inline]
fn round_to_u64(value: f64) -> u64 {
    let truncated = value as u64;
    if value - truncated as f64 >= 0.5 {
        truncated.saturating_add(1)
    } else {
        truncated
    }
}

/// A thruster setpoint as HIL_ACTUATOR_CONTROLS carries it, plus the wrench it stands for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// The state time it answers, in microseconds.
    pub time_usec: u64,
    /// Normalised thruster commands in [-1, 1].
    pub controls: [f32; CONTROL_CHANNELS],
    /// The wrench the controller asked for (before allocation limits).
    pub wrench: Wrench,
    pub saturated: bool,
    /// The reference the controller tracked for this setpoint (none: no control step ran, the
    /// thrusters are off). The link reports it as POSITION_TARGET_LOCAL_NED, so a plant can
    /// measure the truth against what was flown rather than against a mission it never saw.
    pub reference: Option<Reference>,
}

impl Setpoint {
    /// All thrusters off.
    pub fn zero(time_usec: u64) -> Self {
        Setpoint {
            time_usec,
            controls: [0.0; CONTROL_CHANNELS],
            wrench: Wrench::zeros(),
            saturated: false,
            reference: None,
        }
    }
}

/// What one control step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    pub setpoint: Setpoint,
    pub guidance: GuidanceSample,
}

/// Guidance + controller + allocation.
#[derive(Debug, Clone)]
pub struct Pilot {
    pub controller: Controller,
    pub allocation: Allocation,
    plant_inertia_diag: Vector3<f64>,
    trajectory: Trajectory,
    /// Join duration (0 = off); a join is built at the first step on a new trajectory.
    join_time_s: f64,
    join_pending: bool,
    join: Option<Join>,
    /// `sin_cos` of the sample heading and of the reference's path phase, remembered on a grid
    /// from step to step: the two `sin_cos` calls were a tenth of a control step. (Values depend
    /// only on the angles, so a fresh pilot computes the same bits.)
    heading_sin_cos: SinCosGrid,
    phase_sin_cos: SinCosGrid,
    /// The vehicle file's hydrodynamic model, for the feed-forward (none: no feed-forward).
    model: Option<NavModel>,
    /// `controller.model_feedforward`: the share of the model's force fed forward.
    model_feedforward: f64,
}

impl Pilot {
    pub fn new(
        controller_config: &ControllerConfig,
        allocation: Allocation,
        plant_inertia_diag: Vector3<f64>,
        trajectory: Trajectory,
        join_time_s: f64,
    ) -> Self {
        Pilot {
            controller: Controller::new(controller_config, plant_inertia_diag),
            allocation,
            plant_inertia_diag,
            trajectory,
            join_time_s,
            join_pending: join_time_s > 0.0,
            join: None,
            heading_sin_cos: SinCosGrid::new(),
            phase_sin_cos: SinCosGrid::new(),
            model: None,
            model_feedforward: controller_config.model_feedforward,
        }
    }

    /// The vehicle's hydrodynamic model for `controller.model_feedforward` (the vehicle file's,
    /// as the navigation filter has it).
    pub fn with_model(mut self, model: NavModel) -> Self {
        self.model = Some(model);
        self
    }

    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// Flies `trajectory` from the next step on, joined from wherever the vehicle then is.
    pub fn set_trajectory(&mut self, trajectory: Trajectory) {
        self.trajectory = trajectory;
        self.join_pending = self.join_time_s > 0.0;
        self.join = None;
    }

    pub fn set_join_time(&mut self, join_time_s: f64) {
        self.join_time_s = join_time_s;
    }

    pub fn plant_inertia_diag(&self) -> Vector3<f64> {
        self.plant_inertia_diag
    }

    /// New gains, effective from the next step.
    pub fn reconfigure(&mut self, config: &ControllerConfig) {
        self.controller.reconfigure(config, self.plant_inertia_diag);
        self.model_feedforward = config.model_feedforward;
    }

    /// One control step for `sample`, tracking the current trajectory. `current_ned_m_s` is the
    /// water current (north, east) the navigation filter estimates at the sample (none: still
    /// water, or no filter); only the model feed-forward uses it.
    #[inline]
    pub fn step(
        &mut self,
        sample: &StateSample,
        current_ned_m_s: Option<[f64; 2]>,
    ) -> Result<StepOutput, ControlError> {
        let time_s = sample.time_s();
        let mut guidance = self.trajectory.sample_with(time_s, &mut self.phase_sin_cos);
        if self.join_pending {
            self.join_pending = false;
            self.start_join(sample, &guidance.reference);
        }
        if let Some(join) = &self.join {
            if time_s < join.end_time_s() {
                guidance.reference = join.apply(time_s, &guidance.reference);
            } else {
                self.join = None;
            }
        }
        // `track` by reference and `guidance` moved into the output only at the end: moving it
        // into `step_with_reference` first copied it while its stores were still in flight.
        let setpoint = self.track(sample, &guidance.reference, current_ned_m_s)?;
        Ok(StepOutput { setpoint, guidance })
    }

    /// The configured join (`join_time_s`) from the vehicle at `sample` onto `reference`; none
    /// when the trajectory is in its own join from the vehicle's motion already (a mission
    /// started from the ground is not joined twice).
    #[cold]
    fn start_join(&mut self, sample: &StateSample, reference: &Reference) {
        let time_s = sample.time_s();
        if self.trajectory.joining_at(time_s) {
            return;
        }
        let state = self.vehicle_state(sample);
        self.join = Some(Join::new(
            time_s,
            self.join_time_s,
            &state.eta_ned,
            &state.nu_body,
            reference,
        ));
    }

    /// One control step tracking a given reference (HOLD, the join, ...); `current_ned_m_s` as
    /// for [`Pilot::step`].
    #[inline]
    pub fn step_with_reference(
        &mut self,
        sample: &StateSample,
        guidance: GuidanceSample,
        current_ned_m_s: Option<[f64; 2]>,
    ) -> Result<StepOutput, ControlError> {
        let setpoint = self.track(sample, &guidance.reference, current_ned_m_s)?;
        Ok(StepOutput { setpoint, guidance })
    }

    /// The controller and the allocation for `sample` and `reference`.
    #[inline]
    fn track(
        &mut self,
        sample: &StateSample,
        reference: &Reference,
        current_ned_m_s: Option<[f64; 2]>,
    ) -> Result<Setpoint, ControlError> {
        let mut state = self.vehicle_state(sample);
        state.model_force_body = self.model_force(&state, current_ned_m_s);
        let wrench = self.controller.step(sample.time_s(), &state, reference)?;
        Ok(Setpoint {
            reference: Some(*reference),
            ..self.setpoint_for(sample.time_usec, &wrench)
        })
    }

    /// The sample's state, with `J(psi)` from the remembered grid.
    #[inline]
    fn vehicle_state(&mut self, sample: &StateSample) -> VehicleState {
        sample.vehicle_state_with_heading(self.heading_sin_cos.sin_cos(sample.yaw_rad))
    }

    /// The feed-forward of `controller.model_feedforward`: the model's hydrodynamic force at the
    /// velocity through the water `nu_r = nu - J(psi)^T [c_N, c_E, 0]` (Fossen 2011, sec. 10.3,
    /// as the plant and the filter have it), so that the Munk moment `(m22 - m11) u_r v_r` and
    /// the drag of heading into a current are the model's to cancel, not the adaptation's to
    /// chase once a lap. None when off or without a model.
    #[inline]
    fn model_force(
        &self,
        state: &VehicleState,
        current_ned_m_s: Option<[f64; 2]>,
    ) -> Option<Vector3<f64>> {
        let model = self
            .model
            .as_ref()
            .filter(|_| self.model_feedforward > 0.0)?;
        let [north, east] = current_ned_m_s.unwrap_or([0.0, 0.0]);
        let current_body = state.rotation.transpose() * Vector3::new(north, east, 0.0);
        let nu_r = state.nu_body - current_body;
        Some(model.hydrodynamic_force(&nu_r) * self.model_feedforward)
    }

    /// Allocates `wrench` and packs the commands as the link carries them (f32).
    #[inline]
    pub fn setpoint_for(&self, time_usec: u64, wrench: &Wrench) -> Setpoint {
        let allocated = self.allocation.allocate(wrench);
        let mut controls = [0.0f32; CONTROL_CHANNELS];
        for (channel, command) in controls.iter_mut().zip(allocated.commands.iter()) {
            *channel = *command as f32;
        }
        Setpoint {
            time_usec,
            controls,
            wrench: *wrench,
            saturated: allocated.saturated,
            reference: None,
        }
    }
}

/// The reference a HOLD keeps: the given pose, standing still.
pub fn hold_reference(pose: Vector3<f64>) -> GuidanceSample {
    GuidanceSample {
        reference: Reference::hold(pose),
        mission_index: None,
        finished: true,
    }
}

#[cfg(test)]
mod feedforward_tests {
    use nalgebra::Vector3;

    use super::{hold_reference, Pilot, StateSample};
    use crate::allocation::Allocation;
    use crate::control::{ControllerConfig, ControllerKind};
    use crate::guidance::{GuidanceConfig, Trajectory};
    use crate::maths::Wrench;
    use crate::nav::NavModel;
    use crate::vehicle::VehicleSpec;

    fn bluerov2() -> VehicleSpec {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        VehicleSpec::from_file(&root.join("sim/vehicles/bluerov2_t200.toml")).unwrap()
    }

    /// A fresh BlueROV2 pilot flying ci-dlasmc with `model_feedforward = share`.
    fn pilot(share: f64, with_model: bool) -> Pilot {
        let vehicle = bluerov2();
        let config = ControllerConfig {
            kind: ControllerKind::CiDlasmc,
            model_feedforward: share,
            ..ControllerConfig::default()
        };
        let trajectory = Trajectory::build(&[], &GuidanceConfig::default(), 0.0, None);
        let pilot = Pilot::new(
            &config,
            Allocation::from_spec(&vehicle.actuator).unwrap(),
            vehicle.inertia_diag(),
            trajectory,
            0.0,
        );
        if with_model {
            pilot.with_model(NavModel::from_spec(&vehicle))
        } else {
            pilot
        }
    }

    /// Heading east (psi = pi/2), surging at 0.5 m/s over ground and sliding 0.1 m/s to
    /// starboard (south), not turning; held at its own pose, so the law's part is the same for
    /// every pilot at its first step.
    fn sample() -> StateSample {
        StateSample {
            time_usec: 1_000_000,
            north_m: 1.0,
            east_m: 2.0,
            yaw_rad: std::f64::consts::FRAC_PI_2,
            north_velocity_m_s: -0.1,
            east_velocity_m_s: 0.5,
            yaw_rate_rad_s: 0.0,
        }
    }

    fn wrench(pilot: &mut Pilot, current_ned_m_s: Option<[f64; 2]>) -> Wrench {
        let hold = hold_reference(Vector3::new(1.0, 2.0, std::f64::consts::FRAC_PI_2));
        let output = pilot.step_with_reference(&sample(), hold, current_ned_m_s);
        output.unwrap().setpoint.wrench
    }

    /// Given the filter's current, the wrench gains the model's force at the velocity through
    /// the water: a 0.3 m/s current towards the west, seen from a vehicle heading east, is a
    /// head current, so `nu_r = (0.8, 0.1, 0)` and the Munk moment to cancel is
    /// `(m22 - m11) u_r v_r = 7.2 * 0.08` N m, not the `7.2 * 0.05` of the velocity over ground.
    #[test]
    fn the_feed_forward_cancels_the_munk_moment_of_the_velocity_through_the_water() {
        let vehicle = bluerov2();
        let h = &vehicle.hydrodynamics;
        let munk_kg = (vehicle.mass_kg - h.y_vdot) - (vehicle.mass_kg - h.x_udot);
        assert!((munk_kg - 7.2).abs() < 1e-12);
        let head_current = Some([0.0, -0.3]);
        let law = wrench(&mut pilot(0.0, true), head_current);
        let fed = wrench(&mut pilot(1.0, true), head_current) - law;
        let (u_r, v_r) = (0.8, 0.1);
        assert!((fed[2] - munk_kg * u_r * v_r).abs() < 1e-9, "{fed}");
        // Surge: the drag of 0.8 m/s through the water (C's surge row is -m22 v r = 0).
        let drag_n = -h.x_u * u_r - h.x_uu * u_r * u_r;
        assert!((fed[0] - drag_n).abs() < 1e-9, "{fed}");
        // Sway: the drag of the sliding plus m11 u r = 0.
        let sway_n = -h.y_v * v_r - h.y_vv * v_r * v_r;
        assert!((fed[1] - sway_n).abs() < 1e-9, "{fed}");
        // In still water (no estimate) the force is the model's at the velocity over ground.
        let still = wrench(&mut pilot(1.0, true), None) - law;
        assert!((still[2] - munk_kg * 0.5 * 0.1).abs() < 1e-9, "{still}");
    }

    /// `model_feedforward` scales the force; 0, or no model, leaves the law's wrench to the bit.
    #[test]
    fn the_feed_forward_is_the_configured_share_and_nothing_when_off() {
        let current = Some([0.2, -0.1]);
        let law = wrench(&mut pilot(0.0, true), current);
        let full = wrench(&mut pilot(1.0, true), current) - law;
        let share = wrench(&mut pilot(0.6, true), current) - law;
        assert!((share - full * 0.6).norm() < 1e-9, "{share} against {full}");
        assert!(full.norm() > 0.5, "{full}");
        assert_eq!(wrench(&mut pilot(1.0, false), current), law);
        let off = wrench(&mut pilot(0.0, true), current);
        assert_eq!(off, wrench(&mut pilot(0.0, false), None));
    }
}

#[cfg(test)]
mod tests {
    use super::{round_to_u64, time_s_from_usec, time_usec_from_s};

    #[test]
    fn seconds_become_microseconds_rounded_to_nearest() {
        // 1.001 s is 1000999.9999999999 us in f64: a truncating cast loses a microsecond.
        assert_eq!((1.001f64 * 1e6) as u64, 1_000_999);
        assert_eq!(time_usec_from_s(1.001), 1_001_000);
        assert_eq!(time_usec_from_s(1.000_001_4), 1_000_001);
        assert_eq!(time_usec_from_s(1.000_001_6), 1_000_002);
        assert_eq!(time_usec_from_s(0.0), 0);
        assert_eq!(time_usec_from_s(-0.25), 0);
        assert_eq!(time_usec_from_s(f64::NAN), 0);
        assert_eq!(time_usec_from_s(f64::INFINITY), u64::MAX);
        // Every microsecond of a day goes there and back exactly (in strides, to stay quick).
        for time_usec in (0..86_400_000_000u64).step_by(9_973) {
            assert_eq!(time_usec_from_s(time_s_from_usec(time_usec)), time_usec);
        }
        assert_eq!(time_s_from_usec(1_500_000), 1.5);
    }

    #[test]
    fn round_to_u64_is_round_as_u64() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            1.5,
            2.5,
            0.49999999999999994,
            -0.4,
            -0.5,
            -2.5,
            4503599627370495.5,
            4503599627370497.0,
            9007199254740993.0,
            1.8446744073709552e19,
            3e19,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        // State times of a 1 kHz run: n ms in microseconds, as the simulator forms them.
        values.extend((0..200_000u64).map(|n| n as f64 * 0.001 * 1e6));
        values.extend((0..10_000u64).map(|n| n as f64 * 0.37 + 0.25));
        for value in values {
            assert_eq!(round_to_u64(value), value.round() as u64, "{value:e}");
        }
    }
}
