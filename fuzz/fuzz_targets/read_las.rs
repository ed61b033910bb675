//! The Las reader on arbitrary bytes: an error or a cloud, never a panic or a huge allocation.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::formats::{read, Format};
use pct::{Budget, Limits};

fuzz_target!(|data: &[u8]| {
    if let Ok(cloud) = read(data, Format::Las, &Budget::new(Limits::fuzzing())) {
        if let Some(i) = &cloud.intensity {
            assert_eq!(i.len(), cloud.len());
        }
    }
});
