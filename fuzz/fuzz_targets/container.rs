//! The container layer alone: file header, sections, LASM, CIDX (spec §2–§6).
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::{container, Budget, Limits};

fuzz_target!(|data: &[u8]| {
    let _ = container::parse(data, &Budget::new(Limits::fuzzing()));
});
