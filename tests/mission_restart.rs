//! MISSION_START while the mission is being flown, in lockstep with the real plant (no wall
//! clock, no load): the restart joins from the vehicle's motion instead of braking it.

mod common;

use nalgebra::Vector3;

use auvpilot::config::Scenario;
use auvpilot::endpoint::state_sample;
use auvpilot::sitl::RunSetup;
use auvpilot_core::guidance::{Direction, MissionItem, Trajectory};

struct Flight {
    speed_at_restart_m_s: f64,
    min_speed_m_s: f64,
    max_radial_error_m: f64,
}

/// Flies the paper's vehicle on a 100 m circle (entered at speed, as the paper does) for
/// `restart_at_s`, restarts the mission there with `restart`, and measures the next 60 s.
fn fly(restart: impl Fn(&[MissionItem], Vector3<f64>, f64, [f64; 2]) -> Trajectory) -> Flight {
    let loaded = Scenario::load(&common::root().join("missions/paper_circle.toml"), &[]).unwrap();
    let RunSetup {
        mut simulator,
        mut pilot,
        ..
    } = RunSetup::new(&loaded).unwrap();
    let items = [
        MissionItem::ChangeSpeed { speed_m_s: 1.0 },
        MissionItem::Circle {
            center_m: [0.0, 0.0],
            radius_m: 100.0,
            direction: Direction::CounterClockwise,
            start_phase_deg: None,
            turns: 0.6,
        },
    ];
    let channels = simulator.allocation.channels;
    let restart_at_s = 120.0;
    let mut flight = Flight {
        speed_at_restart_m_s: 0.0,
        min_speed_m_s: f64::MAX,
        max_radial_error_m: 0.0,
    };
    let mut restarted = false;
    while simulator.time_s() < restart_at_s + 60.0 {
        let sample = state_sample(&simulator.measure());
        let time_s = sample.time_s();
        if !restarted && time_s >= restart_at_s {
            let pose = Vector3::new(sample.north_m, sample.east_m, sample.yaw_rad);
            let velocity = [sample.north_velocity_m_s, sample.east_velocity_m_s];
            pilot.set_trajectory(restart(&items, pose, time_s, velocity));
            flight.speed_at_restart_m_s = velocity[0].hypot(velocity[1]);
            restarted = true;
        }
        if restarted {
            let speed = sample.north_velocity_m_s.hypot(sample.east_velocity_m_s);
            let radial = (sample.north_m.hypot(sample.east_m) - 100.0).abs();
            flight.min_speed_m_s = flight.min_speed_m_s.min(speed);
            flight.max_radial_error_m = flight.max_radial_error_m.max(radial);
        }
        let output = pilot.step(&sample).unwrap();
        simulator.step_with_commands(&output.setpoint.controls[..channels]);
    }
    flight
}

#[test]
fn restart_while_flying_keeps_speed_and_track() {
    let guidance = Scenario::load(&common::root().join("missions/paper_circle.toml"), &[])
        .unwrap()
        .scenario
        .autopilot
        .guidance;
    let joined = fly(|items, pose, t, velocity| {
        Trajectory::build_from_motion(items, &guidance, t, pose, velocity)
    });
    let from_rest = fly(|items, pose, t, _| Trajectory::build(items, &guidance, t, Some(pose)));
    let show = format!(
        "speed at restart {:.3} m/s; joined: min speed {:.3} m/s, max radial error {:.3} m; from rest: {:.3} m/s, {:.3} m",
        joined.speed_at_restart_m_s,
        joined.min_speed_m_s,
        joined.max_radial_error_m,
        from_rest.min_speed_m_s,
        from_rest.max_radial_error_m
    );
    eprintln!("{show}");
    // (The join onto the new reference dips it by under 10 %, for a few seconds.)
    assert!(joined.min_speed_m_s > 0.9, "{show}");
    assert!(joined.max_radial_error_m < 0.2, "{show}");
    // What a restart from rest does (the old behaviour): the vehicle brakes.
    assert!(from_rest.min_speed_m_s < 0.3, "{show}");
}
