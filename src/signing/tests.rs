use super::store::MemoryTimestampStore;
use super::*;
use auvpilot_dialect::auvpilot::{HEARTBEAT_DATA, RADIO_STATUS_DATA};
use auvpilot_dialect::codec::Encoder;
use auvpilot_dialect::signing::SigningPolicy;
use std::path::Path;
use std::sync::{Arc, Mutex};

const KEY: [u8; 32] = [0x42; 32];

/// A store the test can look into while the signing owns it.
#[derive(Clone, Default)]
struct Shared(Arc<Mutex<MemoryTimestampStore>>);

impl TimestampStore for Shared {
    fn load(&mut self) -> Result<Option<u64>, String> {
        self.0.lock().unwrap().load()
    }
    fn store(&mut self, timestamp: u64) -> Result<(), String> {
        self.0.lock().unwrap().store(timestamp)
    }
    fn describe(&self) -> String {
        "shared".to_string()
    }
}

struct Rig {
    dir: tempfile::TempDir,
    settings: SigningSettings,
    store: Shared,
}

impl Rig {
    fn new() -> Rig {
        let dir = tempfile::tempdir().unwrap();
        let key_file = dir.path().join("gcs.key");
        store::write_key(&key_file, &SecretKey::from_bytes(KEY)).unwrap();
        Rig {
            settings: SigningSettings::with_key_file(key_file),
            dir,
            store: Shared::default(),
        }
    }

    fn open(&self, now: u64) -> LinkSigning {
        LinkSigning::with_store(&self.settings, Box::new(self.store.clone()), 1, 1, now).unwrap()
    }

    fn stored(&self) -> Option<u64> {
        self.store.0.lock().unwrap().stored
    }
}

/// A ground station's signed frame (system 255, component 190).
fn ground_frame(ground: &mut SigningState, msg: &MavMessage, now: u64) -> Vec<u8> {
    let mut frame = Encoder::new(255, 190).encode_to_vec(msg);
    assert!(ground.sign(&mut frame, now));
    frame
}

fn ground(key: [u8; 32]) -> SigningState {
    SigningState::new(SecretKey::from_bytes(key), SigningPolicy::default(), 0)
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
}

fn setup(key: [u8; 32], initial_timestamp: u64) -> MavMessage {
    MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
        initial_timestamp,
        target_system: 1,
        target_component: 1,
        secret_key: key,
    })
}

fn own_timestamp(frame: &[u8]) -> u64 {
    let block = &frame[frame.len() - 13..];
    let mut ts = [0u8; 8];
    ts[..6].copy_from_slice(&block[1..7]);
    u64::from_le_bytes(ts)
}

#[test]
fn stored_timestamp_stays_ahead_of_every_use() {
    let rig = Rig::new();
    let mut link = rig.open(1_000);
    assert_eq!(rig.stored(), Some(1_000 + TIMESTAMP_LEASE));
    let mut last = 0;
    for step in 0..200u64 {
        let now = 1_000 + step * TIMESTAMP_LEASE / 20;
        let mut frame = Encoder::new(1, 1).encode_to_vec(&heartbeat());
        link.outbound(&mut frame, now);
        last = own_timestamp(&frame);
        assert!(last < rig.stored().unwrap(), "used {last} beyond stored");
    }
    // ~2 writes per lease of progress, not one per frame.
    let writes = rig.store.0.lock().unwrap().writes;
    assert!(writes <= 25, "{writes} writes");
    // A restart with the wall clock at zero (no RTC) starts past the last use.
    drop(link);
    let mut again = rig.open(0);
    let mut frame = Encoder::new(1, 1).encode_to_vec(&heartbeat());
    again.outbound(&mut frame, 0);
    assert!(own_timestamp(&frame) > last);
}

#[test]
fn accepted_future_timestamps_are_covered_too() {
    let rig = Rig::new();
    let mut link = rig.open(1_000);
    let mut gcs = ground(KEY);
    let frame = ground_frame(&mut gcs, &heartbeat(), 50 * TIMESTAMP_LEASE);
    let inbound = link.inbound(&frame, 1_000, false);
    assert_eq!(inbound.accepted, frame);
    assert!(rig.stored().unwrap() > 50 * TIMESTAMP_LEASE);
}

#[test]
fn refused_frames_pass_nothing_on() {
    let rig = Rig::new();
    let mut link = rig.open(1_000);
    let mut wrong = ground([1; 32]);
    let mut real = ground(KEY);
    let unsigned = Encoder::new(255, 190).encode_to_vec(&heartbeat());
    let forged = ground_frame(&mut wrong, &heartbeat(), 1 << 40);
    let good = ground_frame(&mut real, &heartbeat(), 2_000);
    let radio = Encoder::new(255, 190)
        .encode_to_vec(&MavMessage::RADIO_STATUS(RADIO_STATUS_DATA::default()));
    let mut datagram = Vec::new();
    for part in [&unsigned, &forged, &good, &good, &radio] {
        datagram.extend_from_slice(part);
    }
    let inbound = link.inbound(&datagram, 2_000, false);
    let mut want = good.clone();
    want.extend_from_slice(&radio);
    assert_eq!(inbound.accepted, want);
    let stats = link.stats();
    assert_eq!(
        (stats.unsigned, stats.bad_signature, stats.replay),
        (1, 1, 1)
    );
    assert_eq!((stats.accepted_signed, stats.accepted_unsigned), (1, 1));
}

#[test]
fn setup_signing_needs_a_signed_link_and_disarmed() {
    let rig = Rig::new();
    let mut link = rig.open(1_000);
    let mut real = ground(KEY);
    let new_key = [0x17; 32];

    let unsigned = Encoder::new(255, 190).encode_to_vec(&setup(new_key, 0));
    assert!(link.inbound(&unsigned, 1_000, false).setup.is_empty());
    assert_eq!(link.setup_stats().refused_unsigned, 1);

    let armed = ground_frame(&mut real, &setup(new_key, 0), 2_000);
    assert!(matches!(
        link.inbound(&armed, 2_000, true).setup.as_slice(),
        [SetupOutcome::Refused(why)] if why.contains("armed")
    ));
    let zero = ground_frame(&mut real, &setup([0; 32], 0), 2_001);
    assert!(matches!(
        link.inbound(&zero, 2_001, false).setup.as_slice(),
        [SetupOutcome::Refused(_)]
    ));
    assert_eq!(
        store::read_key(&rig.settings.key_file).unwrap(),
        SecretKey::from_bytes(KEY),
        "refusals leave the key file alone"
    );

    let applied = ground_frame(&mut real, &setup(new_key, 9_000_000), 2_002);
    let inbound = link.inbound(&applied, 2_002, false);
    assert_eq!(inbound.setup, vec![SetupOutcome::Applied]);
    assert!(
        inbound.accepted.is_empty(),
        "SETUP_SIGNING is not passed on"
    );
    assert_eq!(
        store::read_key(&rig.settings.key_file).unwrap(),
        SecretKey::from_bytes(new_key)
    );
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&rig.settings.key_file)
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o600);
    assert!(link.state().timestamp() >= 9_000_000);

    // The old key no longer gets in; the new one does.
    let old = ground_frame(&mut real, &heartbeat(), 9_100_000);
    assert!(link.inbound(&old, 9_100_000, false).accepted.is_empty());
    let mut renewed = ground(new_key);
    let new = ground_frame(&mut renewed, &heartbeat(), 9_200_000);
    assert_eq!(link.inbound(&new, 9_200_000, false).accepted, new);
    drop(rig.dir);
}

#[test]
fn settings_paths_and_validation() {
    let mut settings = SigningSettings::with_key_file("keys/gcs.key");
    assert_eq!(
        settings.timestamp_path(),
        PathBuf::from("keys/gcs.key.timestamp")
    );
    settings.resolve_paths(Path::new("/etc/auv"));
    assert_eq!(settings.key_file, PathBuf::from("/etc/auv/keys/gcs.key"));
    settings.use_state_dir(Path::new("/var/lib/auv"));
    assert_eq!(
        settings.timestamp_path(),
        PathBuf::from("/var/lib/auv/signing_timestamp")
    );
    assert!(settings.validate("gcs.signing").is_ok());
    settings.unsigned_ids.push(256);
    let error = settings.validate("gcs.signing").unwrap_err();
    assert!(
        error.contains("gcs.signing.unsigned_ids") && error.contains("256"),
        "{error}"
    );
    let error = SigningSettings::default()
        .validate("gcs.signing")
        .unwrap_err();
    assert!(error.contains("gcs.signing.key_file"), "{error}");
}

#[test]
fn corrupt_timestamp_file_is_a_clear_error() {
    let rig = Rig::new();
    let settings = SigningSettings {
        timestamp_file: Some(rig.dir.path().join("ts")),
        ..rig.settings.clone()
    };
    std::fs::write(rig.dir.path().join("ts"), "garbage\n").unwrap();
    let error = LinkSigning::open(&settings, 1, 1, 0)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("ts") && error.contains("not a signing timestamp"),
        "{error}"
    );
}
