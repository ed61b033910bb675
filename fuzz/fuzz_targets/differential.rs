//! Two decoding paths must agree: one thread versus several (chunks decoded in parallel), and the
//! container parser versus the full decoder on whether the container is valid.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::codec::{decode, DecodeOptions};
use pct::{container, Budget, Limits};

fuzz_target!(|data: &[u8]| {
    let one = decode(data, &DecodeOptions { limits: Limits::fuzzing(), threads: 1, ..Default::default() });
    let three = decode(data, &DecodeOptions { limits: Limits::fuzzing(), threads: 3, ..Default::default() });
    match (&one, &three) {
        (Ok(a), Ok(b)) => assert_eq!(a.cloud, b.cloud),
        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
        _ => panic!("thread count changed the outcome: {:?} vs {:?}", one.is_ok(), three.is_ok()),
    }
    if one.is_ok() {
        assert!(container::parse(data, &Budget::new(Limits::fuzzing())).is_ok());
    }
});
