//! LAS 1.0 - 1.4 and LAZ (LASzip-compressed LAS) reader and writer. Every field of a point record
//! is kept: positions, intensity, classification, returns and classification flags, colour in
//! the cloud's own columns, the rest (GPS time, scan angle, user data, point source id, scan
//! direction, edge of flight line, scanner channel, NIR, wave packets, extra bytes) in
//! [`PointCloud::las_fields`], and the header fields, VLRs and EVLRs in [`PointCloud::las`], so
//! that a file read and written back has the same point records, byte for byte, and the same header.
//!
//! The reader ([`read()`]) accepts point formats 0 - 10, with or without extra bytes, uncompressed or LAZ.
//! Uncompressed point records are decoded here straight from the input bytes; LAZ point data goes
//! through `las::Reader`. The `las` and `laz` crates size buffers from header fields without
//! checking them against the input, so the header, VLRs and EVLRs, and for LAZ the LASzip item
//! list, chunk table and layer sizes, are checked here first; a panic inside the LAZ decoder (it
//! can divide by zero on corrupt data) is turned into an error.
//!
//! The writer ([`write()`]) writes the header, VLRs, records and EVLRs itself (the LAZ point data
//! through the `laz` crate's compressor), so a value that the source held but a LAS version
//! forbids (return 6 of 6 in a LAS 1.2 file, which the `las` crate refuses) is written as the
//! source had it, and one the point format cannot hold at all (a class over 31 or a return over 7
//! in formats 0 - 5) is an error naming the point, the field and the value, before anything is
//! written. With [`PointCloud::las`] it keeps the source's version, point format, scale and
//! offset, file source id, global encoding, GUID, system identifier, generating software and
//! creation date; the point count, counts by return and bounds are those of the points written
//! (a source's own, when they were right). It keeps the VLRs and EVLRs except the LASzip VLR
//! (the compressor's own is written in its place for LAZ), the Extra Bytes VLR when no extra
//! bytes are written, and COPC records (the points are no longer a COPC octree). Not kept: the
//! bytes of a header longer than its version's and those between the VLRs and the point data, a
//! VLR's reserved field, and string fields past their first NUL or not UTF-8. Without
//! [`PointCloud::las_fields`] of the header's point format those fields are written as zero (the
//! return number and number of returns as 1 when the cloud has no returns). Class 12 (overlap in
//! point formats 0 - 5) is written as class 12; there the overlap flag is not written (formats
//! 0 - 5 have none). Without [`PointCloud::las`], it writes LAS 1.2 point format 0 (2 with
//! colour) at scale 0.001 with the offset at the floor of the bounding-box minimum, or LAS 1.4
//! point format 6 (7 with colour) when a class does not fit format 0's five bits, a return its
//! three, or a point has the overlap flag.

mod fields;
mod read;
mod write;

pub use read::read;
pub use write::write;

use super::FormatError;
use crate::cloud::LasVlr;

const FORMAT: &str = "LAS";

/// Size of the smallest (LAS 1.0 - 1.2) header.
const MIN_HEADER: usize = 227;

fn malformed(at: impl Into<String>, what: impl Into<String>) -> FormatError {
    FormatError::malformed(FORMAT, at, what)
}

/// A las-crate error; its I/O errors (a failing output) stay I/O errors.
fn las_error(e: las::Error) -> FormatError {
    match e {
        las::Error::Io(e) => FormatError::Io(e),
        other => FormatError::Las(other.to_string()),
    }
}

fn is_laszip(vlr: &LasVlr) -> bool {
    vlr.user_id == "laszip encoded" && vlr.record_id == 22204
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a failed unwrap is a failed test
mod tests {
    use super::fields::colour_offset;
    use super::*;
    use crate::cloud::{LasMetadata, PointCloud};
    use crate::limits::{Budget, Limits};
    use std::io::{self, Cursor, Read, Seek, SeekFrom, Write};

    fn budget() -> Budget {
        Budget::new(Limits::fuzzing())
    }

    /// Writes through a temporary file (the writer wants an owned `'static` output).
    fn written(cloud: &PointCloud, laz: bool) -> Vec<u8> {
        let mut file = tempfile::tempfile().unwrap();
        write(cloud, laz, file.try_clone().unwrap()).unwrap();
        let mut bytes = Vec::new();
        file.seek(SeekFrom::Start(0)).unwrap();
        file.read_to_end(&mut bytes).unwrap();
        bytes
    }

    fn at(e: FormatError) -> String {
        match e {
            FormatError::Malformed { at, what, .. } => format!("{at}: {what}"),
            other => panic!("expected Malformed, got {other:?}"),
        }
    }

    fn cloud(n: usize) -> PointCloud {
        PointCloud {
            positions: (0..n).map(|i| [i as f64 * 0.5, -(i as f64), 100.0 + i as f64 * 0.001]).collect(),
            intensity: Some((0..n).map(|i| i as f32).collect()),
            ..PointCloud::default()
        }
    }

    fn put_u32(bytes: &mut [u8], at: usize, v: u32) {
        bytes[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }

    fn get_u32(bytes: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
    }

    /// A LAS 1.4 file with one VLR and one EVLR.
    fn las14(laz: bool) -> Vec<u8> {
        let vlr =
            |user: &str, data: Vec<u8>| LasVlr { user_id: user.into(), record_id: 1, description: "d".into(), data };
        let meta = LasMetadata {
            version: (1, 4),
            point_format: 7,
            scale: [0.001; 3],
            vlrs: vec![vlr("pct-test", vec![1, 2, 3])],
            evlrs: vec![vlr("pct-test-e", vec![4; 10])],
            ..LasMetadata::default()
        };
        written(&PointCloud { las: Some(meta), ..cloud(100) }, laz)
    }

    #[test]
    fn truncated_point_data_names_the_byte_and_the_count() {
        let file = written(&cloud(3), false);
        let e = at(read(&file[..file.len() - 1], &budget()).unwrap_err());
        assert!(e.starts_with(&format!("byte {}", file.len() - 1)), "{e}");
        assert!(e.contains("claims 3 points of 20 bytes") && e.contains("only 2 of them"), "{e}");
        for len in 0..file.len() {
            assert!(read(&file[..len], &budget()).is_err(), "cut at {len}");
        }
    }

    #[test]
    fn truncated_laz_is_an_error() {
        let file = written(&cloud(500), true);
        assert_eq!(read(&file, &budget()).unwrap().len(), 500);
        for len in (0..file.len()).step_by(7) {
            assert!(read(&file[..len], &budget()).is_err(), "cut at {len}");
        }
    }

    #[test]
    fn huge_claimed_counts_fail_fast() {
        for laz in [false, true] {
            let mut file = written(&cloud(10), laz);
            put_u32(&mut file, 107, 4_000_000_000);
            let b = budget();
            assert!(matches!(read(&file, &b), Err(FormatError::Limit(_))), "laz {laz}");
            assert_eq!(b.used(), 0);
            // Within the point limit but beyond the data.
            put_u32(&mut file, 107, 1 << 20);
            assert!(read(&file, &budget()).is_err(), "laz {laz}");
        }
        let mut file = written(&cloud(10), false);
        put_u32(&mut file, 100, u32::MAX);
        assert!(at(read(&file, &budget()).unwrap_err()).contains("VLR 0 of 4294967295"));
    }

    #[test]
    fn hostile_evlr_and_chunk_table_sizes_are_refused() {
        for laz in [false, true] {
            let file = las14(laz);
            let back = read(&file, &budget()).unwrap();
            let meta = back.las.unwrap();
            assert_eq!(meta.evlrs.len(), 1);
            assert_eq!(meta.evlrs[0].data, vec![4; 10]);
            // EVLR length field: 60-byte EVLR header, length at +20.
            let evlr = u64::from_le_bytes(file[235..243].try_into().unwrap()) as usize;
            let mut bad = file.clone();
            bad[evlr + 20..evlr + 28].copy_from_slice(&(1u64 << 60).to_le_bytes());
            assert!(at(read(&bad, &budget()).unwrap_err()).contains("EVLR 0 of 1 runs past the end"));
            let mut bad = file.clone();
            put_u32(&mut bad, 243, 2);
            assert!(at(read(&bad, &budget()).unwrap_err()).contains("EVLR 1 of 2"));
        }
        let mut file = written(&cloud(10), true);
        let start = get_u32(&file, 96) as usize;
        let table = i64::from_le_bytes(file[start..start + 8].try_into().unwrap()) as usize;
        put_u32(&mut file, table + 4, u32::MAX);
        let e = at(read(&file, &budget()).unwrap_err());
        assert!(e.contains("chunk table claims 4294967295 chunks"), "{e}");
    }

    #[test]
    fn hostile_laz_layers_and_items_are_refused() {
        let file = las14(true);
        let start = get_u32(&file, 96) as usize;
        // Point format 7: Point14 (30 raw bytes) and RGB14 (6), then the point count, then the
        // first of 10 layer sizes.
        let mut bad = file.clone();
        put_u32(&mut bad, start + 8 + 36 + 4, 0xFFFF_FF00);
        let e = at(read(&bad, &budget()).unwrap_err());
        assert!(e.contains("LAZ chunk 0 claims"), "{e}");
        let vlr = file.windows(14).position(|w| w == b"laszip encoded").unwrap() - 2;
        let mut bad = file.clone();
        bad[vlr + 54 + 32..vlr + 54 + 34].copy_from_slice(&[0, 0]);
        assert!(at(read(&bad, &budget()).unwrap_err()).contains("lists no items"));
    }

    #[test]
    fn every_point_format_round_trips() {
        for point_format in 0..=10u8 {
            let meta = LasMetadata { version: (1, 4), point_format, scale: [0.001; 3], ..LasMetadata::default() };
            // On the millimetre grid, computed as the reader computes it, so that it reads back exactly.
            let grid = |k: i32| 0.001 * f64::from(k);
            let positions = (0..300).map(|i| [grid(500 * i), grid(-1000 * i), grid(100_000 + i)]).collect();
            // Every class the format holds, 12 (overlap in formats 0 - 5) included.
            let top = if point_format >= 6 { 256 } else { 32 };
            let classification = Some((0..300).map(|i| (i * 7 % top) as u8).collect());
            // Every return the format holds (three bits each in formats 0 - 5, four in 6 - 10).
            let max = if point_format >= 6 { 16 } else { 8 };
            let returns = Some((0..300).map(|i| [(i % max) as u8, (i / max % max) as u8]).collect());
            // Every flag the format holds: synthetic, key point, withheld; overlap in 6 - 10 only.
            let bits = if point_format >= 6 { 16 } else { 8 };
            let flags = Some((0..300).map(|i| (i * 5 % bits) as u8).collect());
            // Colours, in the formats that hold them, over the whole 16-bit range.
            let colour = colour_offset(point_format).map(|_| {
                (0..300u32).map(|i| [i * 219 % 65536, i * 7919 % 65536, 65535 - i].map(|v| v as u16)).collect()
            });
            let c = PointCloud { positions, las: Some(meta), classification, returns, flags, colour, ..cloud(300) };
            for laz in [false, true] {
                let back = read(&written(&c, laz), &budget()).unwrap();
                assert_eq!(back.positions, c.positions, "PF {point_format}, laz {laz}");
                assert_eq!(back.intensity, c.intensity);
                assert_eq!(back.classification, c.classification, "PF {point_format}, laz {laz}");
                assert_eq!(back.returns, c.returns, "PF {point_format}, laz {laz}");
                assert_eq!(back.flags, c.flags, "PF {point_format}, laz {laz}");
                assert_eq!(back.colour, c.colour, "PF {point_format}, laz {laz}");
                assert_eq!(back.colour.is_some(), [2, 3, 5, 7, 8, 10].contains(&point_format));
                assert_eq!(back.las.unwrap().point_format, point_format);
            }
        }
    }

    #[test]
    fn colour_without_metadata_picks_a_format_that_holds_it() {
        let mut c = cloud(3);
        c.colour = Some(vec![[0, 1, 2], [65535, 256, 255], [7, 8, 9]]);
        for (classes, want) in [(vec![2, 31, 6], ((1, 2), 2)), (vec![2, 200, 6], ((1, 4), 7))] {
            c.classification = Some(classes);
            for laz in [false, true] {
                let back = read(&written(&c, laz), &budget()).unwrap();
                assert_eq!(back.colour, c.colour);
                assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(want));
            }
        }
    }

    #[test]
    fn classes_that_do_not_fit_the_point_format_are_errors_or_widen_it() {
        let mut c = cloud(3);
        c.classification = Some(vec![2, 32, 6]);
        // Without LAS metadata the writer picks a format that holds every class.
        let back = read(&written(&c, false), &budget()).unwrap();
        assert_eq!(back.classification, c.classification);
        assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(((1, 4), 6)));
        c.classification = Some(vec![2, 31, 6]);
        let back = read(&written(&c, true), &budget()).unwrap();
        assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(((1, 2), 0)));
        // A format 1 header (from a .pct's LASM) with a class over 31: an error naming the point.
        c.classification = Some(vec![2, 6, 200]);
        c.las = Some(LasMetadata { version: (1, 2), point_format: 1, scale: [0.001; 3], ..LasMetadata::default() });
        let e = write(&c, false, Cursor::new(Vec::new())).unwrap_err().to_string();
        assert!(e.contains("point 2: class 200 does not fit LAS point format 1"), "{e}");
        c.classification = Some(vec![2]);
        let e = write(&c, false, Cursor::new(Vec::new())).unwrap_err().to_string();
        assert!(e.contains("3 points but 1 classes"), "{e}");
        // Returns: over 7 do not fit formats 0 - 5 either.
        c.classification = None;
        c.returns = Some(vec![[1, 1], [2, 8], [1, 2]]);
        let e = write(&c, false, Cursor::new(Vec::new())).unwrap_err().to_string();
        assert!(e.contains("point 1: return 2 of 8 does not fit LAS point format 1 (0 to 7)"), "{e}");
        c.las = None;
        let back = read(&written(&c, true), &budget()).unwrap();
        assert_eq!(back.returns, c.returns);
        assert_eq!(back.las.map(|m| (m.version, m.point_format)), Some(((1, 4), 6)));
        // Without returns, each point is the only return of its pulse.
        c.returns = None;
        assert_eq!(read(&written(&c, false), &budget()).unwrap().returns, Some(vec![[1, 1]; 3]));
        // The overlap flag exists in formats 6 - 10 only: a cloud with one gets format 6.
        c.flags = Some(vec![0, 8, 4]);
        let back = read(&written(&c, false), &budget()).unwrap();
        assert_eq!((back.flags, back.las.map(|m| m.point_format)), (c.flags.clone(), Some(6)));
        // In formats 0 - 5 overlap is class 12 and the flag is not written (it would overwrite
        // the class); the other flags are.
        c.las = Some(LasMetadata { version: (1, 2), point_format: 1, scale: [0.001; 3], ..LasMetadata::default() });
        c.classification = Some(vec![2, 6, 12]);
        let back = read(&written(&c, true), &budget()).unwrap();
        assert_eq!(back.flags, Some(vec![0, 0, 4]));
        assert_eq!(back.classification, c.classification);
    }

    #[test]
    fn mutated_files_never_panic() {
        let mut seed = 0x1234_5678_9abc_def1u64;
        for file in [las14(false), las14(true), written(&cloud(50), true)] {
            for _ in 0..300 {
                let mut f = file.clone();
                crate::formats::mutate(&mut f, &mut seed, 3);
                let _ = read(&f, &budget());
            }
        }
    }

    #[test]
    fn intensity_is_rounded_and_clamped() {
        let mut c = cloud(4);
        c.intensity = Some(vec![-5.0, 1.5, 1e9, f32::NAN]);
        let back = read(&written(&c, false), &budget()).unwrap();
        assert_eq!(back.intensity, Some(vec![0.0, 2.0, 65535.0, 0.0]));
        c.intensity = None;
        assert_eq!(read(&written(&c, false), &budget()).unwrap().intensity, Some(vec![0.0; 4]));
    }

    #[test]
    fn over_long_strings_are_cut_to_fit() {
        let meta = LasMetadata {
            version: (1, 2),
            scale: [0.01; 3],
            system_identifier: "é".repeat(20),
            generating_software: "x".repeat(40),
            vlrs: vec![LasVlr { user_id: "u".repeat(20), record_id: 3, description: "d".repeat(40), data: vec![] }],
            ..LasMetadata::default()
        };
        let back = read(&written(&PointCloud { las: Some(meta), ..cloud(1) }, false), &budget()).unwrap();
        let meta = back.las.unwrap();
        assert_eq!(meta.system_identifier, "é".repeat(16));
        assert_eq!(meta.generating_software, "x".repeat(32));
        assert_eq!((meta.vlrs[0].user_id.len(), meta.vlrs[0].description.len()), (16, 32));
    }

    #[test]
    fn bad_metadata_is_an_error() {
        for (version, point_format) in [((2, 0), 0), ((1, 2), 11), ((1, 2), 6)] {
            let meta = LasMetadata { version, point_format, scale: [0.01; 3], ..LasMetadata::default() };
            let r = write(&PointCloud { las: Some(meta), ..cloud(1) }, false, Cursor::new(Vec::new()));
            assert!(r.is_err(), "{version:?} PF {point_format}");
        }
        let zero_scale = LasMetadata { version: (1, 2), ..LasMetadata::default() };
        let r = write(&PointCloud { las: Some(zero_scale), ..cloud(1) }, false, Cursor::new(Vec::new()));
        assert!(r.unwrap_err().to_string().contains("does not fit"));
        // A file whose header has a zero or non-finite scale, or a non-finite offset, is refused
        // when read, naming the fields (bytes 131.. hold the x, y, z scales, then the offsets).
        let good = written(&cloud(3), false);
        for (byte, v) in [(131 + 8, 0.0), (131 + 16, f64::NAN), (155, f64::INFINITY)] {
            let mut bad = good.clone();
            bad[byte..byte + 8].copy_from_slice(&f64::to_le_bytes(v));
            let e = at(read(&bad, &budget()).unwrap_err());
            assert!(e.contains("_scale_factor / ") && e.contains("not finite, or a zero scale"), "{e}");
        }
    }

    /// Output that fails once `left` bytes are written.
    struct Failing {
        inner: Cursor<Vec<u8>>,
        left: usize,
    }

    impl Write for Failing {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            if buf.len() > self.left {
                return Err(io::Error::other("disk full"));
            }
            self.left -= buf.len();
            self.inner.write(buf)
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl Seek for Failing {
        fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
            self.inner.seek(pos)
        }
    }

    #[test]
    fn io_errors_are_returned_not_panicked() {
        for laz in [false, true] {
            let full = written(&cloud(2000), laz).len();
            for left in [0, 100, 300, full / 3, full - 1] {
                let out = Failing { inner: Cursor::new(Vec::new()), left };
                let e = write(&cloud(2000), laz, out).unwrap_err();
                assert!(matches!(&e, FormatError::Io(io) if io.to_string() == "disk full"), "laz {laz}, {left}: {e:?}");
            }
        }
    }
}
