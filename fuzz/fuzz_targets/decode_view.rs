//! The view decoder on any bytes, in both wire formats: see formation_wire::fuzz.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| formation_wire::fuzz::target("decode_view", data));
