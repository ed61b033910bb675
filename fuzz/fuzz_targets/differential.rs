//! Decoding paths must agree: one thread versus several (chunks decoded in parallel); the
//! container parser versus the full decoder on whether the container is valid; and a region query
//! (spec §6.1) versus the whole decoding filtered to the region.
#![no_main]
use libfuzzer_sys::fuzz_target;
use pct::codec::region::Region;
use pct::codec::{decode, DecodeOptions};
use pct::{container, Budget, Limits, PointCloud};

fuzz_target!(|data: &[u8]| {
    let one = decode(data, &DecodeOptions { limits: Limits::fuzzing(), threads: 1, ..Default::default() });
    let three = decode(data, &DecodeOptions { limits: Limits::fuzzing(), threads: 3, ..Default::default() });
    match (&one, &three) {
        (Ok(a), Ok(b)) => assert_eq!(a.cloud, b.cloud),
        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
        _ => panic!("thread count changed the outcome: {:?} vs {:?}", one.is_ok(), three.is_ok()),
    }
    let Ok(whole) = one else { return };
    assert!(container::parse(data, &Budget::new(Limits::fuzzing())).is_ok());
    let Some((lo, _)) = whole.cloud.bounds() else { return };
    // The box from the lowest corner to one of the decoded points (which one, from the input's
    // length): its faces pass through points.
    let corner = whole.cloud.positions[data.len() % whole.cloud.len()];
    let Ok(region) = Region::new(lo, corner) else { return };
    let part = decode(data, &DecodeOptions { limits: Limits::fuzzing(), region: Some(region), ..Default::default() })
        .expect("a file that decodes whole decodes any region of it");
    assert!(part.cloud == inside(&whole.cloud, &region), "the region's points differ from the whole decoding's");
});

/// The points of `c` in `r`, with their values.
fn inside(c: &PointCloud, r: &Region) -> PointCloud {
    let keep: Vec<usize> = (0..c.len()).filter(|&i| r.contains(&c.positions[i])).collect();
    fn pick<T: Copy>(v: &Option<Vec<T>>, keep: &[usize]) -> Option<Vec<T>> {
        v.as_ref().map(|v| keep.iter().map(|&i| v[i]).collect())
    }
    PointCloud {
        positions: keep.iter().map(|&i| c.positions[i]).collect(),
        intensity: pick(&c.intensity, &keep),
        classification: pick(&c.classification, &keep),
        returns: pick(&c.returns, &keep),
        flags: pick(&c.flags, &keep),
        colour: pick(&c.colour, &keep),
        las: c.las.clone(),
        las_fields: c.las_fields.clone().map(|mut f| {
            let mut mask = vec![false; c.len()];
            keep.iter().for_each(|&i| mask[i] = true);
            f.retain(&mask);
            f
        }),
    }
}
