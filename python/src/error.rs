//! Which Python exception a failure raises: `OSError` (with its errno, so Python picks
//! `FileNotFoundError`, `FileExistsError`, ...) for I/O, `ValueError` for bad input or options;
//! the message is the library's, as the `pct-*` binaries print it after `error: `.

use pct::formats::FormatError;
use pct::output::OutputError;
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::PyErr;
use std::path::Path;

#[derive(Debug)]
pub enum Failure {
    Value(String),
    Os { message: String, errno: Option<i32> },
}

impl Failure {
    /// A message about `path` from a library function that reports I/O and content errors alike
    /// as text: I/O when the path cannot be opened, else bad content.
    pub fn io_or_value(path: &Path, message: String) -> Failure {
        match std::fs::File::open(path) {
            Err(e) => Failure::Os { message, errno: errno(&e) },
            Ok(_) => Failure::Value(message),
        }
    }

    /// A reader's error about input `name`.
    pub fn format(name: &str, e: FormatError) -> Failure {
        let message = format!("{name}: {e}");
        match e {
            FormatError::Io(io) => Failure::Os { message, errno: errno(&io) },
            _ => Failure::Value(message),
        }
    }

    pub fn output(e: OutputError) -> Failure {
        let message = e.to_string();
        match e {
            OutputError::Exists { .. } => {
                Failure::Os { message: format!("{message} (pass force=True to overwrite)"), errno: Some(EEXIST) }
            }
            OutputError::SameAsInput { .. } => Failure::Value(message),
            OutputError::IsDirectory { .. } => Failure::Os { message, errno: Some(EISDIR) },
            OutputError::NoDirectory { .. } => Failure::Os { message, errno: Some(ENOENT) },
            OutputError::NotDirectory { .. } => Failure::Os { message, errno: Some(ENOTDIR) },
            OutputError::PermissionDenied { .. } => Failure::Os { message, errno: Some(EACCES) },
            OutputError::Io { source, .. } => Failure::Os { message, errno: errno(&source) },
        }
    }

    pub fn io(path: &Path, e: std::io::Error) -> Failure {
        Failure::Os { message: format!("{}: {e}", path.display()), errno: errno(&e) }
    }
}

/// The error's errno; for one that wraps it without the code (a temporary file's), the errno of
/// its kind where the kind has one Python subclass.
fn errno(e: &std::io::Error) -> Option<i32> {
    use std::io::ErrorKind;
    e.raw_os_error().or(match e.kind() {
        ErrorKind::NotFound => Some(ENOENT),
        ErrorKind::PermissionDenied => Some(EACCES),
        ErrorKind::AlreadyExists => Some(EEXIST),
        _ => None,
    })
}

// The errnos (the same on Linux, macOS and the BSDs) whose OSError subclasses Python raises:
// FileNotFoundError, PermissionError, FileExistsError, NotADirectoryError, IsADirectoryError.
const ENOENT: i32 = 2;
const EACCES: i32 = 13;
const EEXIST: i32 = 17;
const ENOTDIR: i32 = 20;
const EISDIR: i32 = 21;

impl From<Failure> for PyErr {
    fn from(f: Failure) -> PyErr {
        match f {
            Failure::Value(m) => PyValueError::new_err(m),
            // OSError(errno, message) is constructed as the errno's subclass.
            Failure::Os { message, errno: Some(errno) } => PyOSError::new_err((errno, message)),
            Failure::Os { message, errno: None } => PyOSError::new_err(message),
        }
    }
}
