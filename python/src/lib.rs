//! `pct._pct`: the Rust side of the `pct` Python package (python/pct wraps and documents it).
//!
//! Each function does what a `pct-*` binary does, through the same library calls: the same options
//! give the same bytes, and errors carry the same messages (`ValueError` for bad input or options,
//! `OSError` for I/O). The GIL is released while files are read, coded and written.

mod arrays;
// The tools' shared code (reading inputs, naming outputs, their messages), compiled in here so
// that the package reads and names files as pct-enc and pct-dec do, in the same words.
#[path = "../../src/bin/common/mod.rs"]
mod common;
mod error;
mod options;

use arrays::Columns;
use error::Failure;
use options::{Caller, EncodeFlags, Settings};
use pct::codec::region::Region;
use pct::codec::{decode as decode_pct, DecodeOptions, Decoded};
use pct::formats::{self, Format, PlyEncoding, WriteOptions};
use pct::output::AtomicFile;
use pct::{container, Budget, Limits};
use pyo3::buffer::PyBuffer;
use pyo3::exceptions::PyUserWarning;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use std::ffi::CString;
use std::io::Write as _;
use std::path::{Path, PathBuf};

pyo3::create_exception!(
    _pct,
    PctWarning,
    PyUserWarning,
    "What a file will not keep (attributes a format or version has no room for, non-finite points \
     dropped): the notes pct-enc and pct-dec print."
);

/// Raises each note as a `PctWarning` at the caller's line.
fn warn(py: Python<'_>, notes: &[String]) -> PyResult<()> {
    for n in notes {
        let msg = CString::new(n.replace('\0', " ")).map_err(|e| Failure::Value(e.to_string()))?;
        PyErr::warn(py, &py.get_type::<PctWarning>(), &msg, 1)?;
    }
    Ok(())
}

/// The header's `source_format` code for a format name, as `encode(source_format=...)` takes it.
fn source_format_code(name: Option<&str>) -> Result<u8, Failure> {
    match name {
        None => Ok(0),
        Some(n) => Format::parse(n)
            .map(Format::source_code)
            .ok_or_else(|| Failure::Value(format!("unknown source_format {n:?} (kitti, ply, pcd, las, laz)"))),
    }
}

/// The bytes of a `.pct` file given as `bytes` (borrowed) or another buffer (borrowed when
/// read-only, else copied, as another thread could change it while it is decoded).
enum Data<'py> {
    Bytes(Bound<'py, PyBytes>),
    ReadOnly(PyBuffer<u8>),
    Copied(Vec<u8>),
}

impl<'py> Data<'py> {
    fn new(obj: &Bound<'py, PyAny>) -> PyResult<Data<'py>> {
        if let Ok(b) = obj.cast::<PyBytes>() {
            return Ok(Data::Bytes(b.clone()));
        }
        let buf = PyBuffer::<u8>::get(obj).map_err(|_| {
            Failure::Value(format!(
                "expected the bytes of a .pct file (bytes, bytearray, memoryview, ...), not a {}",
                obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()
            ))
        })?;
        if buf.readonly() && buf.is_c_contiguous() {
            Ok(Data::ReadOnly(buf))
        } else {
            Ok(Data::Copied(buf.to_vec(obj.py())?))
        }
    }

    fn bytes(&self) -> &[u8] {
        match self {
            Data::Bytes(b) => b.as_bytes(),
            // SAFETY: the buffer is read-only and C-contiguous, and held (so kept alive and
            // unchanged by its exporter) for as long as `self` is.
            Data::ReadOnly(b) => b.as_slice_ptr().map(|p| unsafe { p.as_ref() }).unwrap_or(&[]),
            Data::Copied(v) => v,
        }
    }
}

/// A `region=` argument: pct-dec's `XMIN,YMIN,XMAX,YMAX` or six bounds with z, as a string or a
/// sequence of numbers.
fn region(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Region>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else { return Ok(None) };
    let r = if let Ok(s) = obj.extract::<String>() {
        Region::parse(&s)
    } else {
        let v: Vec<f64> = obj.extract().map_err(|_| {
            Failure::Value(format!("region: expected (xmin, ymin, xmax, ymax) or six bounds with z, not {obj}"))
        })?;
        match v[..] {
            [x0, y0, x1, y1] => Region::new([x0, y0, f64::NEG_INFINITY], [x1, y1, f64::INFINITY]),
            [x0, y0, z0, x1, y1, z1] => Region::new([x0, y0, z0], [x1, y1, z1]),
            _ => return Err(Failure::Value(format!("region: expected 4 or 6 bounds, not {}", v.len())).into()),
        }
    };
    r.map(Some).map_err(|e| Failure::Value(format!("region: {e}")).into())
}

fn model(path: Option<PathBuf>) -> Result<Option<std::sync::Arc<pct::learned::Model>>, Failure> {
    path.map(|p| common::load_model(&p).map_err(|e| Failure::io_or_value(&p, e))).transpose()
}

fn no_stdout(path: &Path) -> Result<(), Failure> {
    if path.as_os_str() == "-" {
        return Err(Failure::Value(
            "- (stdout) is for the command-line tools; encode() and decode() give bytes and arrays".into(),
        ));
    }
    Ok(())
}

/// The output paths of `inputs` for `output` (a file, or a directory for NAME.EXT), as the
/// binaries derive them; a directory that does not exist yet is created, as they create it.
fn paths_of(inputs: &[PathBuf], output: &Path, extension: &'static str) -> Result<Vec<PathBuf>, Failure> {
    no_stdout(output)?;
    inputs.iter().try_for_each(|i| no_stdout(i))?;
    let outputs = common::output_paths(inputs, Some(output), |_| extension).map_err(Failure::Value)?;
    if outputs.named {
        let dir = outputs.paths.first().and_then(|p| p.parent()).filter(|d| !d.is_dir());
        if let Some(dir) = dir {
            std::fs::create_dir_all(dir).map_err(|e| Failure::io(Path::new(&format!("-o {}/", dir.display())), e))?;
        }
    }
    Ok(outputs.paths)
}

/// The one output path of input `src` for `dst`.
fn output_path(src: &Path, dst: &Path, extension: &'static str) -> Result<PathBuf, Failure> {
    let paths = paths_of(&[src.to_path_buf()], dst, extension)?;
    paths.into_iter().next().ok_or_else(|| Failure::Value("no output path".into()))
}

fn read_input(path: &Path) -> Result<common::Input, Failure> {
    common::read_input(path).map_err(|e| Failure::io_or_value(path, e))
}

/// Encodes a point cloud given as numpy arrays, as `pct-enc` encodes a file holding it.
///
/// xyz is an (N, 3) float64 or float32 array (borrowed, not copied, until the one copy into the
/// codec's cloud, made without the GIL). intensity is N numbers (kept as float32);
/// classification and flags are N uint8, returns (N, 2) uint8 [return number, number of returns],
/// colour (N, 3) uint16 on LAS's 16-bit scale; las is a LAS header dict as decode() and
/// from_laspy() give it. The keyword options are pct-enc's flags with underscores (precision,
/// merge_duplicates, code_len, threads, voxel_size, no_refine, max_version, direct, model,
/// no_intensity, no_classification, no_returns, no_flags, no_colour, no_scan, keep_order, strict), plus
/// source_format, the format name the header records (pct-enc records the input's). Points with a
/// non-finite coordinate are dropped with a PctWarning (strict=True raises ValueError instead).
/// Returns the .pct file's bytes.
#[pyfunction]
#[pyo3(signature = (xyz, intensity=None, precision=0.01, *, classification=None, returns=None, flags=None, colour=None, las=None, **options))]
#[allow(clippy::too_many_arguments)]
fn encode<'py>(
    py: Python<'py>,
    xyz: &Bound<'py, PyAny>,
    intensity: Option<&Bound<'py, PyAny>>,
    precision: f64,
    classification: Option<&Bound<'py, PyAny>>,
    returns: Option<&Bound<'py, PyAny>>,
    flags: Option<&Bound<'py, PyAny>>,
    colour: Option<&Bound<'py, PyAny>>,
    las: Option<&Bound<'py, PyDict>>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyBytes>> {
    let f = EncodeFlags::from_kwargs(Some(precision), options, Caller::Encode)?;
    let source_format = source_format_code(f.source_format.as_deref())?;
    let columns = Columns::new(xyz, intensity, classification, returns, flags, colour)?;
    let las = las.map(arrays::las_from_dict).transpose()?;
    let views = columns.views();
    let (pct, notes) = py.detach(|| -> Result<_, Failure> {
        let settings = Settings::from_flags(&f)?;
        let mut cloud = views.cloud(las);
        let notes = settings.prepare(&f, &mut cloud, "xyz")?;
        let pct = pct::codec::encode(&cloud, &settings.options(source_format))
            .map_err(|e| Failure::Value(common::encode::encode_error(&e)))?;
        Ok((pct, notes))
    })?;
    warn(py, &notes)?;
    Ok(PyBytes::new(py, &pct))
}

/// Decodes the bytes of a .pct file (bytes or any buffer; bytes and read-only buffers are
/// borrowed, not copied).
///
/// Returns a dict: "xyz", an (N, 3) float64 array, and each attribute the file has: "intensity"
/// (float32), "classification" (uint8), "returns" ((N, 2) uint8: return number, number of returns),
/// "flags" (uint8: bit 0 synthetic, 1 key point, 2 withheld, 3 overlap), "colour" ((N, 3) uint16),
/// and "las" (the LAS header fields and VLRs) when the file keeps them. The arrays own the
/// decoder's memory (no copy). region is pct-dec's --region, (xmin, ymin, xmax, ymax) or (xmin,
/// ymin, zmin, xmax, ymax, zmax), or its string: only the chunks that may hold such points are
/// decoded. no_refine, model and threads are pct-dec's flags.
#[pyfunction]
#[pyo3(signature = (data, region=None, *, no_refine=false, model=None, threads=0))]
fn decode<'py>(
    py: Python<'py>,
    data: &Bound<'py, PyAny>,
    region: Option<&Bound<'py, PyAny>>,
    no_refine: bool,
    model: Option<PathBuf>,
    threads: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let data = Data::new(data)?;
    let region = self::region(region)?;
    let bytes = data.bytes();
    let decoded = py.detach(|| -> Result<Decoded, Failure> {
        let model = self::model(model)?;
        let opts = DecodeOptions { threads, model, skip_refinement: no_refine, region, ..Default::default() };
        decode_pct(bytes, &opts).map_err(|e| Failure::Value(e.to_string()))
    })?;
    arrays::cloud_to_dict(py, decoded.cloud)
}

/// Compresses the point-cloud file src (KITTI .bin, PLY, PCD, LAS, LAZ) to the .pct file dst, as
/// `pct-enc SRC -o DST` does: the same bytes for the same options, written atomically (a complete
/// file or none). dst may be a directory (an existing one, or a path ending in /) for
/// dst/NAME.pct. The options are encode()'s, plus format (the input's, default: from its magic
/// bytes, then its extension) and force (overwrite dst). What pct-enc notes on stderr is raised
/// as a PctWarning. Returns {"input", "output", "format", "points" (read), "coded_points" (in the
/// file: fewer with merge_duplicates), "bytes_in", "bytes"}.
#[pyfunction]
#[pyo3(signature = (src, dst, precision=None, **options))]
fn encode_file<'py>(
    py: Python<'py>,
    src: PathBuf,
    dst: PathBuf,
    precision: Option<f64>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let f = EncodeFlags::from_kwargs(precision, options, Caller::EncodeFile)?;
    let done = py.detach(|| encode_one(&f, &src, &dst))?;
    warn(py, &done.notes)?;
    let d = PyDict::new(py);
    d.set_item("input", src)?;
    d.set_item("output", done.output)?;
    d.set_item("format", done.format.name())?;
    d.set_item("points", done.points)?;
    d.set_item("coded_points", done.coded_points)?;
    d.set_item("bytes_in", done.bytes_in)?;
    d.set_item("bytes", done.bytes)?;
    Ok(d)
}

/// What `encode_file` did.
struct Encoded {
    output: PathBuf,
    format: Format,
    points: usize,
    coded_points: u64,
    bytes_in: usize,
    bytes: usize,
    notes: Vec<String>,
}

/// pct-enc's `encode_one`, in the same order: the output is opened first (so an existing one is
/// refused before the input is read), then the input read, encoded, written and committed.
fn encode_one(f: &EncodeFlags, src: &Path, dst: &Path) -> Result<Encoded, Failure> {
    let settings = Settings::from_flags(f)?;
    let forced = f.format.as_deref().map(|n| common::parse_format(n, FORMATS)).transpose().map_err(Failure::Value)?;
    let output = output_path(src, dst, "pct")?;
    let mut file = AtomicFile::create(&output, Some(src), f.force).map_err(Failure::output)?;
    let bytes = read_input(src)?;
    let format = common::input_format(src, &bytes, forced).map_err(Failure::Value)?;
    let name = common::input_name(src);
    let mut cloud =
        formats::read(&bytes, format, &Budget::new(Limits::default())).map_err(|e| Failure::format(&name, e))?;
    let mut notes = settings.prepare(f, &mut cloud, &name)?;
    let (opts, scale_note) = settings.options_for(&cloud, format.source_code());
    notes.extend(scale_note.map(|n| format!("{name}: {n}")));
    let pct = pct::codec::encode(&cloud, &opts)
        .map_err(|e| Failure::Value(format!("{name}: {}", common::encode::encode_error(&e))))?;
    let header = container::parse(&pct, &Budget::new(Limits::default()))
        .map_err(|e| Failure::Value(format!("{name}: {e}")))?
        .header;
    if let (true, Some(intensity)) = (opts.intensity, &cloud.intensity) {
        notes.extend(common::encode::intensity_notes(intensity, &header).into_iter().map(|n| format!("{name}: {n}")));
    }
    file.file().write_all(&pct).map_err(|e| Failure::io(&output, e))?;
    file.commit().map_err(Failure::output)?;
    Ok(Encoded {
        output,
        format,
        points: cloud.len(),
        coded_points: header.point_count,
        bytes_in: bytes.len(),
        bytes: pct.len(),
        notes,
    })
}

/// The input formats pct-enc names in its messages.
const FORMATS: &str = "kitti, ply, pcd, las, laz";

/// Decompresses the .pct file src to dst (.ply, .bin, .pcd, .las, .laz), as `pct-dec SRC -o DST`
/// does, written atomically. format overrides dst's extension; when dst is a directory the output
/// is dst/NAME.EXT in the format the file was made from. ascii writes ASCII PLY; force overwrites;
/// force_float32 writes float32 formats (KITTI, PCD) without the warning that they move the
/// points; region, no_refine, model and threads are decode()'s. Intensities are rescaled for the
/// output format as pct-dec rescales them. What pct-dec notes or warns on stderr is raised as a
/// PctWarning. Returns {"input", "output", "format", "points"}.
#[pyfunction]
#[pyo3(signature = (src, dst, *, format=None, ascii=false, force=false, force_float32=false, region=None, no_refine=false, model=None, threads=0))]
#[allow(clippy::too_many_arguments)]
fn decode_file<'py>(
    py: Python<'py>,
    src: PathBuf,
    dst: PathBuf,
    format: Option<String>,
    ascii: bool,
    force: bool,
    force_float32: bool,
    region: Option<&Bound<'py, PyAny>>,
    no_refine: bool,
    model: Option<PathBuf>,
    threads: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let region = self::region(region)?;
    let forced = format.as_deref().map(|f| common::parse_format(f, "ply, kitti, pcd, las, laz")).transpose();
    let forced = forced.map_err(Failure::Value)?;
    let (output, format, points, notes) = py.detach(|| -> Result<_, Failure> {
        let named = forced.unwrap_or_else(|| common::decode::source_format(&src));
        let output = output_path(&src, &dst, named.extension())?;
        let format = match forced {
            Some(f) => f,
            None if output != dst => named,
            None => Format::from_extension(&output).ok_or_else(|| {
                Failure::Value(format!(
                    "-o {}: cannot tell the output format from the extension; pass --format",
                    output.display()
                ))
            })?,
        };
        let model_path = model.clone();
        let model = self::model(model)?;
        let file = AtomicFile::create(&output, Some(&src), force).map_err(Failure::output)?;
        let bytes = read_input(&src)?;
        let name = common::input_name(&src);
        let opts = DecodeOptions { threads, model, skip_refinement: no_refine, region, ..Default::default() };
        let mut decoded = decode_pct(&bytes, &opts)
            .map_err(|e| Failure::Value(format!("{name}: {}", common::decode_error(&e, model_path.as_deref()))))?;
        let mut notes = Vec::new();
        if region.is_some() {
            notes.push(format!("{name}: {}", common::decode::region_note(&decoded)));
        }
        let losses = common::decode::losses(&mut decoded, format, force_float32);
        notes.extend(losses.into_iter().map(|(_, n)| format!("{name}: {n}")));
        let opts = WriteOptions { ply: if ascii { PlyEncoding::Ascii } else { PlyEncoding::BinaryLittleEndian } };
        let out_name = common::output_name(&output);
        let handle = file.handle().map_err(Failure::output)?;
        formats::write(&decoded.cloud, format, opts, handle).map_err(|e| Failure::format(&out_name, e))?;
        file.commit().map_err(Failure::output)?;
        Ok((output, format, decoded.cloud.len(), notes))
    })?;
    warn(py, &notes)?;
    let d = PyDict::new(py);
    d.set_item("input", src)?;
    d.set_item("output", output)?;
    d.set_item("format", format.name())?;
    d.set_item("points", points)?;
    Ok(d)
}

/// What a .pct file holds, from its header and sections (as pct-info prints it, without decoding
/// the chunks): path_or_bytes is a file's path or its bytes. Returns a dict: "version" ("1.N"),
/// "size" (bytes), "points", "bits_per_point", "voxels", "chunks", "partition" ("grid" or "scan"),
/// "source_format", "precision" (m), "voxel_size" (m), "voxel_cells", "origin", "bbox_min",
/// "bbox_max", "intensity", "classification", "returns", "flags", "colour" (bools), "colour_bits",
/// "model_hash" (hex, or None), "refine_filter" (or None), "density" (bool), "las" (the LAS
/// header dict, or None) and "sections" (a list of (tag, count, bytes)).
#[pyfunction]
fn info<'py>(py: Python<'py>, path_or_bytes: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    let (input, name);
    let data;
    if let Ok(path) = path_or_bytes.extract::<PathBuf>() {
        no_stdout(&path)?;
        name = common::input_name(&path);
        input = Some(py.detach(|| read_input(&path))?);
        data = None;
    } else {
        name = "data".to_string();
        input = None;
        data = Some(Data::new(path_or_bytes)?);
    }
    let bytes: &[u8] = match (&input, &data) {
        (Some(i), _) => i,
        (None, Some(d)) => d.bytes(),
        (None, None) => &[],
    };
    // Parsing checks every section's CRC: without the GIL, as for coding.
    let file = py
        .detach(|| container::parse(bytes, &Budget::new(Limits::default())))
        .map_err(|e| Failure::Value(format!("{name}: {e}")))?;
    let h = &file.header;
    let d = PyDict::new(py);
    d.set_item("version", format!("{}.{}", container::raw::VERSION_MAJOR, h.version_minor))?;
    d.set_item("size", bytes.len())?;
    d.set_item("points", h.point_count)?;
    d.set_item("bits_per_point", bytes.len() as f64 * 8.0 / h.point_count.max(1) as f64)?;
    d.set_item("voxels", h.voxel_count)?;
    d.set_item("chunks", h.chunk_count)?;
    d.set_item("partition", if h.partition == container::PARTITION_SCAN { "scan" } else { "grid" })?;
    d.set_item("source_format", Format::from_source_code(h.source_format).map_or("unknown", Format::name))?;
    d.set_item("precision", h.step)?;
    d.set_item("voxel_size", h.voxel_cells.map(|c| c as f64 * h.step))?;
    d.set_item("voxel_cells", h.voxel_cells)?;
    d.set_item("origin", h.origin)?;
    d.set_item("bbox_min", h.bbox_min)?;
    d.set_item("bbox_max", h.bbox_max)?;
    d.set_item("intensity", h.has_intensity())?;
    d.set_item("classification", h.has_classification())?;
    d.set_item("returns", h.has_returns())?;
    d.set_item("flags", h.has_flags())?;
    d.set_item("colour", h.has_colour())?;
    d.set_item("colour_bits", h.colour_bits)?;
    let hashed = h.model_hash.iter().any(|&b| b != 0);
    d.set_item("model_hash", hashed.then(|| pct::learned::hash_hex(&h.model_hash)))?;
    d.set_item("refine_filter", file.refine)?;
    d.set_item("density", file.density.is_some())?;
    d.set_item("las", file.las.as_ref().map(|m| arrays::las_to_dict(py, m)).transpose()?)?;
    let mut by_tag: Vec<(String, u64, u64)> = Vec::new();
    for (tag, len) in &file.sections {
        let tag = String::from_utf8_lossy(tag).into_owned();
        match by_tag.iter_mut().find(|t| t.0 == tag) {
            Some(t) => {
                t.1 += 1;
                t.2 += len;
            }
            None => by_tag.push((tag, 1, *len)),
        }
    }
    d.set_item("sections", PyList::new(py, by_tag)?)?;
    Ok(d)
}

/// Checks encode_file's options as pct-enc checks its flags before it reads the first input
/// (model and code length included), raising what encode_file would: pct.archive calls it once,
/// so that bad options fail the run rather than every file.
#[pyfunction]
#[pyo3(signature = (precision=None, **options))]
fn check_encode_file_options(precision: Option<f64>, options: Option<&Bound<'_, PyDict>>) -> PyResult<()> {
    let f = EncodeFlags::from_kwargs(precision, options, Caller::EncodeFile)?;
    Settings::from_flags(&f)?;
    Ok(())
}

/// Each input's output in directory outdir, as `pct-enc INPUTS -o OUTDIR/` names them (outdir/
/// STEM.pct; two inputs with one name are an error naming both); creates outdir. For pct.archive.
#[pyfunction]
fn output_paths(inputs: Vec<PathBuf>, outdir: PathBuf) -> PyResult<Vec<PathBuf>> {
    let mut dir = outdir.into_os_string();
    if !dir.to_string_lossy().ends_with('/') {
        dir.push("/");
    }
    Ok(paths_of(&inputs, Path::new(&dir), "pct")?)
}

/// The Rust extension of the `pct` package; use `pct`, which re-exports it.
#[pymodule]
fn _pct(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(encode, m)?)?;
    m.add_function(wrap_pyfunction!(decode, m)?)?;
    m.add_function(wrap_pyfunction!(encode_file, m)?)?;
    m.add_function(wrap_pyfunction!(decode_file, m)?)?;
    m.add_function(wrap_pyfunction!(info, m)?)?;
    m.add_function(wrap_pyfunction!(output_paths, m)?)?;
    m.add_function(wrap_pyfunction!(check_encode_file_options, m)?)?;
    m.add("PctWarning", m.py().get_type::<PctWarning>())?;
    m.add("FORMAT_VERSION", format!("{}.{}", container::raw::VERSION_MAJOR, container::raw::VERSION_MINOR))?;
    Ok(())
}
