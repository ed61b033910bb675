//! Full decode of a `.pct`: container plus every chunk payload (spec §2–§10). A decoded cloud has
//! the header's point count, or with a density table (spec §10.3) at least that and at most 255
//! points per coded one, and one intensity, class, returns, flags and colour value per point (when
//! the file has them).
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::codec::{decode, DecodeOptions};
use pct::{container, Budget, Limits};

fuzz_target!(|data: &[u8]| {
    let opts = DecodeOptions { limits: Limits::fuzzing(), threads: 1, ..Default::default() };
    if let Ok(d) = decode(data, &opts) {
        let n = d.cloud.len() as u64;
        let dens = container::parse(data, &Budget::new(Limits::fuzzing())).expect("decoded, so it parses").density;
        if dens.is_some() {
            assert!(n >= d.header.point_count && n <= 255 * d.header.point_count, "{n} of {}", d.header.point_count);
        } else {
            assert_eq!(n, d.header.point_count);
        }
        if let Some(i) = &d.cloud.intensity {
            assert_eq!(i.len() as u64, n);
        }
        assert_eq!(d.cloud.intensity.is_some(), d.header.has_intensity());
        assert_eq!(d.cloud.classification.as_ref().map(|c| c.len() as u64), d.header.has_classification().then_some(n));
        assert_eq!(d.cloud.returns.as_ref().map(|r| r.len() as u64), d.header.has_returns().then_some(n));
        assert_eq!(d.cloud.flags.as_ref().map(|f| f.len() as u64), d.header.has_flags().then_some(n));
        assert_eq!(d.cloud.colour.as_ref().map(|c| c.len() as u64), d.header.has_colour().then_some(n));
        // Spec §10.2: an 8-bit file's colours are multiples of 257.
        if d.header.colour_bits == 8 {
            assert!(d.cloud.colour.iter().flatten().flatten().all(|&v| v % 257 == 0));
        }
    }
});
