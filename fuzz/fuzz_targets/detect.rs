//! The colour-blob detector on any bytes as an image: see formation_vision::fuzz.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| formation_vision::fuzz::image(data));
