//! Speed of the control core: one controller step, one plant RK4 step, and the whole 600 s,
//! 1 kHz paper scenario in process.

use std::path::Path;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;

use auvpilot::config::Scenario;
use auvpilot::sitl::{run_inprocess, RunOptions};
use auvpilot_core::control::{Controller, ControllerConfig, VehicleState};
use auvpilot_core::guidance::Reference;
use auvpilot_sim::{EnvironmentConfig, PlantState, Simulator, VehicleSpec};

fn paper_scenario() -> auvpilot::config::LoadedScenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/paper_circle.toml");
    Scenario::load(&path, &[]).expect("paper scenario")
}

fn controller_step(c: &mut Criterion) {
    let inertia = Vector3::new(215.0, 265.0, 80.0);
    let mut controller = Controller::new(&ControllerConfig::default(), inertia);
    let state = VehicleState::new(
        Vector3::new(0.1, 100.2, -0.05),
        Vector3::new(0.9, 0.05, -0.01),
    );
    let reference = Reference {
        eta: Vector3::new(0.0, 100.0, 0.0),
        eta_dot: Vector3::new(1.0, 0.0, -0.01),
        eta_ddot: Vector3::new(0.0, -0.01, 0.0),
    };
    let mut time_s = 0.0;
    c.bench_function("controller_step_dlasmc", |b| {
        b.iter(|| {
            time_s += 0.001;
            black_box(
                controller
                    .step(time_s, black_box(&state), black_box(&reference))
                    .ok(),
            )
        })
    });
}

fn plant_step(c: &mut Criterion) {
    let vehicle = VehicleSpec::from_file(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("sim/vehicles/paper_auv.toml"),
    )
    .expect("vehicle");
    let mut environment = EnvironmentConfig::default();
    environment.disturbance.amplitude = [150.0; 3];
    environment.disturbance.start_s = 0.0;
    environment.disturbance.end_s = 1e9;
    let initial = PlantState {
        eta_ned: Vector3::new(0.0, 110.0, 0.0),
        nu_body: Vector3::new(1.0, 0.0, -0.01),
    };
    let mut simulator = Simulator::new(&vehicle, environment, initial, 0.001).expect("simulator");
    let wrench = Vector3::new(170.0, -2.0, -0.5);
    c.bench_function("plant_rk4_step", |b| {
        b.iter(|| simulator.step(black_box(&wrench)))
    });
}

fn paper_run(c: &mut Criterion) {
    let loaded = paper_scenario();
    let mut group = c.benchmark_group("paper_scenario");
    group.sample_size(20);
    group.bench_function("600s_1kHz_inproc", |b| {
        b.iter(|| run_inprocess(black_box(&loaded), RunOptions::default()).expect("run"))
    });
    group.finish();
}

/// MAVLink 2 signing of one GCS-link frame (a 40-byte LOCAL_POSITION_NED): our signing of an
/// outgoing frame, and the receiving side's verification (SHA-256 and the replay check).
fn signing(c: &mut Criterion) {
    use auvpilot_dialect::auvpilot::LOCAL_POSITION_NED_DATA;
    use auvpilot_dialect::codec::{split_frames, Encoder, MavMessage};
    use auvpilot_dialect::signing::{SecretKey, SigningPolicy, SigningState};
    let key = SecretKey::from_bytes([7; 32]);
    let frame = Encoder::new(1, 1).encode_to_vec(&MavMessage::LOCAL_POSITION_NED(
        LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            vx: 4.0,
            vy: 5.0,
            vz: 6.0,
        },
    ));
    let mut sender = SigningState::new(key.clone(), SigningPolicy::default(), 1);
    c.bench_function("signing/sign_frame", |b| {
        b.iter(|| {
            let mut out = frame.clone();
            sender.sign(&mut out, 1);
            black_box(out)
        })
    });
    let mut receiver = SigningState::new(key, SigningPolicy::default(), 1);
    let mut now = 1u64;
    c.bench_function("signing/verify_frame", |b| {
        b.iter(|| {
            // A fresh frame each time (a replay would stop before the hash).
            now += 1;
            let mut out = frame.clone();
            sender.sign(&mut out, now);
            let scan = split_frames(&out);
            black_box(receiver.verify(&scan.frames[0], now))
        })
    });
}

criterion_group!(benches, controller_step, plant_step, paper_run, signing);
criterion_main!(benches);
