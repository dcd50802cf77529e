//! The plant of the tests that fly the service with no simulator behind it: an AUV_STATE at
//! rest every 5 ms (vehicle time 20 ms apart), each waited for its HIL_ACTUATOR_CONTROLS (at
//! most 200 ms), in a thread of its own; the answered states count the control steps.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::AUV_STATE_DATA;
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};

/// The plant's thread; stopped (and joined) when dropped.
pub struct Plant {
    answered: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Plant {
    /// Plays the plant from `socket` to the service's vehicle link at `service`.
    pub fn start(socket: UdpSocket, service: SocketAddr) -> Plant {
        let answered = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (answered, stop) = (answered.clone(), stop.clone());
            std::thread::spawn(move || play(&socket, service, &stop, &answered))
        };
        Plant {
            answered,
            stop,
            thread: Some(thread),
        }
    }

    /// States answered with their setpoint so far.
    pub fn answered(&self) -> u64 {
        self.answered.load(Ordering::SeqCst)
    }

    /// Waits (at most 30 s) for `more` answered states after now; how many came.
    pub fn steps_go_on(&self, more: u64) -> u64 {
        let from = self.answered();
        let deadline = Instant::now() + Duration::from_secs(30);
        while self.answered() < from + more && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.answered() - from
    }
}

impl Drop for Plant {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn play(socket: &UdpSocket, service: SocketAddr, stop: &AtomicBool, answered: &AtomicU64) {
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut encoder = Encoder::new(1, 200);
    let mut buffer = [0u8; 2048];
    for k in 1u64.. {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let time_usec = 20_000 * k;
        let state = MavMessage::AUV_STATE(AUV_STATE_DATA {
            time_usec,
            ..Default::default()
        });
        let _ = socket.send_to(&encoder.encode_to_vec(&state), service);
        let deadline = Instant::now() + Duration::from_millis(200);
        while Instant::now() < deadline {
            let Ok((len, _)) = socket.recv_from(&mut buffer) else {
                break;
            };
            let answer = decode_datagram(&buffer[..len], None).frames.iter().any(
                |(_, m)| matches!(m, MavMessage::HIL_ACTUATOR_CONTROLS(c) if c.time_usec == time_usec),
            );
            if answer {
                answered.fetch_add(1, Ordering::SeqCst);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
