//! Trained initial contexts (spec §8.3.8, format 1.17): a grid file names table 1 in a `CTXP`
//! section and its direct contexts start from it; files with and without it decode, `--no-learned`
//! and `--max-version 1.16` write the file of before, the output does not depend on the threads,
//! and a hostile `CTXP` section is an error, never a panic.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::container::raw::{FILE_HEADER_SIZE, SECTION_HEADER_SIZE};
use pct::container::version::features_allowed;
use pct::container::{self, TAG_CONTEXTS};
use pct::formats::{read, Format};
use pct::{Budget, Limits, PointCloud};
use std::path::Path;

fn sweep() -> PointCloud {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/kitti-raw-6000.bin");
    let bytes = std::fs::read(&path).unwrap();
    read(&bytes, Format::from_extension(&path).unwrap(), &Budget::new(Limits::default())).unwrap()
}

/// The sweep on the grid (no scan order), in several chunks so that each starts from the table.
fn grid(step: f64) -> EncodeOptions {
    EncodeOptions { step, scan: false, chunk_points: 1500, ..EncodeOptions::default() }
}

fn parse(file: &[u8]) -> Result<container::Container<'_>, container::ContainerError> {
    container::parse(file, &Budget::new(Limits::default()))
}

/// Byte offset of the file's `CTXP` section.
fn contexts_section(file: &[u8]) -> usize {
    let c = parse(file).unwrap();
    let mut at = FILE_HEADER_SIZE;
    for (tag, len) in &c.sections {
        if *tag == TAG_CONTEXTS {
            return at;
        }
        at += *len as usize;
    }
    panic!("no CTXP section");
}

/// Rewrites the section at `at` to hold `payload` (of its old length, so no offset moves), its
/// checksums sealed again.
fn reseal(file: &[u8], at: usize, payload: &[u8]) -> Vec<u8> {
    let old_len = u64::from_le_bytes(file[at + 8..at + 16].try_into().unwrap()) as usize;
    let mut header = file[at..at + SECTION_HEADER_SIZE].to_vec();
    header[8..16].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    header[16..24].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    header[24..28].copy_from_slice(&crc32fast::hash(payload).to_le_bytes());
    let crc = crc32fast::hash(&header[..28]);
    header[28..32].copy_from_slice(&crc.to_le_bytes());
    let mut out = file[..at].to_vec();
    out.extend_from_slice(&header);
    out.extend_from_slice(payload);
    let rest = &file[at + SECTION_HEADER_SIZE + old_len..];
    out.extend_from_slice(rest);
    out
}

#[test]
fn grid_files_name_the_table_and_decode_with_and_without_it() {
    let cloud = sweep();
    for step in [0.01, 0.05, 0.2] {
        let with = encode(&cloud, &grid(step)).unwrap();
        let without = encode(&cloud, &EncodeOptions { context_priors: false, ..grid(step) }).unwrap();
        let h = parse(&with).unwrap().header;
        assert_eq!((h.context_table, h.version_minor), (Some(1), 17), "step {step}");
        assert!(h.chunk_count > 1, "step {step}: {} chunks", h.chunk_count);
        let old = parse(&without).unwrap().header;
        assert_eq!(old.context_table, None);
        assert!(old.version_minor < 17, "step {step}: 1.{}", old.version_minor);
        assert_ne!(with, without, "step {step}: the table changes the chunks' bytes");
        let a = decode(&with, &DecodeOptions::default()).unwrap().cloud;
        let b = decode(&without, &DecodeOptions::default()).unwrap().cloud;
        assert_eq!(a.positions, b.positions, "step {step}: the same points either way");
        assert_eq!(a.intensity, b.intensity, "step {step}");
        assert_eq!(a.len(), cloud.len());
    }
}

#[test]
fn without_learned_parts_or_below_1_17_the_file_is_that_of_before() {
    let cloud = sweep();
    for step in [0.01, 0.2] {
        let untrained = encode(&cloud, &EncodeOptions { trained: false, ..grid(step) }).unwrap();
        let plain = EncodeOptions { trained: false, context_priors: false, ..grid(step) };
        assert_eq!(untrained, encode(&cloud, &plain).unwrap(), "step {step}: --no-learned names no table");
        let old = encode(&cloud, &grid(step).within(features_allowed(16))).unwrap();
        let off = encode(&cloud, &EncodeOptions { context_priors: false, ..grid(step) }).unwrap();
        assert_eq!(old, off, "step {step}: --max-version 1.16 is the file without the table");
        assert!(parse(&old).unwrap().sections.iter().all(|(t, _)| *t != TAG_CONTEXTS));
    }
}

#[test]
fn the_table_saves_bytes_on_a_kitti_sweep_at_coarse_steps() {
    let cloud = sweep();
    let with = encode(&cloud, &grid(0.2)).unwrap();
    let without = encode(&cloud, &EncodeOptions { context_priors: false, ..grid(0.2) }).unwrap();
    assert!(with.len() < without.len(), "{} bytes with the table, {} without", with.len(), without.len());
}

#[test]
fn output_bytes_do_not_depend_on_threads() {
    let cloud = sweep();
    let one = encode(&cloud, &EncodeOptions { threads: 1, ..grid(0.05) }).unwrap();
    let four = encode(&cloud, &EncodeOptions { threads: 4, ..grid(0.05) }).unwrap();
    assert_eq!(one, four);
    let d1 = decode(&one, &DecodeOptions { threads: 1, ..Default::default() }).unwrap().cloud;
    let d4 = decode(&one, &DecodeOptions { threads: 4, ..Default::default() }).unwrap().cloud;
    assert_eq!(d1.positions, d4.positions);
}

#[test]
fn a_hostile_contexts_section_is_an_error_never_a_panic() {
    let cloud = sweep();
    let file = encode(&cloud, &grid(0.05)).unwrap();
    let at = contexts_section(&file);
    let expect_err = |bytes: &[u8], what: &str| {
        let e = decode(bytes, &DecodeOptions::default()).expect_err(what).to_string();
        assert!(e.contains("CTXP"), "{what}: {e}");
    };
    // Unknown tables, and payloads of other lengths: the section's length is unchanged for one
    // byte, so every other offset holds.
    for id in [0u8, 2, 255] {
        expect_err(&reseal(&file, at, &[id]), &format!("table {id}"));
    }
    // A second CTXP section.
    let section = &file[at..at + SECTION_HEADER_SIZE + 1];
    let mut twice = file[..at].to_vec();
    twice.extend_from_slice(section);
    twice.extend_from_slice(&file[at..]);
    assert!(decode(&twice, &DecodeOptions::default()).is_err(), "a second CTXP");
    // A 1.17 section in a file that says 1.16.
    let mut older = file.clone();
    older[10..12].copy_from_slice(&16u16.to_le_bytes());
    let crc_at = FILE_HEADER_SIZE - 4;
    let crc = crc32fast::hash(&older[..crc_at]);
    older[crc_at..FILE_HEADER_SIZE].copy_from_slice(&crc.to_le_bytes());
    expect_err(&older, "CTXP in a 1.16 file");
    // Every flipped bit of the section, with and without its checksums sealed again.
    for i in 0..SECTION_HEADER_SIZE + 1 {
        for bit in 0..8 {
            let mut b = file.clone();
            b[at + i] ^= 1 << bit;
            let _ = decode(&b, &DecodeOptions::default());
            if i >= SECTION_HEADER_SIZE {
                let _ = decode(&reseal(&file, at, &[b[at + i]]), &DecodeOptions::default());
            }
        }
    }
}
