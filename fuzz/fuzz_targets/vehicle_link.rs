#![no_main]
//! Fuzz target `vehicle_link`: see `auvpilot::fuzzing`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    auvpilot::fuzzing::run("vehicle_link", data);
});
