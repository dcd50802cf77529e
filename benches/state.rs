//! Cost of keeping state: one durable, atomic record write (temp file, fsync, rename, directory
//! fsync) of a parameter record and of a 100-item mission record, in a temporary directory on
//! the file system of `TMPDIR`. This is the time a PARAM_SET or a mission upload's final
//! MISSION_ACK waits before it leaves (and the service's loop with it).

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use auvpilot::state::{record, StateDir};

fn writes(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let state = StateDir::open(dir.path()).expect("state dir");
    let params: String = (0..30)
        .map(|i| format!("\"CTL_PARAM_{i:02}\": {}", 0.1 * f64::from(i)))
        .collect::<Vec<_>>()
        .join(",\n");
    let params = format!("{{{params}}}");
    let mission = "x".repeat(100 * 130);
    c.bench_function("state_write_params_durable", |b| {
        b.iter(|| state.write("params", black_box(params.as_bytes())))
    });
    c.bench_function("state_write_mission_100_items_durable", |b| {
        b.iter(|| state.write("mission", black_box(mission.as_bytes())))
    });
    let bytes = record::encode("params", params.as_bytes());
    c.bench_function("state_record_decode_params", |b| {
        b.iter(|| record::decode("params", black_box(&bytes)).map(<[u8]>::len))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = writes
}
criterion_main!(benches);
