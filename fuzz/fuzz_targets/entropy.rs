//! The range decoder and integer binarisations on arbitrary bytes (spec §7): never panic, and
//! over-reads are reported.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::entropy::{BitModel, Decoder, IntModel, UIntModel};

fuzz_target!(|data: &[u8]| {
    let mut dec = Decoder::new(data);
    let (mut u, mut s, mut b) = (UIntModel::default(), IntModel::default(), BitModel::default());
    for i in 0..256 {
        match i % 4 {
            0 => drop(u.decode(&mut dec)),
            1 => drop(s.decode(&mut dec)),
            2 => drop(dec.bit(&mut b)),
            _ => drop(dec.raw_bits(7)),
        }
        if dec.overrun() {
            assert!(dec.position() <= data.len());
            break;
        }
    }
});
