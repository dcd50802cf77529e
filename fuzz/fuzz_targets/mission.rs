#![no_main]
//! Fuzz target `mission`: see `auvpilot::fuzzing`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    auvpilot::fuzzing::run("mission", data);
});
