//! The scenario parser on any text; an accepted scenario must run: see formation_sim::fuzz.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        formation_sim::fuzz::scenario_text(text);
    }
});
