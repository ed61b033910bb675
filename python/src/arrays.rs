//! numpy arrays to a [`PointCloud`] and back. Inputs are borrowed as read-only views (copied once,
//! into the cloud the codec takes, without the GIL); outputs hand the decoder's vectors to numpy
//! without a copy.

use crate::error::Failure;
use numpy::ndarray::{Array1, Array2, ArrayView, ArrayView2, Dimension, Ix1, Ix2};
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray, PyUntypedArray, PyUntypedArrayMethods,
};
use pct::{LasMetadata, LasVlr, PointCloud};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use std::marker::PhantomData;

/// How the columns are held: numpy's read-only arrays ([`Numpy`]), or views of their values that
/// can be read without the GIL ([`View`]).
pub trait Hold {
    type Array<T: Element + 'static, D: Dimension>;
}

pub struct Numpy<'py>(PhantomData<&'py ()>);

impl<'py> Hold for Numpy<'py> {
    type Array<T: Element + 'static, D: Dimension> = PyReadonlyArray<'py, T, D>;
}

pub struct View<'a>(PhantomData<&'a ()>);

impl<'a> Hold for View<'a> {
    type Array<T: Element + 'static, D: Dimension> = ArrayView<'a, T, D>;
}

/// The columns of a cloud given to `encode`, checked against each other.
pub struct ColumnsOf<H: Hold> {
    xyz: XyzOf<H>,
    intensity: Option<H::Array<f32, Ix1>>,
    classification: Option<H::Array<u8, Ix1>>,
    returns: Option<H::Array<u8, Ix2>>,
    flags: Option<H::Array<u8, Ix1>>,
    colour: Option<H::Array<u16, Ix2>>,
}

/// The positions, as float64 or float32 values.
pub enum XyzOf<H: Hold> {
    F64(H::Array<f64, Ix2>),
    F32(H::Array<f32, Ix2>),
}

/// The arrays `encode` was given.
pub type Columns<'py> = ColumnsOf<Numpy<'py>>;
/// Views of the columns, for the closure that runs without the GIL.
pub type ColumnViews<'a> = ColumnsOf<View<'a>>;

fn numpy<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyModule>> {
    py.import("numpy")
}

/// `numpy.asarray(obj, dtype)`: no copy when `obj` is already an array of that dtype.
fn as_array<'py>(obj: &Bound<'py, PyAny>, dtype: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = numpy(obj.py())?;
    np.call_method1("asarray", (obj, np.getattr(dtype)?))
}

fn describe(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<PyUntypedArray>() {
        Ok(a) => format!("an array of dtype {} and shape {:?}", a.dtype(), a.shape()),
        Err(_) => format!("a {}", obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()),
    }
}

/// An integer attribute: an array of exactly `T` (borrowed), or a sequence numpy converts to `T`
/// (whose out-of-range values numpy rejects); an integer array of another dtype is refused rather
/// than wrapped silently.
fn integer_column<'py, T: Element, D: Dimension>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    dtype: &str,
) -> PyResult<Bound<'py, numpy::PyArray<T, D>>> {
    let value_error = |what: String| -> PyErr { Failure::Value(what).into() };
    let converted;
    let arr = if obj.cast::<PyUntypedArray>().is_ok() {
        obj
    } else {
        // numpy's OverflowError for an out-of-range value, as a ValueError naming the column.
        converted = as_array(obj, dtype).map_err(|e| value_error(format!("{name}: {e}")))?;
        &converted
    };
    arr.cast::<numpy::PyArray<T, D>>().cloned().map_err(|_| {
        value_error(format!(
            "{name}: expected {dtype} values, got {} (convert it with .astype(numpy.{dtype}) if every value fits)",
            describe(obj)
        ))
    })
}

fn check_len(name: &str, len: usize, points: usize) -> PyResult<()> {
    if len == points {
        return Ok(());
    }
    Err(Failure::Value(format!("{name}: {len} values for {points} points")).into())
}

fn check_width(name: &str, shape: &[usize], width: usize, what: &str) -> PyResult<()> {
    if shape.len() == 2 && shape[1] == width {
        return Ok(());
    }
    Err(Failure::Value(format!("{name}: expected an (N, {width}) array of {what}, got shape {shape:?}")).into())
}

/// An optional integer attribute (see [`integer_column`]) of the `n` points: a value each, or, with
/// `row` = (width, what the values are), an (n, width) array.
fn integer_attribute<'py, T: Element, D: Dimension>(
    obj: Option<&Bound<'py, PyAny>>,
    name: &str,
    dtype: &str,
    n: usize,
    row: Option<(usize, &str)>,
) -> PyResult<Option<PyReadonlyArray<'py, T, D>>> {
    obj.filter(|o| !o.is_none())
        .map(|o| {
            let a = integer_column::<T, D>(o, name, dtype)?;
            if let Some((width, what)) = row {
                check_width(name, a.shape(), width, what)?;
            }
            check_len(name, a.shape()[0], n)?;
            Ok(a.try_readonly()?)
        })
        .transpose()
}

impl<'py> Columns<'py> {
    pub fn new(
        xyz: &Bound<'py, PyAny>,
        intensity: Option<&Bound<'py, PyAny>>,
        classification: Option<&Bound<'py, PyAny>>,
        returns: Option<&Bound<'py, PyAny>>,
        flags: Option<&Bound<'py, PyAny>>,
        colour: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Columns<'py>> {
        let xyz_error = || -> PyErr {
            Failure::Value(format!("xyz: expected an (N, 3) float64 or float32 array, got {}", describe(xyz))).into()
        };
        let xyz: XyzOf<Numpy<'py>> = match xyz.cast::<PyArray2<f32>>() {
            Ok(a) => XyzOf::F32(a.try_readonly()?),
            Err(_) => {
                let a = as_array(xyz, "float64").map_err(|_| xyz_error())?;
                XyzOf::F64(a.cast::<PyArray2<f64>>().map_err(|_| xyz_error())?.try_readonly()?)
            }
        };
        let shape = match &xyz {
            XyzOf::F64(a) => a.shape().to_vec(),
            XyzOf::F32(a) => a.shape().to_vec(),
        };
        if shape[1] != 3 {
            return Err(xyz_error());
        }
        let n = shape[0];
        let intensity = intensity
            .filter(|o| !o.is_none())
            .map(|o| -> PyResult<_> {
                let a = as_array(o, "float32")?;
                let a = a.cast::<PyArray1<f32>>().map_err(|_| {
                    PyErr::from(Failure::Value(format!("intensity: expected N numbers, got {}", describe(o))))
                })?;
                check_len("intensity", a.len(), n)?;
                Ok(a.try_readonly()?)
            })
            .transpose()?;
        let classification = integer_attribute(classification, "classification", "uint8", n, None)?;
        let flags = integer_attribute(flags, "flags", "uint8", n, None)?;
        let returns =
            integer_attribute(returns, "returns", "uint8", n, Some((2, "[return number, number of returns]")))?;
        let colour = integer_attribute(colour, "colour", "uint16", n, Some((3, "red, green, blue")))?;
        Ok(ColumnsOf { xyz, intensity, classification, returns, flags, colour })
    }

    pub fn views(&self) -> ColumnViews<'_> {
        ColumnsOf {
            xyz: match &self.xyz {
                XyzOf::F64(a) => XyzOf::F64(a.as_array()),
                XyzOf::F32(a) => XyzOf::F32(a.as_array()),
            },
            intensity: self.intensity.as_ref().map(|a| a.as_array()),
            classification: self.classification.as_ref().map(|a| a.as_array()),
            returns: self.returns.as_ref().map(|a| a.as_array()),
            flags: self.flags.as_ref().map(|a| a.as_array()),
            colour: self.colour.as_ref().map(|a| a.as_array()),
        }
    }
}

/// The rows of an (N, K) view as `[U; K]`, converted by `f`.
fn rows<T: Copy, U: Copy + Default, const K: usize>(v: &ArrayView2<'_, T>, f: impl Fn(T) -> U) -> Vec<[U; K]> {
    let row = |r: &mut dyn Iterator<Item = T>| {
        let mut out = [U::default(); K];
        out.iter_mut().zip(r).for_each(|(o, x)| *o = f(x));
        out
    };
    match v.as_slice() {
        Some(s) => s.chunks_exact(K).map(|c| row(&mut c.iter().copied())).collect(),
        None => v.rows().into_iter().map(|r| row(&mut r.iter().copied())).collect(),
    }
}

impl ColumnViews<'_> {
    /// The cloud the codec takes: the one copy of the input.
    pub fn cloud(&self, las: Option<LasMetadata>) -> PointCloud {
        PointCloud {
            positions: match &self.xyz {
                XyzOf::F64(v) => rows(v, |x| x),
                XyzOf::F32(v) => rows(v, f64::from),
            },
            intensity: self.intensity.as_ref().map(|v| v.to_vec()),
            classification: self.classification.as_ref().map(|v| v.to_vec()),
            returns: self.returns.as_ref().map(|v| rows(v, |x| x)),
            flags: self.flags.as_ref().map(|v| v.to_vec()),
            colour: self.colour.as_ref().map(|v| rows(v, |x| x)),
            las,
            las_fields: None,
        }
    }
}

/// `Vec<[T; K]>` as the `Vec<T>` of its K × len values, in the same allocation.
fn flatten<T: Copy, const K: usize>(v: Vec<[T; K]>) -> Vec<T> {
    let mut v = std::mem::ManuallyDrop::new(v);
    let (ptr, len, cap) = (v.as_mut_ptr(), v.len(), v.capacity());
    // SAFETY: `[T; K]` has `T`'s alignment and K times its size, so the allocation of `cap`
    // arrays is one of `cap * K` values of `T` with the same layout, `len * K` of them initialised.
    unsafe { Vec::from_raw_parts(ptr.cast::<T>(), len * K, cap * K) }
}

fn matrix<'py, T: Element + Copy, const K: usize>(py: Python<'py>, v: Vec<[T; K]>) -> PyResult<Bound<'py, PyAny>> {
    let n = v.len();
    let a = Array2::from_shape_vec((n, K), flatten(v)).map_err(|e| Failure::Value(e.to_string()))?;
    Ok(a.into_pyarray(py).into_any())
}

fn vector<'py, T: Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyAny> {
    Array1::from_vec(v).into_pyarray(py).into_any()
}

/// A decoded cloud as `decode` returns it: `xyz` and each attribute the file has, as numpy arrays
/// that own the decoder's vectors, and `las` when the file keeps a LAS header.
pub fn cloud_to_dict<'py>(py: Python<'py>, cloud: PointCloud) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let PointCloud { positions, intensity, classification, returns, flags, colour, las, .. } = cloud;
    d.set_item("xyz", matrix(py, positions)?)?;
    if let Some(v) = intensity {
        d.set_item("intensity", vector(py, v))?;
    }
    if let Some(v) = classification {
        d.set_item("classification", vector(py, v))?;
    }
    if let Some(v) = returns {
        d.set_item("returns", matrix(py, v)?)?;
    }
    if let Some(v) = flags {
        d.set_item("flags", vector(py, v))?;
    }
    if let Some(v) = colour {
        d.set_item("colour", matrix(py, v)?)?;
    }
    if let Some(m) = las {
        d.set_item("las", las_to_dict(py, &m)?)?;
    }
    Ok(d)
}

fn vlrs_to_list<'py>(py: Python<'py>, vlrs: &[LasVlr]) -> PyResult<Bound<'py, PyList>> {
    let list = PyList::empty(py);
    for v in vlrs {
        let d = PyDict::new(py);
        d.set_item("user_id", &v.user_id)?;
        d.set_item("record_id", v.record_id)?;
        d.set_item("description", &v.description)?;
        d.set_item("data", PyBytes::new(py, &v.data))?;
        list.append(d)?;
    }
    Ok(list)
}

/// The LAS header fields and VLRs a `.pct` keeps (spec §5 `LASM`), as a dict.
pub fn las_to_dict<'py>(py: Python<'py>, m: &LasMetadata) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("version", m.version)?;
    d.set_item("point_format", m.point_format)?;
    d.set_item("scale", m.scale)?;
    d.set_item("offset", m.offset)?;
    d.set_item("file_source_id", m.file_source_id)?;
    d.set_item("global_encoding", m.global_encoding)?;
    d.set_item("guid", PyBytes::new(py, &m.guid))?;
    d.set_item("system_identifier", &m.system_identifier)?;
    d.set_item("generating_software", &m.generating_software)?;
    d.set_item("creation", m.creation)?;
    d.set_item("vlrs", vlrs_to_list(py, &m.vlrs)?)?;
    d.set_item("evlrs", vlrs_to_list(py, &m.evlrs)?)?;
    Ok(d)
}

/// `d[key]` extracted, or the default when absent; a wrong type names the key.
fn field<'py, T: for<'a> FromPyObject<'a, 'py>>(d: &Bound<'py, PyDict>, key: &str, default: T) -> PyResult<T> {
    match d.get_item(key)? {
        None => Ok(default),
        Some(v) => v.extract::<T>().map_err(|_| {
            Failure::Value(format!(
                "las[{key:?}]: unexpected value {}",
                v.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
            .into()
        }),
    }
}

fn vlrs_from_list(d: &Bound<'_, PyDict>, key: &str) -> PyResult<Vec<LasVlr>> {
    let Some(list) = d.get_item(key)? else { return Ok(Vec::new()) };
    let mut out = Vec::new();
    for (i, item) in list.try_iter()?.enumerate() {
        let item = item?;
        let v = item
            .cast::<PyDict>()
            .map_err(|_| PyErr::from(Failure::Value(format!("las[{key:?}][{i}]: expected a dict"))))?;
        out.push(LasVlr {
            user_id: field(v, "user_id", String::new())?,
            record_id: field(v, "record_id", 0u16)?,
            description: field(v, "description", String::new())?,
            data: field(v, "data", Vec::<u8>::new())?,
        });
    }
    Ok(out)
}

/// A `las` dict (as `decode` and `from_laspy` give it) as the cloud's LAS metadata.
pub fn las_from_dict(d: &Bound<'_, PyDict>) -> PyResult<LasMetadata> {
    let guid: Vec<u8> = field(d, "guid", vec![0u8; 16])?;
    let guid: [u8; 16] =
        guid.try_into().map_err(|g: Vec<u8>| Failure::Value(format!("las[\"guid\"]: {} bytes, not 16", g.len())))?;
    Ok(LasMetadata {
        version: field(d, "version", (1u8, 2u8))?,
        point_format: field(d, "point_format", 0u8)?,
        scale: field(d, "scale", [0.001; 3])?,
        offset: field(d, "offset", [0.0; 3])?,
        file_source_id: field(d, "file_source_id", 0u16)?,
        global_encoding: field(d, "global_encoding", 0u16)?,
        guid,
        system_identifier: field(d, "system_identifier", String::new())?,
        generating_software: field(d, "generating_software", String::new())?,
        creation: field(d, "creation", None)?,
        vlrs: vlrs_from_list(d, "vlrs")?,
        evlrs: vlrs_from_list(d, "evlrs")?,
    })
}
