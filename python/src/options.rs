//! `pct-enc`'s flags as keyword arguments, and how they become [`EncodeOptions`]: the same
//! defaults and the same rules as `src/bin/pct-enc.rs`, so that the same options make the same
//! bytes (tested against the binary in python/tests).

use crate::common;
use crate::error::Failure;
use pct::codec::EncodeOptions;
use pct::PointCloud;
use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// The keyword arguments of `encode` / `encode_file`, named as `pct-enc`'s flags are (dashes
/// become underscores).
#[derive(Debug, Clone)]
pub struct EncodeFlags {
    pub precision: f64,
    pub direct: bool,
    pub voxel_size: Option<[f64; 3]>,
    pub merge_duplicates: bool,
    pub no_refine: bool,
    pub max_version: Option<String>,
    pub no_intensity: bool,
    pub no_classification: bool,
    pub no_returns: bool,
    pub no_flags: bool,
    pub no_colour: bool,
    pub no_scan: bool,
    pub strict: bool,
    pub threads: usize,
    pub code_len: Option<usize>,
    pub model: Option<PathBuf>,
    /// `encode_file` only: `--format` and `--force`.
    pub format: Option<String>,
    pub force: bool,
    /// `encode` only: the header's informative source format (spec §3), as a format name.
    pub source_format: Option<String>,
}

impl Default for EncodeFlags {
    fn default() -> Self {
        EncodeFlags {
            precision: 0.01,
            direct: false,
            voxel_size: None,
            merge_duplicates: false,
            no_refine: false,
            max_version: None,
            no_intensity: false,
            no_classification: false,
            no_returns: false,
            no_flags: false,
            no_colour: false,
            no_scan: false,
            strict: false,
            threads: 0,
            code_len: None,
            model: None,
            format: None,
            force: false,
            source_format: None,
        }
    }
}

/// Which keyword arguments only one of the two functions takes.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Caller {
    Encode,
    EncodeFile,
}

impl EncodeFlags {
    /// Reads the keyword arguments; an unknown one is a `TypeError`, as Python gives.
    pub fn from_kwargs(precision: f64, kwargs: Option<&Bound<'_, PyDict>>, caller: Caller) -> PyResult<EncodeFlags> {
        let mut f = EncodeFlags { precision, ..EncodeFlags::default() };
        let function = match caller {
            Caller::Encode => "encode",
            Caller::EncodeFile => "encode_file",
        };
        for (key, value) in kwargs.into_iter().flatten() {
            let key: String = key.extract()?;
            let value = Keyword { key: &key, value: &value };
            match key.as_str() {
                "direct" => f.direct = value.get()?,
                "voxel_size" => f.voxel_size = voxel_size(value.value)?,
                "merge_duplicates" => f.merge_duplicates = value.get()?,
                "no_refine" => f.no_refine = value.get()?,
                "max_version" => f.max_version = value.get()?,
                "no_intensity" => f.no_intensity = value.get()?,
                "no_classification" => f.no_classification = value.get()?,
                "no_returns" => f.no_returns = value.get()?,
                "no_flags" => f.no_flags = value.get()?,
                "no_colour" => f.no_colour = value.get()?,
                "no_scan" => f.no_scan = value.get()?,
                "strict" => f.strict = value.get()?,
                "threads" => f.threads = value.get()?,
                "code_len" => f.code_len = value.get()?,
                "model" => f.model = value.get()?,
                "format" if caller == Caller::EncodeFile => f.format = value.get()?,
                "force" if caller == Caller::EncodeFile => f.force = value.get()?,
                "source_format" if caller == Caller::Encode => f.source_format = value.get()?,
                _ => {
                    return Err(PyTypeError::new_err(format!(
                        "{function}() got an unexpected keyword argument '{key}'"
                    )))
                }
            }
        }
        // clap's `conflicts_with` of pct-enc.
        let conflicts = [
            (f.direct && f.code_len.is_some(), "--direct", "--code-len"),
            (f.direct && f.model.is_some(), "--direct", "--model"),
            (f.model.is_some() && f.code_len.is_some(), "--model", "--code-len"),
        ];
        if let Some((_, a, b)) = conflicts.iter().find(|c| c.0) {
            return Err(Failure::Value(format!("{a} cannot be used with {b}")).into());
        }
        Ok(f)
    }
}

/// A keyword argument, whose conversion errors name it.
struct Keyword<'a, 'py> {
    key: &'a str,
    value: &'a Bound<'py, PyAny>,
}

impl<'py> Keyword<'_, 'py> {
    fn get<T: for<'b> FromPyObject<'b, 'py>>(&self) -> PyResult<T> {
        self.value.extract::<T>().map_err(|e| {
            let e: PyErr = e.into();
            let py = self.value.py();
            let message = format!("{}: {}", self.key, e.value(py));
            // A number out of range (a negative thread count) is a bad value, not an arithmetic error.
            if e.is_instance_of::<PyOverflowError>(py) {
                return PyValueError::new_err(message);
            }
            PyErr::from_type(e.get_type(py), message)
        })
    }
}

/// `voxel_size`: one number, three, or pct-enc's `x,y,z` string.
fn voxel_size(value: &Bound<'_, PyAny>) -> PyResult<Option<[f64; 3]>> {
    if value.is_none() {
        return Ok(None);
    }
    if let Ok(s) = value.extract::<String>() {
        return common::parse_triple(&s).map(Some).map_err(|e| Failure::Value(format!("--voxel-size {e}")).into());
    }
    if let Ok(v) = value.extract::<f64>() {
        return Ok(Some([v; 3]));
    }
    value.extract::<[f64; 3]>().map(Some).map_err(|_| {
        Failure::Value(format!("--voxel-size: expected one number or three (x, y, z), not {value}")).into()
    })
}

/// The options every input of a run shares, checked before any input is read (pct-enc's
/// `Settings`, with its messages).
pub struct Settings {
    pub max_minor: u16,
    pub opts: EncodeOptions,
}

impl Settings {
    pub fn new(f: &EncodeFlags) -> Result<Settings, Failure> {
        if !(f.precision.is_finite() && f.precision > 0.0) {
            return Err(Failure::Value(
                "--precision: the precision must be a positive number of metres (as 0.01 for 1 cm)".into(),
            ));
        }
        let newest = pct::container::raw::VERSION_MINOR;
        let max_minor = match f.max_version.as_deref() {
            None => newest,
            Some(v) => v
                .strip_prefix("1.")
                .and_then(|m| m.parse::<u16>().ok())
                .filter(|m| (1..=newest).contains(m))
                .ok_or_else(|| Failure::Value(format!("--max-version {v}: expected 1.1 to 1.{newest}")))?,
        };
        // pct-enc offers voxels to the learned transform by default only without refinement, at
        // coarse steps, when duplicates are kept (see its comment for why).
        let code_len = f.code_len.or_else(|| {
            (!f.direct
                && !f.merge_duplicates
                && (f.no_refine || max_minor < 2)
                && f.precision >= pct::codec::LEARNED_DEFAULT_MIN_STEP)
                .then_some(pct::codec::LEARNED_DEFAULT_CODE_LEN)
        });
        let learned = match (&f.model, code_len) {
            (Some(path), _) => Some(common::load_model(path).map_err(|e| Failure::io_or_value(path, e))?),
            (None, Some(l)) => Some(common::embedded_model(l).map_err(Failure::Value)?),
            (None, None) => None,
        };
        let opts = EncodeOptions {
            step: f.precision,
            voxel_size: f.voxel_size,
            intensity: !f.no_intensity,
            threads: f.threads,
            learned,
            merge_duplicates: f.merge_duplicates,
            // Spec §3: rfin came with 1.2, dens with 1.3, intensities by cell with 1.4, classes,
            // returns and flags with 1.5, colour with 1.6, partition 1 (scan order) with 1.7.
            refine: (!f.no_refine && max_minor >= 2).then_some(pct::codec::DEFAULT_REFINE_FILTER),
            density: max_minor >= 3,
            intensity_by_cell: max_minor >= 4,
            classification: !f.no_classification && max_minor >= 5,
            returns: !f.no_returns && max_minor >= 5,
            flags: !f.no_flags && max_minor >= 5,
            colour: !f.no_colour && max_minor >= 6,
            scan: !f.no_scan && max_minor >= 7,
            ..EncodeOptions::default()
        };
        // The voxel in steps, checked as the encoder will, naming the option the user set.
        let max = pct::container::MAX_VOXEL_CELLS;
        for size in opts.voxel_metres() {
            let cells = (size / f.precision).round();
            if !(1.0..=f64::from(max)).contains(&cells) {
                return Err(Failure::Value(match f.voxel_size {
                    Some(_) => format!(
                        "--voxel-size {size} m is {cells} steps of --precision {} m; it must be 1 to {max} steps",
                        f.precision
                    ),
                    None => format!(
                        "--precision {} m is coarser than the voxel ({size} m), which must be 1 to {max} steps; \
                         give a precision of at most {size} m, or a --voxel-size",
                        f.precision
                    ),
                }));
            }
        }
        Ok(Settings { max_minor, opts })
    }

    /// Drops (or, with `strict`, rejects) non-finite points as pct-enc does, and says what the
    /// file will not keep: the notes and warnings pct-enc prints, returned to be raised as
    /// warnings.
    pub fn prepare(&self, f: &EncodeFlags, cloud: &mut PointCloud, name: &str) -> Result<Vec<String>, Failure> {
        let empty = |what: String| Failure::Value(format!("{name}: empty input: {what}"));
        if cloud.is_empty() {
            return Err(empty("0 points".into()));
        }
        let mut notes = Vec::new();
        let bad = cloud.count_non_finite();
        if bad > 0 {
            if f.strict {
                return Err(Failure::Value(format!("{name}: {bad} points have non-finite coordinates (--strict)")));
            }
            cloud.drop_non_finite();
            notes.push(format!("{name}: dropped {bad} points with non-finite coordinates"));
            if cloud.is_empty() {
                return Err(empty("0 points with finite coordinates".into()));
            }
        }
        notes.extend(self.attributes_note(f, cloud).map(|n| format!("{name}: {n}")));
        Ok(notes)
    }

    /// pct-enc's `attributes_note`: which of the cloud's attributes the file keeps, and why not.
    fn attributes_note(&self, f: &EncodeFlags, cloud: &PointCloud) -> Option<String> {
        let opts = &self.opts;
        let older = format!("--max-version 1.{}", self.max_minor);
        let reason = |flag: bool, name: &str| if flag { format!("--no-{name}") } else { older.clone() };
        let (classes, flags) = (reason(f.no_classification, "classification"), reason(f.no_flags, "flags"));
        let flagged = "classification flags";
        // (name in the LAS note, in the other, the input has it, the file keeps it, why not)
        let kinds = [
            ("intensity", "intensities", cloud.intensity.is_some(), opts.intensity, "--no-intensity".to_string()),
            ("classification", "classes", cloud.classification.is_some(), opts.classification, classes),
            ("returns", "returns", cloud.returns.is_some(), opts.returns, reason(f.no_returns, "returns")),
            (flagged, flagged, cloud.flags.is_some(), opts.flags, flags),
            ("colour", "colours", cloud.colour.is_some(), opts.colour, reason(f.no_colour, "colour")),
        ];
        let (mut kept, mut lost, mut plural, mut why) = (String::new(), String::new(), Vec::new(), Vec::new());
        for (what, what_plural, has, keeps, reason) in kinds {
            if has && keeps {
                kept.push_str(&format!("{what}, "));
            } else if has {
                lost.push_str(&format!("{what}, "));
                plural.push(what_plural);
                if !why.contains(&reason) {
                    why.push(reason);
                }
            }
        }
        if cloud.las.is_some() {
            return Some(format!(
                "positions, {kept}the LAS header and its VLRs are kept; the points' other LAS attributes ({lost}GPS \
                 time, scan angle, user data, point source, extra bytes) are not"
            ));
        }
        let (last, rest) = plural.split_last()?;
        let lost = if rest.is_empty() { last.to_string() } else { format!("{} and {last}", rest.join(", ")) };
        Some(format!("the points' {lost} are not kept ({})", why.join(", ")))
    }

    /// pct-enc's `EncodeOptions` for an input of header format code `source_format`.
    pub fn options(&self, source_format: u8) -> EncodeOptions {
        EncodeOptions { source_format, ..self.opts.clone() }
    }
}

/// pct-enc's `intensity_notes`: how the file's intensities differ from the input's (spec §10).
pub fn intensity_notes(intensity: &[f32], h: &pct::container::Header) -> Vec<String> {
    let mut notes = Vec::new();
    let (lo, step) = (h.intensity_min, h.intensity_step);
    // Spec §10: q = round((v - min) / step) clamped to 16 bits, decoded as f32(min + q * step);
    // a non-finite value is coded as q = 0.
    let decoded = |v: f32| {
        let q = if v.is_finite() { ((f64::from(v) - lo) / step).round().clamp(0.0, 65535.0) } else { 0.0 };
        (lo + q * step) as f32
    };
    let non_finite = intensity.iter().filter(|v| !v.is_finite()).count();
    if non_finite > 0 {
        notes.push(format!("{non_finite} intensities are NaN or infinite: they are coded as {}", decoded(f32::NAN)));
    }
    let finite = || intensity.iter().copied().filter(|v| v.is_finite());
    let max_error = finite().map(|v| (f64::from(v) - f64::from(decoded(v))).abs()).fold(0.0, f64::max);
    if max_error > 0.0 {
        let distinct = |values: &mut Vec<u32>| {
            values.sort_unstable();
            values.dedup();
            values.len()
        };
        let before = distinct(&mut finite().map(f32::to_bits).collect());
        let after = distinct(&mut finite().map(|v| decoded(v).to_bits()).collect());
        let hi = finite().fold(f32::NEG_INFINITY, f32::max);
        notes.push(format!(
            "intensities are not kept exactly: their range {lo}..{hi} is coded in 65535 steps of {step:.3e}, so \
             {before} distinct values become {after}, each within {max_error:.2e} (an outlier widens the range)"
        ));
    }
    notes
}
