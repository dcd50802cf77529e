#![no_main]
//! Fuzz target `params`: see `auvpilot::fuzzing`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    auvpilot::fuzzing::run("params", data);
});
