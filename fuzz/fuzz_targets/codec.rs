#![no_main]
//! Fuzz target `codec`: see `auvpilot::fuzzing`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    auvpilot::fuzzing::run("codec", data);
});
