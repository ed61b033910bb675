//! `pct-enc`'s flags as keyword arguments, and how they become [`EncodeOptions`]: the same
//! defaults and the same rules as `src/bin/pct-enc.rs`, so that the same options make the same
//! bytes (tested against the binary in python/tests).

use crate::error::Failure;
use pct::codec::EncodeOptions;
use pct::PointCloud;
use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::Arc;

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
            (f.direct && f.code_len.is_some(), "direct", "code_len"),
            (f.direct && f.model.is_some(), "direct", "model"),
            (f.model.is_some() && f.code_len.is_some(), "model", "code_len"),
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
        return pct::cli::parse_triple(&s).map(Some).map_err(|e| Failure::Value(format!("voxel_size {e}")).into());
    }
    if let Ok(v) = value.extract::<f64>() {
        return Ok(Some([v; 3]));
    }
    value
        .extract::<[f64; 3]>()
        .map(Some)
        .map_err(|_| Failure::Value(format!("voxel_size: expected one number or three (x, y, z), not {value}")).into())
}

/// The options every input of a run shares, checked before any input is read (pct-enc's
/// `Settings`).
pub struct Settings {
    pub max_minor: u16,
    pub learned: Option<Arc<pct::learned::Model>>,
}

impl Settings {
    pub fn new(f: &EncodeFlags) -> Result<Settings, Failure> {
        let newest = pct::container::raw::VERSION_MINOR;
        let max_minor = match f.max_version.as_deref() {
            None => newest,
            Some(v) => v
                .strip_prefix("1.")
                .and_then(|m| m.parse::<u16>().ok())
                .filter(|m| (1..=newest).contains(m))
                .ok_or_else(|| Failure::Value(format!("max_version {v}: expected 1.1 to 1.{newest}")))?,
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
            (Some(path), _) => Some(pct::cli::load_model(path).map_err(|e| Failure::io_or_value(path, e))?),
            (None, Some(l)) => {
                let shipped: Vec<usize> = pct::learned::embedded_models().iter().map(|m| m.code_len).collect();
                let m = pct::learned::embedded_for_code_len(l).ok_or_else(|| {
                    Failure::Value(format!(
                        "code_len {l}: no embedded model of that code length (shipped: {shipped:?})"
                    ))
                })?;
                Some(Arc::new(m.load().map_err(|e| Failure::Value(format!("embedded model {}: {e}", m.name)))?))
            }
            (None, None) => None,
        };
        Ok(Settings { max_minor, learned })
    }

    /// Drops (or, with `strict`, rejects) non-finite points as pct-enc does, and says what the
    /// file will not keep: the notes pct-enc prints, returned to be raised as warnings.
    pub fn prepare(&self, f: &EncodeFlags, cloud: &mut PointCloud, name: &str) -> Result<Vec<String>, Failure> {
        let mut notes = Vec::new();
        let bad = cloud.count_non_finite();
        if bad > 0 {
            if f.strict {
                return Err(Failure::Value(format!("{name}: {bad} points have non-finite coordinates (strict)")));
            }
            cloud.drop_non_finite();
            notes.push(format!("{name}: dropped {bad} points with non-finite coordinates"));
        }
        let max_minor = self.max_minor;
        let coloured = cloud.colour.is_some();
        if cloud.las.is_some() {
            let (mut kept, mut lost) = (String::new(), String::new());
            let kinds = [
                (self.keeps(f, Attribute::Classes), "classification, "),
                (self.keeps(f, Attribute::Returns), "returns, "),
                (self.keeps(f, Attribute::Flags), "classification flags, "),
            ];
            for (keeps, what) in kinds {
                if keeps { &mut kept } else { &mut lost }.push_str(what);
            }
            if coloured {
                if self.keeps(f, Attribute::Colour) { &mut kept } else { &mut lost }.push_str("colour, ");
            }
            notes.push(format!(
                "{name}: positions, intensity, {kept}the LAS header and its VLRs are kept; the points' other LAS \
                 attributes ({lost}GPS time, scan angle, user data, point source, extra bytes) are not"
            ));
        } else {
            let classes = max_minor < 5 && (cloud.classification.is_some() || cloud.returns.is_some());
            let dropped = match (classes, max_minor < 6 && coloured) {
                (true, true) => "classes, returns and colours",
                (true, false) => "classes and returns",
                (false, true) => "colours",
                (false, false) => "",
            };
            if !dropped.is_empty() {
                notes.push(format!("{name}: the points' {dropped} are not kept (max_version 1.{max_minor})"));
            }
        }
        Ok(notes)
    }

    fn keeps(&self, f: &EncodeFlags, a: Attribute) -> bool {
        match a {
            Attribute::Classes => !f.no_classification && self.max_minor >= 5,
            Attribute::Returns => !f.no_returns && self.max_minor >= 5,
            Attribute::Flags => !f.no_flags && self.max_minor >= 5,
            Attribute::Colour => !f.no_colour && self.max_minor >= 6,
        }
    }

    /// pct-enc's `EncodeOptions` for these flags and an input of header format code `source_format`.
    pub fn options(&self, f: &EncodeFlags, source_format: u8) -> EncodeOptions {
        let max_minor = self.max_minor;
        EncodeOptions {
            step: f.precision,
            voxel_size: f.voxel_size,
            intensity: !f.no_intensity,
            threads: f.threads,
            source_format,
            learned: self.learned.clone(),
            merge_duplicates: f.merge_duplicates,
            // Spec §3: rfin came with 1.2, dens with 1.3, intensities by cell with 1.4.
            refine: (!f.no_refine && max_minor >= 2).then_some(pct::codec::DEFAULT_REFINE_FILTER),
            density: max_minor >= 3,
            intensity_by_cell: max_minor >= 4,
            classification: self.keeps(f, Attribute::Classes),
            returns: self.keeps(f, Attribute::Returns),
            flags: self.keeps(f, Attribute::Flags),
            colour: self.keeps(f, Attribute::Colour),
            // Spec §3: partition 1 came with 1.7.
            scan: !f.no_scan && max_minor >= 7,
            ..EncodeOptions::default()
        }
    }
}

#[derive(Clone, Copy)]
enum Attribute {
    Classes,
    Returns,
    Flags,
    Colour,
}
