//! The state directory's writer: a thread of its own that owns the directory's writes, so that
//! the event loop (and the control steps on it) never waits on an `fsync`.
//!
//! The loop hands it jobs (the records one change rewrites, numbered by a ticket) and goes on;
//! the thread writes each job's records in turn ([`StateDir::write`]: durable when it returns)
//! and reports the ticket back, then wakes the loop ([`StateWriter::waker`]). Jobs are done in
//! the order given. After a job fails, every later job fails without touching the disk until
//! the loop says [`StateWriter::resume`]: the loop goes back to what the disk holds and refuses
//! every change in between, and a later job (which carries the refused change in its records,
//! each record being written whole) must not put it on the disk behind its back.

use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;

use tokio::sync::Notify;

use crate::state::{StateDir, StateError};

/// One job: the records `(name, payload)` of one change.
#[derive(Debug)]
pub struct Job {
    pub ticket: u64,
    pub records: Vec<(&'static str, Vec<u8>)>,
}

/// What became of a job.
#[derive(Debug)]
pub struct Report {
    pub ticket: u64,
    /// `Err`: the records are as they were before the job (each write is atomic).
    pub result: Result<(), WriteError>,
}

/// Why a job was not written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error(transparent)]
    State(#[from] StateError),
    #[error("not written: an earlier write failed")]
    AfterFailure,
}

#[derive(Debug)]
enum Message {
    Write(Job),
    Resume,
}

/// The loop's handle on the writer thread; dropping it lets the thread finish the jobs it was
/// given and waits for it.
#[derive(Debug)]
pub struct StateWriter {
    jobs: Option<mpsc::Sender<Message>>,
    reports: mpsc::Receiver<Report>,
    waker: Arc<Notify>,
    thread: Option<JoinHandle<()>>,
}

impl StateWriter {
    /// Starts the thread that writes to `dir`.
    pub fn start(dir: StateDir) -> std::io::Result<StateWriter> {
        let (jobs, inbox) = mpsc::channel();
        let (outbox, reports) = mpsc::channel();
        let waker = Arc::new(Notify::new());
        let wake = waker.clone();
        let thread = std::thread::Builder::new()
            .name("state-writer".to_string())
            .spawn(move || {
                crate::runtime::background_priority();
                write_jobs(&dir, &inbox, &outbox, &wake)
            })?;
        Ok(StateWriter {
            jobs: Some(jobs),
            reports,
            waker,
            thread: Some(thread),
        })
    }

    /// Hands `job` to the thread (it never blocks).
    pub fn submit(&self, job: Job) {
        self.send(Message::Write(job));
    }

    /// Jobs after this are written again (see the module's comment).
    pub fn resume(&self) {
        self.send(Message::Resume);
    }

    fn send(&self, message: Message) {
        if let Some(jobs) = &self.jobs {
            // The thread ends only when this handle drops (or it panicked: then no report
            // comes and the acknowledgements stay held, which is the safe side).
            if jobs.send(message).is_err() {
                tracing::error!("state writer: its thread has gone; nothing more is saved");
            }
        }
    }

    /// The reports so far.
    pub fn take_reports(&self) -> Vec<Report> {
        self.reports.try_iter().collect()
    }

    /// Notified after each report.
    pub fn waker(&self) -> Arc<Notify> {
        self.waker.clone()
    }
}

impl Drop for StateWriter {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The thread: the jobs in turn, until the loop's handle drops. The jobs waiting together are
/// written as one (group commit): each record once, in its newest version, which holds the
/// changes of the older ones (a record is written whole); so a disk slower than the changes
/// come costs fewer fsyncs, not a growing queue of acknowledgements.
fn write_jobs(
    dir: &StateDir,
    inbox: &mpsc::Receiver<Message>,
    outbox: &mpsc::Sender<Report>,
    wake: &Notify,
) {
    let mut failed = false;
    while let Ok(first) = inbox.recv() {
        let mut group = Vec::new();
        for message in std::iter::once(first).chain(inbox.try_iter()) {
            match message {
                Message::Write(job) => group.push(job),
                Message::Resume => {
                    write_group(dir, &group, failed, outbox);
                    group.clear();
                    failed = false;
                }
            }
        }
        failed = write_group(dir, &group, failed, outbox);
        wake.notify_one();
    }
}

/// Writes `group` (nothing after a failure) and reports each of its jobs; whether the writer
/// has failed now.
fn write_group(dir: &StateDir, group: &[Job], failed: bool, outbox: &mpsc::Sender<Report>) -> bool {
    if group.is_empty() {
        return failed;
    }
    let mut newest: Vec<(&'static str, &[u8])> = Vec::new();
    for (name, payload) in group.iter().flat_map(|job| &job.records) {
        match newest.iter_mut().find(|(kept, _)| kept == name) {
            Some(entry) => entry.1 = payload,
            None => newest.push((name, payload)),
        }
    }
    let mut first_error = match failed {
        true => None,
        false => write_records(dir, &newest).err(),
    };
    let now_failed = failed || first_error.is_some();
    for job in group {
        let result = match (now_failed, first_error.take()) {
            (false, _) => Ok(()),
            (true, Some(error)) => Err(WriteError::State(error)),
            (true, None) => Err(WriteError::AfterFailure),
        };
        let _ = outbox.send(Report {
            ticket: job.ticket,
            result,
        });
    }
    now_failed
}

fn write_records(dir: &StateDir, records: &[(&'static str, &[u8])]) -> Result<(), StateError> {
    for (name, payload) in records {
        dir.write(name, payload)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::simfs::SimFs;
    use crate::state::{Loaded, PARAMS};
    use std::time::{Duration, Instant};

    const ENOSPC: i32 = 28;

    fn job(ticket: u64, payload: &[u8]) -> Job {
        Job {
            ticket,
            records: vec![(PARAMS, payload.to_vec())],
        }
    }

    /// The next `count` reports (within 10 s).
    fn reports(writer: &StateWriter, count: usize) -> Vec<Report> {
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut all = Vec::new();
        while all.len() < count {
            all.extend(writer.take_reports());
            assert!(Instant::now() < deadline, "no report");
            std::thread::sleep(Duration::from_millis(1));
        }
        all
    }

    fn next_report(writer: &StateWriter) -> Report {
        reports(writer, 1).remove(0)
    }

    #[test]
    fn after_a_failure_later_jobs_fail_untouched_until_resumed() {
        let fs = Arc::new(SimFs::new());
        let dir = StateDir::open_on(fs.clone(), "/state").unwrap();
        let writer = StateWriter::start(dir.clone()).unwrap();
        fs.fail_with(Some(ENOSPC));
        writer.submit(job(0, b"refused"));
        let report = next_report(&writer);
        assert_eq!(report.ticket, 0);
        let error = report.result.unwrap_err().to_string();
        assert!(error.contains("No space left on device"), "{error}");
        // Room again, but the loop has not taken the failure in yet: this job carries the
        // refused change, and must not reach the disk.
        fs.fail_with(None);
        writer.submit(job(1, b"refused and more"));
        let report = next_report(&writer);
        assert_eq!(report.ticket, 1);
        assert!(matches!(report.result, Err(WriteError::AfterFailure)));
        assert_eq!(dir.load(PARAMS).unwrap(), Loaded::Missing);
        writer.resume();
        writer.submit(job(2, b"kept"));
        let report = next_report(&writer);
        assert!(report.ticket == 2 && report.result.is_ok());
        assert_eq!(dir.load(PARAMS).unwrap(), Loaded::Found(b"kept".to_vec()));
    }

    #[test]
    fn jobs_that_wait_together_are_written_as_one() {
        let fs = Arc::new(SimFs::new());
        let dir = StateDir::open_on(fs.clone(), "/state").unwrap();
        let writer = StateWriter::start(dir.clone()).unwrap();
        fs.hold();
        writer.submit(job(0, b"zero"));
        // Job 0 is at the disk; 1 to 3 wait behind it.
        let deadline = Instant::now() + Duration::from_secs(10);
        while fs.waiting() < 1 {
            assert!(Instant::now() < deadline);
            std::thread::sleep(Duration::from_millis(1));
        }
        for ticket in 1..=3 {
            writer.submit(job(ticket, format!("version {ticket}").as_bytes()));
        }
        std::thread::sleep(Duration::from_millis(20));
        fs.release();
        let all = reports(&writer, 4);
        assert!(all.iter().all(|report| report.result.is_ok()));
        let tickets: Vec<u64> = all.iter().map(|report| report.ticket).collect();
        assert_eq!(tickets, [0, 1, 2, 3]);
        assert_eq!(
            fs.steps(),
            8,
            "two atomic replacements of four steps, not four"
        );
        assert_eq!(
            dir.load(PARAMS).unwrap(),
            Loaded::Found(b"version 3".to_vec())
        );
    }
}
