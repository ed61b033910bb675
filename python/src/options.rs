//! `pct-enc`'s flags as keyword arguments, made into its [`Settings`] by the same code as
//! `src/bin/pct-enc.rs` (`src/bin/common/encode.rs`), so that the same options make the same
//! bytes (tested against the binary in python/tests).

use crate::common::{self, encode};
use crate::error::Failure;
pub use encode::Settings;
use encode::{EncodeChoices, SettingsError};
use pct::PointCloud;
use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The keyword arguments of `encode` / `encode_file`, named as `pct-enc`'s flags are (dashes
/// become underscores).
#[derive(Debug, Clone, Default)]
pub struct EncodeFlags {
    /// Those that choose the encoder's options, as pct-enc's are.
    pub choices: EncodeChoices,
    pub max_version: Option<String>,
    pub strict: bool,
    /// `encode_file` only: `--format` and `--force`.
    pub format: Option<String>,
    pub force: bool,
    /// `encode` only: the header's informative source format (spec §3), as a format name.
    pub source_format: Option<String>,
}

/// `match key { "NAME" => { target.NAME = value.get()?; true } ... _ => false }`: sets the field
/// of `target` that a keyword names, and says whether one did.
macro_rules! set_field {
    ($key:expr, $value:expr, $target:expr, $($name:ident),+) => {
        match $key {
            $(stringify!($name) => {
                $target.$name = $value.get()?;
                true
            })+
            _ => false,
        }
    };
}

/// Which keyword arguments only one of the two functions takes.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Caller {
    Encode,
    EncodeFile,
}

impl EncodeFlags {
    /// Reads the keyword arguments; an unknown one is a `TypeError`, as Python gives.
    /// `precision`: `None` is pct-enc without `--precision` (1 cm, and a LAS/LAZ file at its own scale).
    pub fn from_kwargs(
        precision: Option<f64>,
        kwargs: Option<&Bound<'_, PyDict>>,
        caller: Caller,
    ) -> PyResult<EncodeFlags> {
        let choices = EncodeChoices {
            precision: precision.unwrap_or(pct::codec::EncodeOptions::default().step),
            precision_from_las_scale: precision.is_none(),
            ..EncodeChoices::default()
        };
        let mut f = EncodeFlags { choices, ..EncodeFlags::default() };
        let function = match caller {
            Caller::Encode => "encode",
            Caller::EncodeFile => "encode_file",
        };
        for (key, value) in kwargs.into_iter().flatten() {
            let key: String = key.extract()?;
            let value = Keyword { key: &key, value: &value };
            let c = &mut f.choices;
            let k = key.as_str();
            let known = set_field!(k, value, c, direct, merge_duplicates, no_refine, no_intensity, no_classification)
                || set_field!(k, value, c, no_returns, no_flags, no_colour, no_scan, keep_order, threads, code_len, model)
                || set_field!(k, value, f, max_version, strict)
                || (caller == Caller::EncodeFile && set_field!(k, value, f, format, force))
                || (caller == Caller::Encode && set_field!(k, value, f, source_format));
            if k == "voxel_size" {
                f.choices.voxel_size = voxel_size(value.value)?;
            } else if !known {
                return Err(PyTypeError::new_err(format!("{function}() got an unexpected keyword argument '{key}'")));
            }
        }
        // clap's `conflicts_with` of pct-enc.
        let c = &f.choices;
        let conflicts = [
            (c.direct && c.code_len.is_some(), "--direct", "--code-len"),
            (c.direct && c.model.is_some(), "--direct", "--model"),
            (c.model.is_some() && c.code_len.is_some(), "--model", "--code-len"),
            (c.keep_order && c.merge_duplicates, "--keep-order", "--merge-duplicates"),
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

impl Settings {
    /// pct-enc's settings for the keyword arguments, with its messages; checked before any input
    /// is read.
    pub fn from_flags(f: &EncodeFlags) -> Result<Settings, Failure> {
        let precision = f.choices.precision;
        if !(precision.is_finite() && precision > 0.0) {
            return Err(Failure::Value(
                "--precision: the precision must be a positive number of metres (as 0.01 for 1 cm)".into(),
            ));
        }
        let max_minor = encode::max_minor(f.max_version.as_deref()).map_err(Failure::Value)?;
        Settings::new(&f.choices, max_minor).map_err(|e| match e {
            SettingsError::Model(path, e) => Failure::io_or_value(&path, e),
            SettingsError::Usage(e) => Failure::Value(e),
        })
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
        notes.extend(self.attributes_note(cloud).map(|n| format!("{name}: {n}")));
        Ok(notes)
    }
}
