//! The one bootstrap every socket-owning command shares (`serve`, `sim`, the UDP SITL): a
//! current-thread tokio runtime, so that a lockstep round trip stays on one core, and the
//! shutdown channel that SIGINT and SIGTERM set.

use tokio::sync::watch;

/// A current-thread runtime with I/O and timers. Its blocking-pool threads (file and name
/// look-ups) run at the normal priority even when the loop runs at a real-time one.
pub fn current_thread() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .on_thread_start(background_priority)
        .build()
}

/// Runs the calling thread under SCHED_FIFO at `priority`, as ArduPilot's Linux HAL runs its
/// main loop: the control loop then preempts every normal process, so a busy companion computer
/// (or a storm of ground-station writes) does not delay a setpoint. Threads it starts after this
/// inherit the policy; I/O threads call [`background_priority`] first. Needs CAP_SYS_NICE (or an
/// RLIMIT_RTPRIO of at least `priority`).
pub fn realtime_priority(priority: i32) -> std::io::Result<()> {
    set_thread_policy(libc::SCHED_FIFO, priority).map_err(|error| {
        std::io::Error::new(
            error.kind(),
            format!(
                "SCHED_FIFO priority {priority}: {error} (needs root, CAP_SYS_NICE or an \
                 RLIMIT_RTPRIO of at least {priority})"
            ),
        )
    })
}

/// Puts the calling thread back on the normal time-sharing policy: the writer and log threads
/// call it so that durable writes never compete with the control loop at its priority.
pub fn background_priority() {
    if let Err(error) = set_thread_policy(libc::SCHED_OTHER, 0) {
        tracing::warn!("normal scheduling for an I/O thread: {error}");
    }
}

fn set_thread_policy(policy: libc::c_int, priority: i32) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread, alive for the call; `param` is a valid
    // sched_param that the call only reads.
    let code = unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) };
    match code {
        0 => Ok(()),
        errno => Err(std::io::Error::from_raw_os_error(errno)),
    }
}

/// Registers for SIGINT and SIGTERM at once (so that a signal that comes before the first
/// await is not lost) and returns a future that resolves on the first of them, to its name.
/// Needs a tokio runtime.
pub fn shutdown_signal() -> std::io::Result<impl std::future::Future<Output = &'static str>> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut interrupt = signal(SignalKind::interrupt())?;
    let mut terminate = signal(SignalKind::terminate())?;
    Ok(async move {
        let name = tokio::select! {
            _ = interrupt.recv() => "SIGINT",
            _ = terminate.recv() => "SIGTERM",
        };
        tracing::info!("{name}: shutting down");
        name
    })
}

/// The shutdown channel of a command: turns true on SIGINT or SIGTERM (a task on the current
/// runtime waits for them). Needs a tokio runtime.
pub fn shutdown_on_signals() -> std::io::Result<watch::Receiver<bool>> {
    let signals = shutdown_signal()?;
    let (stop, shutdown) = watch::channel(false);
    tokio::spawn(async move {
        signals.await;
        let _ = stop.send(true);
    });
    Ok(shutdown)
}

/// One line on stdout, flushed at once: where a command listens (scripts and tests wait for
/// these lines to learn the ports taken). A closed stdout (`serve | head -1`, a reader gone)
/// is no reason to stop: nobody is waiting for the line, so a broken pipe is not an error.
pub fn announce(line: impl std::fmt::Display) -> std::io::Result<()> {
    print_out(format_args!("{line}\n"))
}

/// `text` on stdout, flushed: a report or a table (`sitl ... | head` closes the pipe early,
/// which `print!` turns into a panic; here it ends the output quietly).
pub fn print_out(text: impl std::fmt::Display) -> std::io::Result<()> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    let written = write!(stdout, "{text}").and_then(|()| stdout.flush());
    match written {
        Err(error) if error.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

/// One line on stderr for a person (not a log event), never failing: a closed stderr drops
/// it (`eprintln!` would panic there).
pub fn say(line: impl std::fmt::Display) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{line}");
}
