//! Full decode of a `.pct`: container plus every chunk payload (spec §2–§10).
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::codec::{decode, DecodeOptions};
use pct::Limits;

fuzz_target!(|data: &[u8]| {
    let opts = DecodeOptions { limits: Limits::fuzzing(), threads: 1, ..Default::default() };
    if let Ok(d) = decode(data, &opts) {
        assert_eq!(d.cloud.len() as u64, d.header.point_count);
    }
});
