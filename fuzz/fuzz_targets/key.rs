//! The key property on any bytes: see formation_wire::fuzz.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| formation_wire::fuzz::target("key", data));
