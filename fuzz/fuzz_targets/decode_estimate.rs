//! The estimate decoder on any bytes, in both wire formats: see formation_robot::fuzz.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| formation_robot::fuzz::target("decode_estimate", data));
