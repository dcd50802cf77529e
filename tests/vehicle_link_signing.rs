//! A signed vehicle link against a plant that sends standard streams (ATTITUDE and
//! LOCAL_POSITION_NED, the path every real vehicle takes, through the navigation filter):
//! unsigned, wrong-key and replayed state frames are refused, counted by cause, never reach the
//! filter and never make thrust; frames signed with the key fly the same run.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};
use auvpilot_dialect::codec::{
    decode_datagram, wall_clock_timestamp, Encoder, MavMessage, Signing,
};
use auvpilot_dialect::signing::{SecretKey, SigningPolicy, SigningState};

use common::child::Child;
use common::{auvpilot, link_control_steps, link_counter, link_stats, root};

/// State datagrams per second the plant sends (one ATTITUDE and one LOCAL_POSITION_NED each).
const RATE_HZ: u64 = 20;
/// Datagrams per refused phase, and in the signed phase.
const REFUSED_DATAGRAMS: usize = 30;
const SIGNED_DATAGRAMS: usize = 60;
/// Datagrams of the signed phase sent a second time (a replay within the stream).
const REPLAYED_DATAGRAMS: usize = 10;

fn keygen(path: &std::path::Path) -> SecretKey {
    let output = auvpilot().arg("keygen").arg(path).output().unwrap();
    assert!(output.status.success(), "{output:?}");
    SecretKey::parse_hex(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The state pair the plant sends: at rest at the origin, heading north, stamped `time_ms`.
fn state_messages(time_ms: u32) -> [MavMessage; 2] {
    [
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: time_ms,
            ..ATTITUDE_DATA::default()
        }),
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: time_ms,
            ..LOCAL_POSITION_NED_DATA::default()
        }),
    ]
}

fn datagram(encoder: &mut Encoder, time_ms: u32) -> Vec<u8> {
    let mut bytes = Vec::new();
    for message in state_messages(time_ms) {
        encoder.encode(&message, &mut bytes);
    }
    bytes
}

/// Frames signed with the right key ten minutes ago: what an attacker recorded on an earlier
/// flight and plays back now (a new stream far older than the service's timestamp).
fn recorded_long_ago(key: &SecretKey, time_ms: u32) -> Vec<u8> {
    let ten_minutes = 10 * 60 * 100_000; // signing timestamps count 10 us
    let then = wall_clock_timestamp() - ten_minutes;
    let policy = SigningPolicy {
        link_id: 0,
        sign_outgoing: true,
        allow_unsigned: false,
        unsigned_allowlist: Vec::new(),
    };
    let mut state = SigningState::new(key.clone(), policy, then);
    let mut encoder = Encoder::new(1, 1);
    let mut bytes = Vec::new();
    for message in state_messages(time_ms) {
        let mut frame = encoder.encode_to_vec(&message);
        assert!(state.sign(&mut frame, then));
        bytes.extend_from_slice(&frame);
    }
    bytes
}

/// What the plant heard from the service: every HIL_ACTUATOR_CONTROLS, with the phase it
/// arrived in.
#[derive(Default)]
struct Heard {
    commands: Vec<(&'static str, [f32; 16])>,
}

/// The plant: learns the service's address from its first datagram, then sends each phase's
/// datagrams at [`RATE_HZ`], while a thread records what the service sends back.
struct Plant {
    socket: UdpSocket,
    service: SocketAddr,
    started: Instant,
    phase: Arc<Mutex<&'static str>>,
    heard: Arc<Mutex<Heard>>,
}

impl Plant {
    fn bind() -> UdpSocket {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        socket
    }

    fn connect(socket: UdpSocket) -> Plant {
        let mut buffer = [0u8; 2048];
        let deadline = Instant::now() + Duration::from_secs(20);
        let service = loop {
            assert!(Instant::now() < deadline, "the service never said hello");
            if let Ok((_, from)) = socket.recv_from(&mut buffer) {
                break from;
            }
        };
        let phase: Arc<Mutex<&'static str>> = Arc::new(Mutex::new("connecting"));
        let heard: Arc<Mutex<Heard>> = Arc::default();
        let listener = socket.try_clone().unwrap();
        let (listen_phase, listen_heard) = (phase.clone(), heard.clone());
        std::thread::spawn(move || {
            let mut buffer = [0u8; 4096];
            loop {
                let Ok((len, _)) = listener.recv_from(&mut buffer) else {
                    if *listen_phase.lock().unwrap() == "done" {
                        return;
                    }
                    continue;
                };
                let phase = *listen_phase.lock().unwrap();
                for (_, message) in decode_datagram(&buffer[..len], None).frames {
                    if let MavMessage::HIL_ACTUATOR_CONTROLS(data) = message {
                        listen_heard
                            .lock()
                            .unwrap()
                            .commands
                            .push((phase, data.controls));
                    }
                }
            }
        });
        Plant {
            socket,
            service,
            started: Instant::now(),
            phase,
            heard,
        }
    }

    fn time_ms(&self) -> u32 {
        u32::try_from(self.started.elapsed().as_millis()).unwrap()
    }

    /// Sends `count` datagrams made by `make` (given the plant's time), one per period; returns
    /// them.
    fn send_phase(
        &self,
        name: &'static str,
        count: usize,
        mut make: impl FnMut(u32) -> Vec<u8>,
    ) -> Vec<Vec<u8>> {
        *self.phase.lock().unwrap() = name;
        let period = Duration::from_millis(1000 / RATE_HZ);
        let mut sent = Vec::with_capacity(count);
        for _ in 0..count {
            let bytes = make(self.time_ms());
            self.socket.send_to(&bytes, self.service).unwrap();
            sent.push(bytes);
            std::thread::sleep(period);
        }
        sent
    }

    /// Resends `datagrams` as they were.
    fn resend(&self, name: &'static str, datagrams: &[Vec<u8>]) {
        *self.phase.lock().unwrap() = name;
        for bytes in datagrams {
            self.socket.send_to(bytes, self.service).unwrap();
            std::thread::sleep(Duration::from_millis(1000 / RATE_HZ));
        }
    }

    fn finish(self) -> Heard {
        // Let the last answers arrive.
        std::thread::sleep(Duration::from_millis(300));
        *self.phase.lock().unwrap() = "done";
        std::mem::take(&mut *self.heard.lock().unwrap())
    }
}

#[test]
fn signed_vehicle_link_refuses_unsigned_wrong_key_and_replayed_streams_on_the_filter_path() {
    let dir = tempfile::tempdir().unwrap();
    let key = keygen(&dir.path().join("vehicle.key"));
    let wrong_key = keygen(&dir.path().join("wrong.key"));
    let socket = Plant::bind();
    let plant_address = socket.local_addr().unwrap().to_string();
    let state_dir = dir.path().join("state");
    let config = root().join("config/bluerov2.toml");
    let mut serve = Child::spawn(&[
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--plant",
        &plant_address,
        "--gcs-listen",
        "127.0.0.1:0",
        "--state-dir",
        state_dir.to_str().unwrap(),
        "--vehicle-signing-key-file",
        dir.path().join("vehicle.key").to_str().unwrap(),
    ]);
    let plant = Plant::connect(socket);

    let mut unsigned = Encoder::new(1, 1);
    plant.send_phase("unsigned", REFUSED_DATAGRAMS, |t| {
        datagram(&mut unsigned, t)
    });
    let mut wrong = Encoder::new(1, 1).with_signing(Arc::new(Signing::strict(wrong_key)));
    plant.send_phase("wrong key", REFUSED_DATAGRAMS, |t| datagram(&mut wrong, t));
    plant.send_phase("recorded", REFUSED_DATAGRAMS, |t| {
        recorded_long_ago(&key, t)
    });
    let mut signed = Encoder::new(1, 1).with_signing(Arc::new(Signing::strict(key)));
    let signed_from = Instant::now();
    let flown = plant.send_phase("signed", SIGNED_DATAGRAMS, |t| datagram(&mut signed, t));
    plant.resend("replayed", &flown[..REPLAYED_DATAGRAMS]);
    let heard = plant.finish();
    serve.terminate();
    let signed_for_s = signed_from.elapsed().as_secs_f64();

    // Not one thruster command other than zero before the signed frames came.
    for (phase, controls) in &heard.commands {
        if matches!(*phase, "connecting" | "unsigned" | "wrong key" | "recorded") {
            assert!(
                controls.iter().all(|c| *c == 0.0),
                "thrust {controls:?} during the {phase} phase"
            );
        }
    }
    let thrust_when_signed = heard
        .commands
        .iter()
        .filter(|(phase, controls)| {
            matches!(*phase, "signed" | "replayed") && controls.iter().any(|c| *c != 0.0)
        })
        .count();
    assert!(
        thrust_when_signed > 20,
        "the signed stream did not fly: {thrust_when_signed} commands with thrust"
    );

    let stderr = serve.stderr();
    let stats = link_stats(&stderr);
    eprintln!("{stats}");
    let frames = |datagrams: usize| 2 * datagrams as u64;
    assert_eq!(
        link_counter(stats, "unsigned"),
        frames(REFUSED_DATAGRAMS),
        "{stats}"
    );
    assert_eq!(
        link_counter(stats, "bad_signature"),
        frames(REFUSED_DATAGRAMS),
        "{stats}"
    );
    // The old recording (a stale new stream) and the replays within the live stream.
    assert_eq!(
        link_counter(stats, "replay"),
        frames(REFUSED_DATAGRAMS + REPLAYED_DATAGRAMS),
        "{stats}"
    );
    assert_eq!(link_counter(stats, "garbled"), 0, "{stats}");
    // Exactly the signed stream's messages reached the filter.
    assert_eq!(
        link_counter(stats, "nav_messages"),
        frames(SIGNED_DATAGRAMS),
        "{stats}"
    );
    // Control on the timer at 50 Hz from the signed phase on (3 s of it, then dead reckoning
    // until the service stops): every step counted, and its latency recorded.
    let (steps, latency_steps) = link_control_steps(stats);
    let most = (50.0 * signed_for_s).ceil() as u64 + 5;
    assert!((100..=most).contains(&steps), "at most {most}: {stats}");
    assert_eq!(steps, latency_steps, "{stats}");
}
