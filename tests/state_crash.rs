//! Durability tested the way SQLite tests it: the state directory on a simulated disk
//! (`auvpilot::state::simfs`) that crashes before any one of its write steps and keeps only
//! what was synced (or, in the second mode, keeps every directory change but only half of each
//! file's unsynced data). A workload writes the parameter, mission and fence records and the
//! signing timestamp in turn; it is run once for every step at which it can crash. After each
//! crash, what a restart reads must be, for every record, exactly one version that was sent,
//! never older than the last acknowledged one (nothing acknowledged is lost, nothing is a mix),
//! and the directory holds no temporary file.
//!
//! A `kill -9` (as in `tests/persist.rs`) keeps the page cache, so it cannot tell a missing
//! `fsync`; this test can: remove any of the two from `state::fs::replace_atomically` and it
//! fails.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use auvpilot::signing::store::{FileTimestampStore, TimestampStore};
use auvpilot::state::fs::{is_temporary, StateFs};
use auvpilot::state::simfs::{Crash, SimFs};
use auvpilot::state::{Loaded, StateDir, FENCE, MISSION, PARAMS, SIGNING_TIMESTAMP};

const DIR: &str = "/vehicle/state";
const RECORDS: [&str; 4] = [PARAMS, MISSION, FENCE, SIGNING_TIMESTAMP];
/// Writes in the workload: each record written five times, in turn.
const WRITES: u32 = 20;

/// The payload of version `version` of `record` (lengths differ, so a torn one shows).
fn payload(record: &str, version: u32) -> Vec<u8> {
    format!("{record} version {version};")
        .repeat(1 + version as usize % 3)
        .into_bytes()
}

/// The signing timestamp of version `version`.
fn timestamp(version: u32) -> u64 {
    1_000_000 * u64::from(version)
}

/// The last version sent and the last acknowledged (`Ok` returned), per record.
#[derive(Debug, Default)]
struct Outcome {
    sent: BTreeMap<&'static str, u32>,
    acked: BTreeMap<&'static str, u32>,
}

/// The workload on `fs`, until it ends or the disk crashes.
fn workload(fs: &Arc<SimFs>) -> Outcome {
    let mut outcome = Outcome::default();
    let Ok(dir) = StateDir::open_on(fs.clone(), DIR) else {
        return outcome;
    };
    let mut store = FileTimestampStore::on(fs.clone(), dir.record_path(SIGNING_TIMESTAMP));
    for write in 0..WRITES {
        let record = RECORDS[write as usize % RECORDS.len()];
        let version = 1 + write / RECORDS.len() as u32;
        outcome.sent.insert(record, version);
        let written = if record == SIGNING_TIMESTAMP {
            store.store(timestamp(version)).is_ok()
        } else {
            dir.write(record, &payload(record, version)).is_ok()
        };
        if written {
            outcome.acked.insert(record, version);
        }
        if fs.has_crashed() {
            break;
        }
    }
    outcome
}

/// Which version of `record` the rebooted directory holds (0: none), or why it is no version.
fn version_found(dir: &StateDir, record: &'static str, sent: u32) -> Result<u32, String> {
    let which = |matches: &dyn Fn(u32) -> bool| {
        (1..=sent)
            .find(|v| matches(*v))
            .ok_or_else(|| format!("{record}: holds no version that was sent"))
    };
    if record == SIGNING_TIMESTAMP {
        let mut store = FileTimestampStore::on(dir.fs().clone(), dir.record_path(record));
        return match store.load() {
            Ok(None) => Ok(0),
            Ok(Some(found)) => which(&|v| timestamp(v) == found),
            Err(error) => Err(format!("{record}: {error}")),
        };
    }
    match dir.load(record) {
        Ok(Loaded::Missing) => Ok(0),
        Ok(Loaded::Found(bytes)) => which(&|v| payload(record, v) == bytes),
        other => Err(format!("{record}: {other:?}")),
    }
}

/// Checks what a restart after `crash` finds; returns how many records held a version sent
/// but not acknowledged (the write reached the disk, the crash came before its `Ok`).
fn check_restart(fs: &SimFs, crash: Crash, outcome: &Outcome, step: u64) -> usize {
    let rebooted: Arc<dyn StateFs> = Arc::new(fs.after_crash(crash));
    let dir = StateDir::open_on(rebooted.clone(), DIR).expect("the directory reopens");
    let mut landed_unacked = 0;
    for record in RECORDS {
        let sent = outcome.sent.get(record).copied().unwrap_or(0);
        let acked = outcome.acked.get(record).copied().unwrap_or(0);
        let found = version_found(&dir, record, sent)
            .unwrap_or_else(|error| panic!("crash at step {step} ({crash:?}): {error}"));
        assert!(
            (acked..=sent).contains(&found),
            "crash at step {step} ({crash:?}): {record} is version {found}, acknowledged {acked}, sent {sent}"
        );
        landed_unacked += usize::from(found > acked);
    }
    let names = rebooted.list(Path::new(DIR)).unwrap();
    assert!(
        !names.iter().any(|name| is_temporary(name)),
        "crash at step {step} ({crash:?}): temporary files left: {names:?}"
    );
    landed_unacked
}

#[test]
fn every_acknowledged_record_survives_a_crash_at_every_write_step() {
    let clean = Arc::new(SimFs::new());
    let complete = workload(&clean);
    assert!(
        RECORDS
            .iter()
            .all(|record| complete.acked.get(record) == Some(&(WRITES / 4))),
        "without a crash every write is acknowledged: {complete:?}"
    );
    let steps = clean.steps();
    let (mut old_kept, mut new_landed) = (0, 0);
    for step in 1..=steps + 1 {
        let fs = Arc::new(SimFs::new());
        fs.crash_at(step);
        let outcome = workload(&fs);
        assert_eq!(fs.has_crashed(), step <= steps, "crash at step {step}");
        let cut = outcome.sent != outcome.acked;
        old_kept +=
            usize::from(cut && check_restart(&fs, Crash::DropUnsynced, &outcome, step) == 0);
        new_landed += check_restart(&fs, Crash::TornUnsynced, &outcome, step);
    }
    // Both sides of a cut write were reached: crashes that kept the old version of the record
    // in flight, and crashes (before the directory's sync) that kept the new one without its
    // `Ok`.
    assert!(old_kept > 0 && new_landed > 0, "{old_kept} {new_landed}");
    assert_eq!(
        steps,
        u64::from(WRITES) * 4,
        "each write is four steps: write, sync, rename, sync of the directory"
    );
}
