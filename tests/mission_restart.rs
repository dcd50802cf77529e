//! Starting and restarting a mission from the ground, through the real path: `serve --config`
//! (the shipped `config/serve.toml`, whose scenario has `join_time_s = 0` and `transit =
//! false`) against the bundled simulator (`sim --realtime`), both the real binary over
//! loopback UDP, and a raw ground station that uploads circles, switches to AUTO or sends
//! MISSION_START and watches LOCAL_POSITION_NED and ATTITUDE. Each entry must be smooth: no
//! reversal of the speed along the circle, no turn beyond the heading change the circle needs,
//! bounded acceleration.
//!
//! The lockstep test at the end flies the same restart in process (no wall clock at all).

mod common;

use std::f64::consts::{FRAC_PI_2, PI};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use auvpilot::config::Scenario;
use auvpilot::endpoint::state_sample;
use auvpilot::sitl::RunSetup;
use auvpilot_core::guidance::{Direction, MissionItem, Motion, Trajectory};
use auvpilot_core::maths::wrap_angle_rad;
use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::MavMessage;
use common::child::Child;
use common::ground::GroundLink;

/// The simulator runs this many times faster than real time.
const SPEEDUP: &str = "8";
/// ArduSub-numbered custom modes.
const POSHOLD: f32 = 16.0;
const AUTO: f32 = 3.0;

/// One telemetry sample: state time, position, velocity (NED), heading.
#[derive(Debug, Clone, Copy)]
struct Sample {
    time_s: f64,
    position: [f64; 2],
    velocity: [f64; 2],
    yaw_rad: f64,
}

/// A circle as uploaded: centre, radius, counter-clockwise or not.
#[derive(Debug, Clone, Copy)]
struct Circle {
    center: [f64; 2],
    radius_m: f64,
    counter_clockwise: bool,
}

impl Circle {
    /// The heading of the circle's tangent (in its direction) at the point nearest to `p`.
    fn tangent_rad(&self, p: [f64; 2]) -> f64 {
        let phase = (p[1] - self.center[1]).atan2(p[0] - self.center[0]);
        if self.counter_clockwise {
            phase - FRAC_PI_2
        } else {
            phase + FRAC_PI_2
        }
    }

    fn along_m_s(&self, s: &Sample) -> f64 {
        let (sin, cos) = self.tangent_rad(s.position).sin_cos();
        s.velocity[0] * cos + s.velocity[1] * sin
    }

    fn radial_error_m(&self, p: [f64; 2]) -> f64 {
        ((p[0] - self.center[0]).hypot(p[1] - self.center[1]) - self.radius_m).abs()
    }

    /// NAV_LOITER_TURNS in local NED: x / y in metres x 1e4, p3 the radius (> 0 clockwise).
    fn items(&self, turns: f32) -> Vec<MISSION_ITEM_INT_DATA> {
        let radius = if self.counter_clockwise {
            -self.radius_m
        } else {
            self.radius_m
        };
        vec![MISSION_ITEM_INT_DATA {
            param1: turns,
            param3: radius as f32,
            param4: f32::NAN,
            x: (self.center[0] * 1e4).round() as i32,
            y: (self.center[1] * 1e4).round() as i32,
            z: 0.0,
            seq: 0,
            command: MavCmd::MAV_CMD_NAV_LOITER_TURNS,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        }]
    }
}

/// How one entry went, from the command on.
#[derive(Debug)]
struct Entry {
    /// Speed along the circle when the command was acknowledged, and at the end.
    initial_along_m_s: f64,
    final_along_m_s: f64,
    /// The most the along-circle speed fell below `min(its peak so far, 0)`: going back after
    /// going forward, or faster backwards than at the start.
    backslide_m_s: f64,
    /// Heading error (heading less the tangent's) at the start, its net change, and how far it
    /// went beyond the interval between its first and last values: the spin beyond need.
    initial_heading_error_rad: f64,
    net_turn_rad: f64,
    excess_turn_rad: f64,
    /// The largest change of velocity over one second of state time.
    peak_acceleration_m_s2: f64,
    final_radial_error_m: f64,
}

fn measure(circle: &Circle, samples: &[Sample]) -> Entry {
    let first = samples[0];
    let last = samples[samples.len() - 1];
    let mut peak = circle.along_m_s(&first);
    let mut backslide: f64 = 0.0;
    let mut errors = vec![wrap_angle_rad(
        first.yaw_rad - circle.tangent_rad(first.position),
    )];
    for s in &samples[1..] {
        let along = circle.along_m_s(s);
        backslide = backslide.max(peak.min(0.0) - along);
        peak = peak.max(along);
        let error = s.yaw_rad - circle.tangent_rad(s.position);
        let previous = errors[errors.len() - 1];
        errors.push(previous + wrap_angle_rad(error - previous));
    }
    let (u0, u_end) = (errors[0], errors[errors.len() - 1]);
    let (low, high) = (u0.min(u_end), u0.max(u_end));
    let excess = errors
        .iter()
        .map(|u| (low - u).max(u - high).max(0.0))
        .fold(0.0, f64::max);
    let mut peak_acceleration: f64 = 0.0;
    for (i, s) in samples.iter().enumerate() {
        if let Some(later) = samples[i..].iter().find(|l| l.time_s >= s.time_s + 1.0) {
            let dv = (later.velocity[0] - s.velocity[0]).hypot(later.velocity[1] - s.velocity[1]);
            peak_acceleration = peak_acceleration.max(dv / (later.time_s - s.time_s));
        }
    }
    Entry {
        initial_along_m_s: circle.along_m_s(&first),
        final_along_m_s: circle.along_m_s(&last),
        backslide_m_s: backslide,
        initial_heading_error_rad: u0,
        net_turn_rad: u_end - u0,
        excess_turn_rad: excess,
        peak_acceleration_m_s2: peak_acceleration,
        final_radial_error_m: circle.radial_error_m(last.position),
    }
}

/// A ground station keeping the latest state sample.
struct Ground {
    link: GroundLink,
    latest: Option<Sample>,
    attitude: Option<(u32, f64)>,
    position: Option<(u32, [f64; 2], [f64; 2])>,
}

impl Ground {
    fn new(to: std::net::SocketAddr) -> Self {
        Ground {
            link: GroundLink::new(to, Duration::from_millis(20)),
            latest: None,
            attitude: None,
            position: None,
        }
    }

    /// Reads what came in; a new sample when position and attitude of one state time are in.
    fn poll(&mut self) -> Option<Sample> {
        for msg in self.link.receive() {
            match msg {
                MavMessage::ATTITUDE(a) => self.attitude = Some((a.time_boot_ms, f64::from(a.yaw))),
                MavMessage::LOCAL_POSITION_NED(p) => {
                    self.position = Some((
                        p.time_boot_ms,
                        [f64::from(p.x), f64::from(p.y)],
                        [f64::from(p.vx), f64::from(p.vy)],
                    ))
                }
                _ => {}
            }
        }
        let ((at, yaw), (pt, position, velocity)) = (self.attitude?, self.position?);
        let fresh = self.latest.is_none_or(|l| f64::from(pt) / 1e3 > l.time_s);
        (at == pt && fresh).then(|| {
            let sample = Sample {
                time_s: f64::from(pt) / 1e3,
                position,
                velocity,
                yaw_rad: yaw,
            };
            self.latest = Some(sample);
            sample
        })
    }

    /// Samples until the state time reaches `until_s` (heartbeats on the way).
    fn record_until(&mut self, until_s: f64) -> Vec<Sample> {
        let mut samples = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut next_hello = Instant::now();
        while samples.last().is_none_or(|s: &Sample| s.time_s < until_s) {
            assert!(
                Instant::now() < deadline,
                "state time stalled before {until_s} s"
            );
            if Instant::now() >= next_hello {
                self.link.hello();
                next_hello += Duration::from_millis(250);
            }
            samples.extend(self.poll());
        }
        samples
    }

    fn now_s(&mut self) -> Sample {
        self.record_until(0.0);
        self.latest.unwrap()
    }

    fn command(&mut self, command: MavCmd, params: [f32; 2]) {
        self.link.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            command,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        let ack = self.link.wait(
            Duration::from_secs(3),
            |m| matches!(m, MavMessage::COMMAND_ACK(ack) if ack.command == command),
        );
        match ack {
            Some(MavMessage::COMMAND_ACK(ack)) => {
                assert_eq!(ack.result, MavResult::MAV_RESULT_ACCEPTED, "{command:?}")
            }
            _ => panic!("no COMMAND_ACK for {command:?}"),
        }
    }

    fn upload(&mut self, circle: &Circle) {
        let result = self.link.upload(&circle.items(0.5), Duration::from_secs(3));
        assert_eq!(result, Some(MavMissionResult::MAV_MISSION_ACCEPTED));
    }

    /// Starts the uploaded circle with `start` and records `for_s` of state time after it.
    fn enter(&mut self, circle: &Circle, start: impl FnOnce(&mut Ground), for_s: f64) -> Entry {
        self.upload(circle);
        start(self);
        let from = self.now_s();
        let mut samples = vec![from];
        samples.extend(self.record_until(from.time_s + for_s));
        measure(circle, &samples)
    }
}

/// `config/serve.toml` as shipped, with its scenario path made absolute and its two ports
/// free ones (and `start.armed` as given); `serve` with it (state in `dir`, empty) and the
/// simulator it flies.
fn serve_and_sim(dir: &std::path::Path, armed: bool) -> (Child, Child, std::net::SocketAddr) {
    let shipped = std::fs::read_to_string(common::root().join("config/serve.toml")).unwrap();
    let scenario = common::root().join("missions/paper_circle.toml");
    let plant = format!("127.0.0.1:{}", common::free_port());
    let gcs_port = common::free_port();
    let config = dir.join("serve.toml");
    let text = shipped
        .replace(
            "scenario = \"../missions/paper_circle.toml\"",
            &format!("scenario = {:?}", scenario.display().to_string()),
        )
        .replace(
            "plant = \"127.0.0.1:4560\"",
            &format!("plant = \"{plant}\""),
        )
        .replace(
            "listen = \"127.0.0.1:14560\"",
            &format!("listen = \"127.0.0.1:{gcs_port}\""),
        )
        .replace("armed = true", &format!("armed = {armed}"));
    assert!(text.contains(&plant) && text.contains(&gcs_port.to_string()));
    std::fs::write(&config, text).unwrap();
    let sim = Child::spawn(&[
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        &plant,
        "--realtime",
        "--speedup",
        SPEEDUP,
    ]);
    sim.bound_address();
    let state = dir.join("state");
    let serve = Child::spawn(&[
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--state-dir",
        state.to_str().unwrap(),
    ]);
    serve.bound_address();
    (
        sim,
        serve,
        std::net::SocketAddr::from(([127, 0, 0, 1], gcs_port)),
    )
}

fn show(name: &str, entry: &Entry) -> String {
    format!(
        "{name}: along {:.3} -> {:.3} m/s, backslide {:.3} m/s; heading error {:.1} deg, net \
         turn {:.1} deg, excess {:.1} deg; peak acceleration {:.3} m/s^2; radial error {:.3} m",
        entry.initial_along_m_s,
        entry.final_along_m_s,
        entry.backslide_m_s,
        entry.initial_heading_error_rad.to_degrees(),
        entry.net_turn_rad.to_degrees(),
        entry.excess_turn_rad.to_degrees(),
        entry.peak_acceleration_m_s2,
        entry.final_radial_error_m,
    )
}

#[test]
fn entering_a_circle_from_rest_across_and_reversed_is_smooth_over_udp() {
    let dir = tempfile::tempdir().unwrap();
    let (mut sim, mut serve, gcs) = serve_and_sim(dir.path(), true);
    let mut ground = Ground::new(gcs);
    ground.link.connect(100, Duration::from_millis(200));
    for id in [30.0, 32.0] {
        // ATTITUDE and LOCAL_POSITION_NED at 50 Hz (6 samples per state second at 8x).
        ground.command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [id, 20_000.0]);
    }
    // The shipped start: armed, flying the paper's circle from 10 m outside it.
    let settled = ground.now_s().time_s + 60.0;
    ground.record_until(settled);

    // 1. At rest on the circle, pointing along it: HOLD until still, then AUTO.
    ground.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, POSHOLD]);
    let still = ground.now_s().time_s + 40.0;
    let held = ground.record_until(still);
    let rest = held[held.len() - 1];
    assert!(rest.velocity[0].hypot(rest.velocity[1]) < 0.05, "{rest:?}");
    let paper = Circle {
        center: [0.0, 0.0],
        radius_m: 100.0,
        counter_clockwise: true,
    };
    let from_rest = ground.enter(
        &paper,
        |g| g.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, AUTO]),
        60.0,
    );

    // 2. Flying at speed, a circle whose tangent here is square to the velocity (its centre
    //    100 m ahead): heading 90 degrees off, nothing along it.
    let now = ground.now_s();
    let speed = now.velocity[0].hypot(now.velocity[1]);
    let ahead = [now.velocity[0] / speed, now.velocity[1] / speed];
    let across = Circle {
        center: [
            now.position[0] + 100.0 * ahead[0],
            now.position[1] + 100.0 * ahead[1],
        ],
        radius_m: 100.0,
        counter_clockwise: true,
    };
    let mission_start = |g: &mut Ground| g.command(MavCmd::MAV_CMD_MISSION_START, [0.0, 0.0]);
    let from_across = ground.enter(&across, mission_start, 80.0);

    // 3. Flying that circle, the same circle the other way round: the velocity reversed.
    let reversed_circle = Circle {
        counter_clockwise: false,
        ..across
    };
    let reversed = ground.enter(&reversed_circle, mission_start, 90.0);
    serve.terminate();
    sim.terminate();
    let truth = truth_figures(&sim);

    let report = [
        show("from rest", &from_rest),
        show("heading 90 deg off", &from_across),
        show("reversed", &reversed),
    ]
    .join("\n");
    eprintln!("{report}");
    // The starting states are the ones meant.
    assert!(from_rest.initial_along_m_s.abs() < 0.05, "{report}");
    assert!(from_rest.initial_heading_error_rad.abs() < 0.1, "{report}");
    assert!(from_across.initial_along_m_s.abs() < 0.2, "{report}");
    assert!(
        (from_across.initial_heading_error_rad.abs() - FRAC_PI_2).abs() < 0.2,
        "{report}"
    );
    assert!(reversed.initial_along_m_s < -0.9, "{report}");
    assert!(
        (reversed.initial_heading_error_rad.abs() - PI).abs() < 0.2,
        "{report}"
    );
    // Measured (8x, 50 Hz telemetry): backslide 0.000 / 0.002 / 0.000 m/s, excess turn 0.0 /
    // 2.0 / 0.1 deg, peak acceleration 0.109 / 0.144 / 0.200 m/s^2. Before the join from
    // motion, the 90-degree restart backed up at -0.35 m/s and the start from rest turned
    // 90 degrees away and back. The bounds sit near the measured figures (a 3x regression
    // fails), with room for the telemetry's f32 rounding and timing.
    for (name, entry, peak_acceleration_m_s2) in [
        ("from rest", &from_rest, 0.16),
        ("heading 90 deg off", &from_across, 0.22),
        ("reversed", &reversed, 0.30),
    ] {
        // No reversal along the circle, no spin beyond the turn the circle needs, and no
        // more than the turn it needs (never the long way round).
        assert!(entry.backslide_m_s < 0.02, "{name}: {report}");
        assert!(
            entry.excess_turn_rad < 5f64.to_radians(),
            "{name}: {report}"
        );
        assert!(
            entry.net_turn_rad.abs() < entry.initial_heading_error_rad.abs() + 0.05,
            "{name}: {report}"
        );
        assert!(
            entry.peak_acceleration_m_s2 < peak_acceleration_m_s2,
            "{name}: {report}"
        );
        // And it ends on the circle, going round at the mission's speed.
        assert!(entry.final_along_m_s > 0.95, "{name}: {report}");
        assert!(entry.final_radial_error_m < 0.05, "{name}: {report}");
    }
    // The plant's end-of-run figures: against the scenario's circle (never flown after the
    // first restart) they are large; against the reference the autopilot reported on the link
    // (POSITION_TARGET_LOCAL_NED), the missions actually flown, they are the tracking error.
    eprintln!("{}\n{}", truth.scenario_line, truth.flown_line);
    assert!(truth.scenario_radial_rms_m > 10.0, "{truth:?}");
    assert!(truth.flown_position_rms_m < 0.05, "{truth:?}");
    assert!(truth.flown_heading_rms_rad < 0.05, "{truth:?}");
}

/// The simulator's two truth lines, as it printed them when stopped.
#[derive(Debug)]
struct TruthLines {
    scenario_line: String,
    flown_line: String,
    scenario_radial_rms_m: f64,
    flown_position_rms_m: f64,
    flown_heading_rms_rad: f64,
}

fn truth_figures(sim: &Child) -> TruthLines {
    let line_starting = |prefix: &str| {
        sim.wait_stdout(Duration::from_secs(20), |line| {
            line.starts_with(prefix).then(|| line.to_string())
        })
        .unwrap_or_else(|| panic!("no {prefix:?} line; stdout:\n{}", sim.stdout()))
    };
    let scenario_line = line_starting("truth after");
    let flown_line = line_starting("truth against the reference the autopilot reported");
    // "... rms X m max Y m; heading error rms Z rad max W rad": the numbers after "): ".
    let numbers = |line: &str| -> Vec<f64> {
        line.rsplit("): ")
            .next()
            .unwrap_or(line)
            .split(|c: char| c.is_whitespace() || c == ';')
            .filter_map(|word| word.parse().ok())
            .collect()
    };
    let scenario = numbers(scenario_line.split(" (against").next().unwrap());
    let flown = numbers(&flown_line);
    assert_eq!(scenario.len(), 5, "{scenario_line}");
    assert_eq!(flown.len(), 4, "{flown_line}");
    TruthLines {
        scenario_radial_rms_m: scenario[1],
        flown_position_rms_m: flown[0],
        flown_heading_rms_rad: flown[2],
        scenario_line,
        flown_line,
    }
}

/// `start.mode = "mission"`, disarmed, no mission stored: the configured mission is the stored
/// one. ARM is accepted and resumes it, the ground lists it, MISSION_START restarts it (ARM was
/// answered DENIED "item 0 of 0 does not exist" while the service armed and flew anyway).
#[test]
fn a_configured_mission_is_the_stored_one_armed_listed_and_restarted() {
    let dir = tempfile::tempdir().unwrap();
    let (mut sim, mut serve, gcs) = serve_and_sim(dir.path(), false);
    let mut ground = Ground::new(gcs);
    ground.link.connect(100, Duration::from_millis(200));
    ground.now_s(); // a vehicle state is in: arming can resume the mission from it
    ground.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0]);
    let armed = ground.link.wait(Duration::from_secs(3), |m| {
        matches!(m, MavMessage::HEARTBEAT(hb)
            if hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))
    });
    assert!(armed.is_some(), "no armed HEARTBEAT after an accepted ARM");
    ground.link.send(MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        },
    ));
    let count = ground.link.wait(Duration::from_secs(3), |m| {
        matches!(m, MavMessage::MISSION_COUNT(_))
    });
    let Some(MavMessage::MISSION_COUNT(count)) = count else {
        panic!("no MISSION_COUNT");
    };
    // missions/paper_circle.toml: one circle.
    assert_eq!(count.count, 1, "{count:?}");
    ground.command(MavCmd::MAV_CMD_MISSION_START, [0.0, 0.0]);
    serve.terminate();
    sim.terminate();
    assert!(
        !serve.stderr().contains("does not exist"),
        "{}",
        serve.stderr()
    );
}

struct Flight {
    speed_at_restart_m_s: f64,
    min_speed_m_s: f64,
    max_radial_error_m: f64,
}

/// Flies the paper's vehicle on a 100 m circle (entered at speed, as the paper does) for
/// `restart_at_s`, restarts the mission there with `restart`, and measures the next 60 s.
fn fly(restart: impl Fn(&[MissionItem], Motion, f64) -> Trajectory) -> Flight {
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
            let motion = Motion {
                eta_ned: Vector3::new(sample.north_m, sample.east_m, sample.yaw_rad),
                eta_dot_ned: Vector3::new(
                    sample.north_velocity_m_s,
                    sample.east_velocity_m_s,
                    sample.yaw_rate_rad_s,
                ),
            };
            pilot.set_trajectory(restart(&items, motion, time_s));
            flight.speed_at_restart_m_s = motion.eta_dot_ned.xy().norm();
            restarted = true;
        }
        if restarted {
            let speed = sample.north_velocity_m_s.hypot(sample.east_velocity_m_s);
            let radial = (sample.north_m.hypot(sample.east_m) - 100.0).abs();
            flight.min_speed_m_s = flight.min_speed_m_s.min(speed);
            flight.max_radial_error_m = flight.max_radial_error_m.max(radial);
        }
        let output = pilot.step(&sample, None).unwrap();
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
    let joined =
        fly(|items, motion, t| Trajectory::build_from_motion(items, &guidance, t, &motion));
    let from_rest =
        fly(|items, motion, t| Trajectory::build(items, &guidance, t, Some(motion.eta_ned)));
    let show = format!(
        "speed at restart {:.3} m/s; joined: min speed {:.3} m/s, max radial error {:.3} m; from rest: {:.3} m/s, {:.3} m",
        joined.speed_at_restart_m_s,
        joined.min_speed_m_s,
        joined.max_radial_error_m,
        from_rest.min_speed_m_s,
        from_rest.max_radial_error_m
    );
    eprintln!("{show}");
    // (Measured 0.919 m/s: the path enters at the vehicle's speed, the join takes up the
    // small difference in heading rate.)
    assert!(joined.min_speed_m_s > 0.9, "{show}");
    assert!(joined.max_radial_error_m < 0.2, "{show}");
    // What a restart from rest does (the old behaviour): the vehicle brakes.
    assert!(from_rest.min_speed_m_s < 0.3, "{show}");
}

/// `sitl --realtime` with the GCS link: after a mission started from the ground, the report
/// says its errors are against what was flown, and does not set the paper's values beside
/// them (issue 21, item 8).
#[test]
fn a_report_after_a_ground_mission_does_not_compare_with_the_paper() {
    let (mut stack, gcs) = common::realtime_sitl_with_gcs("20");
    let mut ground = Ground::new(gcs);
    ground.link.connect(100, Duration::from_millis(200));
    let start = ground.now_s().time_s;
    ground.record_until(start + 35.0);
    let circle = Circle {
        center: [0.0, 0.0],
        radius_m: 100.0,
        counter_clockwise: true,
    };
    ground.upload(&circle);
    ground.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0]);
    ground.command(MavCmd::MAV_CMD_MISSION_START, [0.0, 0.0]);
    let started = ground.now_s().time_s;
    ground.record_until(started + 5.0);
    stack.terminate();
    let stdout = stack.stdout();
    assert!(stdout.contains("CUT SHORT by SIGTERM"), "{stdout}");
    assert!(
        stdout.contains("Mission from the ground: the errors are against the reference flown"),
        "{stdout}"
    );
    assert!(stdout.contains("Tracking errors after 30 s"), "{stdout}");
    let x_row = stdout
        .lines()
        .find(|line| line.trim_start().starts_with("x (m)"))
        .unwrap_or_else(|| panic!("no x row: {stdout}"));
    assert!(
        !x_row.contains('['),
        "the paper's values in brackets: {stdout}"
    );
}
