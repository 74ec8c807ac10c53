//! The endpoint parser on any bytes: see formation_runtime::fuzz.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| formation_runtime::fuzz::target("endpoint", data));
