//! Fuzz targets: one function per target, taking the fuzzer's bytes. The coverage-guided
//! engine (libFuzzer, through `fuzz/`, on the stable toolchain) calls them; so does the
//! ordinary test suite (`tests/fuzz_corpus.rs`), which replays the seed corpus and every
//! input that once crashed (`fuzz/regressions/`), uninstrumented.
//!
//! Each target checks invariants beyond "no panic": what the codec accepts it can re-read, the
//! GCS link's answers are well-formed frames, the parameter table stays valid whatever
//! PARAM_SET brings, and the vehicle link only ever sends finite setpoints.
//!
//! The targets that drive state machines read the bytes as a small program: an opcode byte,
//! then the opcode's fields (missing bytes read as zero), so that the fuzzer can build
//! sequences (a mission upload, then a download; a state, then a silence) and not only single
//! frames.

// The legacy MISSION_SET_CURRENT is still sent by old scripts: fuzzed on purpose.
#![allow(deprecated)]

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{decode_datagram, split_frames, Encoder, MavMessage, Signing};
use auvpilot_dialect::signing::{SecretKey, SigningPolicy, SigningState};

use crate::config::{LoadedScenario, Scenario};
use crate::service::config::LinkSettings;
use crate::service::vehicle_side::{Mode, VehicleSide};
use crate::sitl::RunSetup;
use auvpilot_core::clock::MonoTime;
use auvpilot_core::gcs::modes::FlightMode;
use auvpilot_core::gcs::params::{self, Tunables};
use auvpilot_core::gcs::{Gcs, GcsConfig, Refusal, VehicleControl};
use auvpilot_core::guidance::MissionItem;
use auvpilot_core::pilot::StateSample;
use auvpilot_core::vehicle_link::state_messages;

/// The fuzz targets by name (the names of `fuzz/fuzz_targets/*.rs` and `fuzz/corpus/*/`).
pub const TARGETS: [&str; 4] = ["codec", "mission", "params", "vehicle_link"];

/// Runs target `name` on `data`; `false` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "codec" => codec(data),
        "mission" => mission(data),
        "params" => parameters(data),
        "vehicle_link" => vehicle_link(data),
        _ => return false,
    }
    true
}

/// Reads fields off the fuzzer's bytes; past the end everything is zero.
pub struct Cursor<'a> {
    data: &'a [u8],
}

impl<'a> Cursor<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Cursor { data }
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn u8(&mut self) -> u8 {
        let (&first, rest) = self.data.split_first().unwrap_or((&0, &[]));
        self.data = rest;
        first
    }

    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }

    pub fn i32(&mut self) -> i32 {
        self.u32() as i32
    }

    pub fn f32(&mut self) -> f32 {
        f32::from_bits(self.u32())
    }

    /// Up to `n` bytes.
    pub fn bytes(&mut self, n: usize) -> &'a [u8] {
        let n = n.min(self.data.len());
        let (head, rest) = self.data.split_at(n);
        self.data = rest;
        head
    }
}

const KEY: [u8; 32] = [0x5A; 32];

/// The frame codec: splitting, decoding, signature checks, and signing what was decoded.
pub fn codec(data: &[u8]) {
    let scan = split_frames(data);
    let framed: usize = scan.frames.iter().map(|f| f.bytes.len()).sum();
    assert_eq!(
        framed + scan.garbage_bytes,
        data.len(),
        "every byte is a frame's or garbage"
    );
    let plain = decode_datagram(data, None);
    assert_eq!(plain.frames.len() + plain.rejected.len(), scan.frames.len());
    // A strict receiver verifies (and counts) every frame; it never accepts more than framed.
    let strict = Signing::with_policy(SecretKey::from_bytes(KEY), SigningPolicy::default(), 0);
    let verified = decode_datagram(data, Some(&strict));
    assert!(verified.frames.len() <= plain.frames.len());
    let stats = strict.stats();
    assert_eq!(
        stats.rejected() + stats.accepted_signed + stats.accepted_unsigned,
        scan.frames.len() as u64
    );
    // What decoded re-encodes, signed, and verifies once (and only once).
    let mut sender = SigningState::new(SecretKey::from_bytes(KEY), SigningPolicy::default(), 1);
    let mut receiver = SigningState::new(SecretKey::from_bytes(KEY), SigningPolicy::default(), 1);
    let mut encoder = Encoder::new(1, 1);
    for (_, msg) in plain.frames.iter().take(8) {
        let mut frame = encoder.encode_to_vec(msg);
        assert!(
            sender.sign(&mut frame, 10),
            "our own frame must be signable"
        );
        let again = split_frames(&frame);
        assert_eq!(again.frames.len(), 1, "a signed frame must frame");
        assert!(receiver.verify(&again.frames[0], 10).is_ok());
        assert!(
            receiver.verify(&again.frames[0], 10).is_err(),
            "replay accepted"
        );
    }
    // The GCS link's own decoder (raw commands and items) on the same bytes.
    let _ = auvpilot_core::gcs::wire::decode(data);
}

/// A vehicle that does what it is told (the GCS state machine is the target).
#[derive(Default)]
struct Obedient {
    armed: bool,
    mission: Option<Arc<[MissionItem]>>,
    tunables: Option<Tunables>,
}

impl VehicleControl for Obedient {
    fn set_armed(&mut self, armed: bool) -> Result<(), Refusal> {
        self.armed = armed;
        Ok(())
    }
    fn set_mode(&mut self, _mode: FlightMode) -> Result<(), Refusal> {
        Ok(())
    }
    fn set_mission(&mut self, items: Arc<[MissionItem]>) {
        self.mission = Some(items);
    }
    fn start_mission(&mut self, seq: u16) -> Result<(), Refusal> {
        match &self.mission {
            Some(items) if usize::from(seq) < items.len() => Ok(()),
            _ => Err(Refusal::denied("no such item")),
        }
    }
    fn apply_tunables(&mut self, tunables: &Tunables) {
        self.tunables = Some(tunables.clone());
    }
}

fn peer(port_byte: u8) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 40_000 + u16::from(port_byte % 3)))
}

struct GcsRig {
    gcs: Gcs,
    vehicle: Obedient,
    client: Encoder,
    /// Raw frames (items with any command id) from the ground station.
    items: auvpilot_core::gcs::wire::Wire,
    now: MonoTime,
}

impl GcsRig {
    fn new() -> GcsRig {
        let config = GcsConfig {
            origin: Some(auvpilot_core::gcs::mission::GeoOrigin {
                latitude_deg: 47.0,
                longitude_deg: 8.0,
            }),
            ..GcsConfig::default()
        };
        GcsRig {
            gcs: Gcs::new(config, Tunables::default(), MonoTime::ZERO),
            vehicle: Obedient::default(),
            client: Encoder::new(255, 190),
            items: auvpilot_core::gcs::wire::Wire::new(255, 190),
            now: MonoTime::ZERO,
        }
    }

    fn send(&mut self, from: u8, msg: &MavMessage) {
        let bytes = self.client.encode_to_vec(msg);
        self.send_bytes(from, &bytes);
    }

    fn send_bytes(&mut self, from: u8, bytes: &[u8]) {
        let out = self
            .gcs
            .on_datagram(bytes, peer(from), self.now, &mut self.vehicle);
        check_answers(&out);
    }

    fn tick(&mut self, millis: u8) {
        self.now = self.now + Duration::from_millis(u64::from(millis) * 20);
        let out = self.gcs.on_tick(self.now, &mut self.vehicle);
        check_answers(&out);
    }
}

/// Every datagram the GCS link sends is exactly one well-formed frame.
fn check_answers(out: &auvpilot_core::gcs::Datagrams) {
    for (_, bytes) in out {
        let scan = split_frames(bytes);
        assert_eq!(
            scan.frames.len(),
            1,
            "answer is not one frame: {bytes:02x?}"
        );
        assert_eq!(scan.garbage_bytes, 0);
    }
}

/// Commands a fuzzer should meet often (any u16 is possible too).
const COMMANDS: [u16; 8] = [16, 17, 18, 19, 21, 178, 300, 176];

/// A MISSION_ITEM_INT frame with any command id, frame and field values.
fn item(c: &mut Cursor<'_>, wire: &mut auvpilot_core::gcs::wire::Wire) -> Vec<u8> {
    let command_byte = c.u8();
    let command = if command_byte < 200 {
        COMMANDS[usize::from(command_byte) % COMMANDS.len()]
    } else {
        c.u16()
    };
    let item = auvpilot_core::gcs::wire::RawMissionItem {
        params: [c.f32(), c.f32(), c.f32(), c.f32()],
        x: c.i32(),
        y: c.i32(),
        z: c.f32(),
        seq: u16::from(c.u8() % 8),
        command,
        target_system: 1,
        target_component: 1,
        frame: c.u8() % 12,
        current: 0,
        autocontinue: 1,
        mission_type: 0,
    };
    wire.mission_item_int(&item)
}

/// The mission protocol (upload, download, clear, set current, start) with retries and two
/// ground stations at once.
pub fn mission(data: &[u8]) {
    let mut rig = GcsRig::new();
    let mut c = Cursor::new(data);
    let mut ops = 0;
    while !c.is_empty() && ops < 256 {
        ops += 1;
        let op = c.u8();
        let from = op >> 4;
        let msg = match op % 10 {
            0 => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                target_system: 1,
                target_component: 1,
                count: u16::from(c.u8() % 8),
                mission_type: mission_type(c.u8()),
                opaque_id: 0,
            }),
            1 => {
                let bytes = item(&mut c, &mut rig.items);
                rig.send_bytes(from, &bytes);
                continue;
            }
            2 => MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: mission_type(c.u8()),
            }),
            3 => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: u16::from(c.u8() % 8),
                target_system: 1,
                target_component: 1,
                mission_type: mission_type(c.u8()),
            }),
            4 => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: mission_type(c.u8()),
                ..Default::default()
            }),
            5 => MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: mission_type(c.u8()),
            }),
            6 => MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                seq: u16::from(c.u8() % 8),
                target_system: 1,
                target_component: 1,
            }),
            7 => {
                rig.tick(c.u8());
                continue;
            }
            8 => command(&mut c),
            _ => {
                // A raw datagram: whatever the fuzzer makes of it.
                let n = usize::from(c.u8());
                let bytes = c.bytes(n).to_vec();
                rig.send_bytes(from, &bytes);
                continue;
            }
        };
        rig.send(from, &msg);
        let stored = rig.gcs.mission().len();
        if let Some(items) = &rig.vehicle.mission {
            assert!(items.len() <= usize::from(stored.max(1)) * 8 + 8);
        }
    }
}

fn mission_type(byte: u8) -> MavMissionType {
    match byte % 4 {
        0 | 3 => MavMissionType::MAV_MISSION_TYPE_MISSION,
        1 => MavMissionType::MAV_MISSION_TYPE_FENCE,
        _ => MavMissionType::MAV_MISSION_TYPE_RALLY,
    }
}

fn command(c: &mut Cursor<'_>) -> MavMessage {
    let command = match c.u8() % 4 {
        0 => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        1 => MavCmd::MAV_CMD_MISSION_START,
        2 => MavCmd::MAV_CMD_DO_SET_MODE,
        _ => MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
    };
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: c.f32(),
        param2: c.f32(),
        param3: c.f32(),
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

/// The parameter protocol: whatever PARAM_SET brings, the table stays valid, every value reads
/// back, and a refused set changes nothing.
pub fn parameters(data: &[u8]) {
    let mut rig = GcsRig::new();
    let mut c = Cursor::new(data);
    let count = usize::from(params::count());
    let mut ops = 0;
    while !c.is_empty() && ops < 256 {
        ops += 1;
        let op = c.u8();
        let msg = match op % 4 {
            0 | 1 => param_set(&mut c, count),
            2 => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: c.u16() as i16,
                target_system: 1,
                target_component: 1,
                param_id: [0u8; 16].into(),
            }),
            _ => MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
        };
        let before = rig.gcs.tunables().clone();
        rig.send(op >> 4, &msg);
        check_tunables(&rig, &before, count);
    }
}

/// A PARAM_SET of a known parameter (or, one index past the table, of a name from the input)
/// with a value and a type from the input.
fn param_set(c: &mut Cursor, count: usize) -> MavMessage {
    let index = usize::from(c.u8()) % (count + 1);
    let mut name = [0u8; 16];
    match params::PARAMS.get(index) {
        Some(spec) => {
            let n = spec.name.len().min(16);
            name[..n].copy_from_slice(&spec.name.as_bytes()[..n]);
        }
        None => {
            let raw = c.bytes(16);
            name[..raw.len()].copy_from_slice(raw);
        }
    }
    let value = match c.u8() % 4 {
        0 => c.f32(),
        1 => f32::from(c.u8()) / 16.0,
        2 => f32::from_bits(c.u32() as i32 as u32),
        _ => -f32::from(c.u8()),
    };
    let param_type = match c.u8() % 3 {
        0 => MavParamType::MAV_PARAM_TYPE_REAL32,
        1 => MavParamType::MAV_PARAM_TYPE_INT32,
        _ => MavParamType::MAV_PARAM_TYPE_UINT8,
    };
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_value: value,
        param_type,
    })
}

/// After any parameter message: the tunables valid, a change applied to the vehicle, every
/// parameter readable.
fn check_tunables(rig: &GcsRig, before: &Tunables, count: usize) {
    let after = rig.gcs.tunables();
    if let Err(error) = after.validate() {
        panic!("PARAM_SET left the tunables invalid: {error}");
    }
    if after != before {
        assert_eq!(
            rig.vehicle.tunables.as_ref(),
            Some(after),
            "a change was not applied to the vehicle"
        );
    }
    for index in 0..count {
        let value = params::value(index, after).expect("every parameter reads");
        assert!(
            value.param_value.is_finite() || value.param_type == MavParamType::MAV_PARAM_TYPE_INT32
        );
    }
}

fn scenario() -> &'static LoadedScenario {
    static SCENARIO: OnceLock<LoadedScenario> = OnceLock::new();
    SCENARIO.get_or_init(|| {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        Scenario::load(&root.join("missions/paper_circle.toml"), &[])
            .expect("missions/paper_circle.toml loads")
    })
}

/// The vehicle link's state path, as `serve` builds it (the navigation filter on): states
/// (well-formed or not, from the plant or not, as AUV_STATE beside the standard pair or as the
/// standard pair alone, signed or not), silences that trip the watchdog, garbage; every
/// setpoint sent is finite. Each input runs twice: on an unsigned link, and on a link signed
/// with a key, where nothing but frames signed with that key may reach the assembler or the
/// filter, nor make thrust.
pub fn vehicle_link(data: &[u8]) {
    let Some(unsigned) = fuzzed_vehicle_side(None) else {
        return;
    };
    fly_vehicle_link(unsigned, None, data);
    let key = SecretKey::from_bytes([7; 32]);
    if let Some(signed) = fuzzed_vehicle_side(Some(&key)) {
        fly_vehicle_link(signed, Some(&key), data);
    }
}

/// The fuzzed link's plant and a stranger beside it.
const FUZZ_PLANT: SocketAddr =
    SocketAddr::new(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), 4560);
const FUZZ_STRANGER: SocketAddr =
    SocketAddr::new(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), 4561);

/// The vehicle side of the paper scenario with the navigation filter, signed with `key`.
fn fuzzed_vehicle_side(key: Option<&SecretKey>) -> Option<VehicleSide> {
    let loaded = scenario();
    let setup = RunSetup::new(loaded).ok()?;
    let navigator = crate::sitl::realistic::navigator_for(
        loaded.scenario.autopilot.navigation,
        &loaded.vehicle,
        setup.pilot.allocation.clone(),
    );
    let mut side = VehicleSide::new(
        setup.pilot,
        loaded.scenario.autopilot.controller.clone(),
        &LinkSettings::for_plant(FUZZ_PLANT),
        true,
        Mode::Mission,
        MonoTime::ZERO,
    )
    .with_navigation(auvpilot_core::nav::nav_loop::NavLoop::new(navigator, 50.0));
    side.set_signing(key.map(|key| Arc::new(Signing::strict(key.clone()))));
    Some(side)
}

fn fly_vehicle_link(mut side: VehicleSide, key: Option<&SecretKey>, data: &[u8]) {
    let mut encoder = Encoder::new(1, 200);
    let mut signer =
        key.map(|key| Encoder::new(1, 200).with_signing(Arc::new(Signing::strict(key.clone()))));
    let mut now = MonoTime::ZERO;
    let mut time_usec = 0u64;
    let mut signed_sent = false;
    let mut c = Cursor::new(data);
    let mut ops = 0;
    while !c.is_empty() && ops < 512 {
        ops += 1;
        let op = c.u8();
        match op % 5 {
            0 | 1 => {
                time_usec = time_usec.saturating_add(u64::from(c.u16()) * 10);
                let sample = fuzzed_sample(&mut c, op, time_usec);
                let sign = op & 0x10 != 0 && signer.is_some();
                let encoder = match signer.as_mut() {
                    Some(signer) if sign => signer,
                    _ => &mut encoder,
                };
                signed_sent |= sign;
                let bytes = state_datagram(encoder, &sample, op & 0x20 != 0);
                let from = if op & 0x40 != 0 {
                    FUZZ_STRANGER
                } else {
                    FUZZ_PLANT
                };
                side.handle_datagram(&bytes, from, now);
            }
            2 => {
                now = now + Duration::from_millis(u64::from(c.u8()) * 4);
                side.poll(now);
            }
            3 => {
                let n = usize::from(c.u8());
                let bytes = c.bytes(n).to_vec();
                side.handle_datagram(&bytes, FUZZ_PLANT, now);
            }
            _ => fuzzed_command(&mut side, c.u8()),
        }
        check_setpoints(side.reply(), key.is_some() && !signed_sent);
        let _ = side.take_events();
    }
    if key.is_some() && !signed_sent {
        let counters = side.counters();
        assert_eq!(
            (counters.states, counters.nav_messages),
            (0, 0),
            "{counters}"
        );
    }
}

fn fuzzed_sample(c: &mut Cursor<'_>, op: u8, time_usec: u64) -> StateSample {
    StateSample {
        time_usec: if op & 0x80 != 0 {
            u64::from(c.u32())
        } else {
            time_usec
        },
        north_m: small(c),
        east_m: small(c),
        yaw_rad: small(c),
        north_velocity_m_s: small(c),
        east_velocity_m_s: small(c),
        yaw_rate_rad_s: small(c),
    }
}

/// AUV_STATE with the standard pair, or the standard pair alone (`streams_only`: the path of
/// a real vehicle, into the filter).
fn state_datagram(encoder: &mut Encoder, sample: &StateSample, streams_only: bool) -> Vec<u8> {
    let mut bytes = Vec::new();
    let messages = state_messages(sample);
    let skip = usize::from(streams_only);
    for msg in &messages[skip..] {
        encoder.encode(msg, &mut bytes);
    }
    bytes
}

fn fuzzed_command(side: &mut VehicleSide, selector: u8) {
    match selector % 4 {
        0 => side.disarm(),
        1 => {
            let _ = side.arm();
        }
        2 => side.hold_here(),
        _ => side.set_mode(Mode::Manual),
    }
}

/// Mostly ordinary numbers, now and then anything at all (NaN, infinities, huge).
fn small(c: &mut Cursor<'_>) -> f64 {
    let selector = c.u8();
    if selector < 16 {
        f64::from(c.f32())
    } else {
        f64::from(c.u16() as i16) / 64.0
    }
}

/// Every setpoint finite; all zero when `no_thrust` (nothing flyable has come in).
fn check_setpoints(reply: &[u8], no_thrust: bool) {
    for (_, msg) in decode_datagram(reply, None).frames {
        match msg {
            MavMessage::HIL_ACTUATOR_CONTROLS(d) => {
                assert!(d.controls.iter().all(|v| v.is_finite()), "{:?}", d.controls);
                assert!(
                    !no_thrust || d.controls.iter().all(|v| *v == 0.0),
                    "thrust {:?} from frames the link's signing refuses",
                    d.controls
                );
            }
            MavMessage::AUV_WRENCH_SETPOINT(d) => assert!(
                [d.surge_force_n, d.sway_force_n, d.yaw_moment_nm]
                    .iter()
                    .all(|v| v.is_finite()),
                "{d:?}"
            ),
            _ => {}
        }
    }
}

/// Seed inputs as (fuzz target, file name, bytes).
pub type Seeds = Vec<(&'static str, String, Vec<u8>)>;

/// The seed corpus (`fuzz/corpus/TARGET/NAME`): inputs that reach the interesting paths at once,
/// for the fuzzer to mutate. `cargo run --release --example fuzz_seeds` writes them.
pub fn seeds() -> Seeds {
    let mut seeds = Vec::new();
    codec_seeds(&mut seeds);
    mission_seeds(&mut seeds);
    params_seeds(&mut seeds);
    vehicle_link_seeds(&mut seeds);
    seeds
}

/// Frames: plain, signed, a mission item, two in one datagram, a command, MAVLink 1.
fn codec_seeds(seeds: &mut Seeds) {
    let mut encoder = Encoder::new(255, 190);
    let heartbeat = encoder.encode_to_vec(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    let mut signed = heartbeat.clone();
    SigningState::new(SecretKey::from_bytes(KEY), SigningPolicy::default(), 7).sign(&mut signed, 7);
    let item_frame = item(
        &mut Cursor::new(&[1, 0, 0, 0x80, 0x3f]),
        &mut auvpilot_core::gcs::wire::Wire::new(255, 190),
    );
    let mut two = heartbeat.clone();
    two.extend_from_slice(&item_frame);
    let command = encoder.encode_to_vec(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    let mut v1 = auvpilot_dialect::mavlink_core::MAVLinkV1MessageRaw::new();
    v1.serialize_message(
        auvpilot_dialect::codec::MavHeader::default(),
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    );
    for (name, bytes) in [
        ("heartbeat", heartbeat),
        ("signed_heartbeat", signed),
        ("mission_item", item_frame),
        ("two_frames", two),
        ("command_long", command),
        ("mavlink1", v1.raw_bytes().to_vec()),
    ] {
        seeds.push(("codec", name.to_string(), bytes));
    }
}

fn mission_seeds(seeds: &mut Seeds) {
    // Upload two items (count, item 0, item 1), download them, start, tick.
    let upload = vec![
        0, 2, 0, // MISSION_COUNT 2
        1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        1, 1, 2, 0, 0, 0x80, 0x3f, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
        0, 0, 0, 0, 1, 1, // item 1 (LOITER_TURNS)
        2, 0, // REQUEST_LIST
        3, 0, 0, 3, 1, 0, 4, 0, // REQUEST_INT 0, 1, ACK
        8, 1, 0, 0, 0, 0, // MISSION_START
        7, 50, 7, 100, // ticks
    ];
    seeds.push(("mission", "upload_download_start".to_string(), upload));
    seeds.push((
        "mission",
        "clear_set_current".to_string(),
        vec![5, 0, 6, 1, 7, 200, 0, 3, 0, 7, 255],
    ));
}

fn params_seeds(seeds: &mut Seeds) {
    // Every parameter set to a plain value, then the list.
    let mut all = Vec::new();
    for index in 0..params::count() as u8 {
        all.extend_from_slice(&[0, index, 1, 16, 0]);
    }
    all.push(3);
    seeds.push(("params", "set_every_parameter".to_string(), all));
    seeds.push((
        "params",
        "read_by_index".to_string(),
        vec![2, 3, 0, 2, 0xff, 0xff],
    ));
}

fn vehicle_link_seeds(seeds: &mut Seeds) {
    // 200 ordinary states at 1 ms, a silence past the watchdog, then states again.
    let mut flight = Vec::new();
    for _ in 0..200 {
        flight.extend_from_slice(&[
            0, 100, 0, 16, 0, 0, 16, 0, 0, 16, 0, 0, 16, 0, 0, 16, 0, 0, 16, 0, 0,
        ]);
    }
    flight.extend_from_slice(&[2, 200, 2, 200]);
    for _ in 0..20 {
        flight.extend_from_slice(&[0, 100, 0]);
    }
    seeds.push(("vehicle_link", "states_silence_states".to_string(), flight));
}
