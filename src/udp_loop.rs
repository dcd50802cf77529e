//! The one event loop of every part that owns UDP sockets: the simulator endpoint, the ArduSub
//! stand-in, the service (vehicle link, GCS link, ArduSub session) and the UDP SITL, which runs
//! two of them side by side in one task.
//!
//! Each part is a sans-IO [`Driver`]: datagrams and instants in, datagrams out (into an
//! [`Outbox`]), one deadline for its timers. [`run`] owns the rest, once for all of them:
//! - the sockets, polled in their order, so that when several have a datagram ready the first
//!   socket's goes first (the service's vehicle link before its GCS link);
//! - the outbox, flushed after every event, each socket with its [`SendMode`];
//! - one timer, re-armed only when it fired or when the driver's deadline moved earlier (a
//!   deadline that moved later costs one empty wake-up, not a timer reset per datagram);
//! - a driver's other thread (the service's state writer), whose notifications wake the loop
//!   ([`Driver::waker`], [`Driver::on_wake`]) after the sockets' datagrams;
//! - the shutdown channel, checked first (`biased`), and the driver's last words
//!   ([`Driver::on_shutdown`]) when the loop ends, sent before it returns;
//! - receive errors (an ICMP error reported late, a signal) logged and skipped, never fatal;
//!   send errors handed to the driver to count;
//! - the tracing span, attached with `.instrument` (never entered across an await), so that two
//!   loops in one task log under their own names.
//!
//! Time is the injected [`Clock`]'s: a driver never reads the wall clock itself.

use std::future::poll_fn;
use std::net::SocketAddr;
use std::ops::Range;
use std::sync::Arc;
use std::task::Poll;
use std::time::Duration;

use auvpilot_core::clock::{Clock, MonoTime};
use tokio::io::ReadBuf;
use tokio::net::UdpSocket;
use tokio::sync::{watch, Notify};
use tracing::Instrument;

/// The largest UDP payload.
const DATAGRAM_CAPACITY: usize = 65_536;

/// The longest single sleep: a driver with nothing planned wakes up this often for nothing
/// (and a far-future deadline never overflows the timer).
const MAX_SLEEP: Duration = Duration::from_secs(3600);

/// A sans-IO participant of the loop.
pub trait Driver {
    /// One datagram received on socket `socket` (its index in the loop's sockets) from `from`.
    fn on_datagram(
        &mut self,
        socket: usize,
        bytes: &[u8],
        from: SocketAddr,
        now: MonoTime,
        out: &mut Outbox,
    );

    /// The timer fired: `now` is at or after [`Driver::next_deadline`] as last read (or the
    /// deadline has moved later since; a driver checks what is due).
    fn on_timer(&mut self, now: MonoTime, out: &mut Outbox);

    /// When [`Driver::on_timer`] has work next.
    fn next_deadline(&self) -> MonoTime;

    /// The driver is done: the loop ends (after [`Driver::on_shutdown`]).
    fn finished(&self) -> bool {
        false
    }

    /// The loop ends (shut down, or [`Driver::finished`]): what is pushed here still goes out.
    fn on_shutdown(&mut self, _now: MonoTime, _out: &mut Outbox) {}

    /// A datagram pushed for socket `socket` was not sent.
    fn on_send_error(&mut self, socket: usize, to: SocketAddr, error: &std::io::Error);

    /// Another thread hands the driver work through this (read once, when the loop starts):
    /// each notification is a call of [`Driver::on_wake`]. `None`: no such thread.
    fn waker(&self) -> Option<Arc<Notify>> {
        None
    }

    /// The [`Driver::waker`] was notified.
    fn on_wake(&mut self, _now: MonoTime, _out: &mut Outbox) {}
}

/// Datagrams to send, in order, in one reused buffer.
#[derive(Debug, Default)]
pub struct Outbox {
    bytes: Vec<u8>,
    datagrams: Vec<Queued>,
}

#[derive(Debug)]
struct Queued {
    socket: usize,
    to: SocketAddr,
    range: Range<usize>,
}

impl Outbox {
    /// Appends one datagram to `to` on the first socket, written by `write`.
    pub fn push_with(&mut self, to: SocketAddr, write: impl FnOnce(&mut Vec<u8>)) {
        self.push_on(0, to, write);
    }

    /// Appends one datagram to `to` on socket `socket`, written by `write`.
    pub fn push_on(&mut self, socket: usize, to: SocketAddr, write: impl FnOnce(&mut Vec<u8>)) {
        let start = self.bytes.len();
        write(&mut self.bytes);
        self.datagrams.push(Queued {
            socket,
            to,
            range: start..self.bytes.len(),
        });
    }

    /// Appends a copy of `bytes` as one datagram to `to` on socket `socket`.
    pub fn push(&mut self, socket: usize, to: SocketAddr, bytes: &[u8]) {
        self.push_on(socket, to, |out| out.extend_from_slice(bytes));
    }

    /// The datagrams in order: socket index, destination, bytes.
    pub fn iter(&self) -> impl Iterator<Item = (usize, SocketAddr, &[u8])> {
        self.datagrams
            .iter()
            .map(|queued| (queued.socket, queued.to, &self.bytes[queued.range.clone()]))
    }

    pub fn len(&self) -> usize {
        self.datagrams.len()
    }

    pub fn is_empty(&self) -> bool {
        self.datagrams.is_empty()
    }

    pub fn clear(&mut self) {
        self.bytes.clear();
        self.datagrams.clear();
    }
}

/// How a socket's datagrams leave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendMode {
    /// Wait for room in the socket's buffer (the vehicle link: a setpoint is never dropped
    /// here).
    Wait,
    /// Drop the datagram when the buffer is full, counted as a send error (a ground station
    /// never holds up the control loop).
    DropWhenFull,
}

/// One socket of the loop.
#[derive(Debug, Clone, Copy)]
pub struct LoopSocket<'a> {
    pub socket: &'a UdpSocket,
    pub send: SendMode,
}

impl<'a> LoopSocket<'a> {
    pub fn waiting(socket: &'a UdpSocket) -> Self {
        LoopSocket {
            socket,
            send: SendMode::Wait,
        }
    }

    pub fn dropping(socket: &'a UdpSocket) -> Self {
        LoopSocket {
            socket,
            send: SendMode::DropWhenFull,
        }
    }
}

/// Runs `driver` on `sockets` inside `span` until it is [`Driver::finished`] or `shutdown`
/// turns true (or its sender is dropped); then its [`Driver::on_shutdown`] datagrams go out.
pub async fn run<D: Driver + ?Sized, C: Clock>(
    span: tracing::Span,
    sockets: &[LoopSocket<'_>],
    driver: &mut D,
    clock: &C,
    shutdown: &mut watch::Receiver<bool>,
) {
    drive(sockets, driver, clock, shutdown)
        .instrument(span)
        .await
}

/// The loop of [`run`], inside its span.
async fn drive<D: Driver + ?Sized, C: Clock>(
    sockets: &[LoopSocket<'_>],
    driver: &mut D,
    clock: &C,
    shutdown: &mut watch::Receiver<bool>,
) {
    let mut buffer = vec![0u8; DATAGRAM_CAPACITY];
    let mut out = Outbox::default();
    let waker = driver.waker();
    let mut armed_deadline = driver.next_deadline();
    let sleep = tokio::time::sleep_until(timer_instant(clock, armed_deadline));
    tokio::pin!(sleep);
    loop {
        flush(sockets, &mut out, driver).await;
        if driver.finished() || *shutdown.borrow() {
            break;
        }
        let mut fired = false;
        tokio::select! {
            biased;
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    break;
                }
            }
            () = &mut sleep => {
                fired = true;
                driver.on_timer(clock.now(), &mut out);
            }
            (socket, received) = recv_first(sockets, &mut buffer) => match received {
                Ok((len, from)) => {
                    driver.on_datagram(socket, &buffer[..len], from, clock.now(), &mut out);
                }
                Err(error) => tracing::debug!(socket, %error, "receive failed"),
            },
            // Last: a datagram that is ready (a vehicle state) goes first.
            () = notified(waker.as_deref()) => driver.on_wake(clock.now(), &mut out),
        }
        let next = driver.next_deadline();
        if fired || next < armed_deadline {
            armed_deadline = next;
            sleep.as_mut().reset(timer_instant(clock, next));
        }
    }
    driver.on_shutdown(clock.now(), &mut out);
    flush(sockets, &mut out, driver).await;
}

/// The next notification of `waker` (never, without one).
async fn notified(waker: Option<&Notify>) {
    match waker {
        Some(waker) => waker.notified().await,
        None => std::future::pending().await,
    }
}

/// The runtime instant of `deadline` on `clock` (at most [`MAX_SLEEP`] away).
fn timer_instant<C: Clock>(clock: &C, deadline: MonoTime) -> tokio::time::Instant {
    let wait = deadline.saturating_since(clock.now()).min(MAX_SLEEP);
    tokio::time::Instant::now() + wait
}

/// The next datagram on any socket, the first socket's first when several are ready.
async fn recv_first(
    sockets: &[LoopSocket<'_>],
    buffer: &mut [u8],
) -> (usize, std::io::Result<(usize, SocketAddr)>) {
    poll_fn(|cx| {
        for (index, socket) in sockets.iter().enumerate() {
            let mut read = ReadBuf::new(buffer);
            if let Poll::Ready(received) = socket.socket.poll_recv_from(cx, &mut read) {
                let len = read.filled().len();
                return Poll::Ready((index, received.map(|from| (len, from))));
            }
        }
        Poll::Pending
    })
    .await
}

/// Sends what `out` holds, in order, and empties it.
async fn flush<D: Driver + ?Sized>(sockets: &[LoopSocket<'_>], out: &mut Outbox, driver: &mut D) {
    for (index, to, bytes) in out.iter() {
        let sent = match sockets.get(index) {
            Some(LoopSocket {
                socket,
                send: SendMode::Wait,
            }) => socket.send_to(bytes, to).await,
            Some(LoopSocket {
                socket,
                send: SendMode::DropWhenFull,
            }) => socket.try_send_to(bytes, to),
            None => Err(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("socket {index}: the loop has {} sockets", sockets.len()),
            )),
        };
        if let Err(error) = sent {
            tracing::debug!(socket = index, %to, %error, "send failed");
            driver.on_send_error(index, to, &error);
        }
    }
    out.clear();
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads tokio's clock, so that a test with paused time sees the loop's instants exactly.
    struct RuntimeClock {
        origin: tokio::time::Instant,
    }

    impl RuntimeClock {
        fn new() -> Self {
            RuntimeClock {
                origin: tokio::time::Instant::now(),
            }
        }
    }

    impl Clock for RuntimeClock {
        fn now(&self) -> MonoTime {
            MonoTime::from_duration(self.origin.elapsed())
        }
    }

    /// Echoes each datagram with its socket index in front; says "bye" to the last sender on
    /// shutdown; a timer at `deadline`; finished after `finish_after` datagrams.
    #[derive(Default)]
    struct Echo {
        received: Vec<(usize, Vec<u8>, SocketAddr)>,
        timers: Vec<MonoTime>,
        deadline: Option<MonoTime>,
        finish_after: Option<usize>,
        shutdowns: u32,
        send_errors: Vec<(usize, SocketAddr)>,
        /// Extra datagrams pushed with the next echo (to provoke send errors).
        extra: Vec<(usize, SocketAddr)>,
    }

    impl Driver for Echo {
        fn on_datagram(
            &mut self,
            socket: usize,
            bytes: &[u8],
            from: SocketAddr,
            _now: MonoTime,
            out: &mut Outbox,
        ) {
            self.received.push((socket, bytes.to_vec(), from));
            out.push_on(socket, from, |reply| {
                reply.push(socket as u8);
                reply.extend_from_slice(bytes);
            });
            for (socket, to) in self.extra.drain(..) {
                out.push(socket, to, b"extra");
            }
        }

        fn on_timer(&mut self, now: MonoTime, _out: &mut Outbox) {
            self.timers.push(now);
            if self.deadline.is_some_and(|deadline| now >= deadline) {
                self.deadline = None;
            }
        }

        fn next_deadline(&self) -> MonoTime {
            self.deadline
                .unwrap_or(MonoTime::from_duration(Duration::from_secs(1_000_000)))
        }

        fn finished(&self) -> bool {
            self.finish_after
                .is_some_and(|count| self.received.len() >= count)
        }

        fn on_shutdown(&mut self, _now: MonoTime, out: &mut Outbox) {
            self.shutdowns += 1;
            if let Some((socket, _, from)) = self.received.last() {
                out.push(*socket, *from, b"bye");
            }
        }

        fn on_send_error(&mut self, socket: usize, to: SocketAddr, _error: &std::io::Error) {
            self.send_errors.push((socket, to));
        }
    }

    /// Runs `driver` on `sockets` on the runtime's clock, without a span.
    async fn run_echo(
        sockets: &[LoopSocket<'_>],
        driver: &mut Echo,
        shutdown: &mut watch::Receiver<bool>,
    ) {
        let clock = RuntimeClock::new();
        run(tracing::Span::none(), sockets, driver, &clock, shutdown).await;
    }

    async fn bind() -> UdpSocket {
        UdpSocket::bind("127.0.0.1:0").await.unwrap()
    }

    async fn recv(socket: &UdpSocket) -> Vec<u8> {
        let mut buffer = [0u8; 64];
        let (len, _) = tokio::time::timeout(Duration::from_secs(5), socket.recv_from(&mut buffer))
            .await
            .expect("a datagram within 5 s")
            .unwrap();
        buffer[..len].to_vec()
    }

    #[tokio::test]
    async fn datagrams_reach_the_driver_and_shutdown_sends_its_last_words() {
        let (first, second, peer) = (bind().await, bind().await, bind().await);
        let (first_addr, second_addr) = (first.local_addr().unwrap(), second.local_addr().unwrap());
        let (stop, mut shutdown) = watch::channel(false);
        let mut driver = Echo::default();
        let clock = RuntimeClock::new();
        let sockets = [LoopSocket::waiting(&first), LoopSocket::dropping(&second)];
        let test = async {
            peer.send_to(b"one", first_addr).await.unwrap();
            assert_eq!(recv(&peer).await, b"\x00one");
            peer.send_to(b"two", second_addr).await.unwrap();
            assert_eq!(recv(&peer).await, b"\x01two");
            stop.send(true).unwrap();
            assert_eq!(recv(&peer).await, b"bye");
        };
        let span = tracing::info_span!("test");
        tokio::join!(
            run(span, &sockets, &mut driver, &clock, &mut shutdown),
            test
        );
        let peer_addr = peer.local_addr().unwrap();
        assert_eq!(
            driver.received,
            vec![
                (0, b"one".to_vec(), peer_addr),
                (1, b"two".to_vec(), peer_addr)
            ]
        );
        assert_eq!(driver.shutdowns, 1);
        assert!(driver.send_errors.is_empty());
    }

    #[tokio::test]
    async fn the_first_socket_wins_when_both_are_ready() {
        let (first, second, peer) = (bind().await, bind().await, bind().await);
        // Both queued before the loop polls (loopback delivers within `send_to`), the second
        // socket's first.
        peer.send_to(b"gcs", second.local_addr().unwrap())
            .await
            .unwrap();
        peer.send_to(b"vehicle", first.local_addr().unwrap())
            .await
            .unwrap();
        let (_stop, mut shutdown) = watch::channel(false);
        let mut driver = Echo {
            finish_after: Some(2),
            ..Echo::default()
        };
        let sockets = [LoopSocket::waiting(&first), LoopSocket::waiting(&second)];
        run_echo(&sockets, &mut driver, &mut shutdown).await;
        let order: Vec<(usize, Vec<u8>)> = driver
            .received
            .iter()
            .map(|(socket, bytes, _)| (*socket, bytes.clone()))
            .collect();
        assert_eq!(order, vec![(0, b"vehicle".to_vec()), (1, b"gcs".to_vec())]);
        assert_eq!(driver.shutdowns, 1, "finished also ends with the hook");
    }

    #[tokio::test(start_paused = true)]
    async fn the_timer_fires_at_the_deadline() {
        let socket = bind().await;
        let deadline = MonoTime::from_duration(Duration::from_secs(5));
        let mut driver = Echo {
            deadline: Some(deadline),
            ..Echo::default()
        };
        let (stop, mut shutdown) = watch::channel(false);
        let stopper = async {
            tokio::time::sleep(Duration::from_secs(60)).await;
            stop.send(true).unwrap();
        };
        let sockets = [LoopSocket::waiting(&socket)];
        tokio::join!(run_echo(&sockets, &mut driver, &mut shutdown), stopper);
        // Paused time jumps from timer to timer: the deadline's, then (re-armed to the far
        // future, capped) none before the stop at 60 s.
        assert_eq!(driver.timers.len(), 1, "{:?}", driver.timers);
        let late = driver.timers[0].saturating_since(deadline);
        assert!(driver.timers[0] >= deadline && late <= Duration::from_millis(1));
        assert_eq!(driver.shutdowns, 1);
    }

    #[tokio::test]
    async fn failed_sends_are_counted_and_the_loop_goes_on() {
        let (socket, peer) = (bind().await, bind().await);
        let address = socket.local_addr().unwrap();
        // An IPv6 destination from an IPv4 socket, and a socket the loop does not have.
        let unreachable: SocketAddr = "[::1]:9".parse().unwrap();
        let mut driver = Echo {
            extra: vec![(0, unreachable), (7, peer.local_addr().unwrap())],
            finish_after: Some(2),
            ..Echo::default()
        };
        let (_stop, mut shutdown) = watch::channel(false);
        let sockets = [LoopSocket::waiting(&socket)];
        let test = async {
            peer.send_to(b"a", address).await.unwrap();
            assert_eq!(recv(&peer).await, b"\x00a");
            peer.send_to(b"b", address).await.unwrap();
            assert_eq!(recv(&peer).await, b"\x00b");
            assert_eq!(recv(&peer).await, b"bye");
        };
        tokio::join!(run_echo(&sockets, &mut driver, &mut shutdown), test);
        assert_eq!(
            driver.send_errors,
            vec![(0, unreachable), (7, peer.local_addr().unwrap())]
        );
        assert_eq!(driver.received.len(), 2);
    }
}
