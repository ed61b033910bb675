//! What the `pct-*` binaries share: reading an input (file via mmap, or `-` for stdin), picking
//! its format, and writing an output atomically (file) or to stdout (`-`).

use crate::formats::Format;
use crate::output::{AtomicFile, OutputError};
use std::io::{Read, Write};
use std::path::Path;

/// The bytes of an input file: memory-mapped, or read whole from stdin.
pub enum Input {
    Mapped(memmap2::Mmap),
    Owned(Vec<u8>),
}

impl std::ops::Deref for Input {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Input::Mapped(m) => m,
            Input::Owned(v) => v,
        }
    }
}

/// Reads `path`, or stdin when it is `-`.
pub fn read_input(path: &Path) -> Result<Input, String> {
    if path.as_os_str() == "-" {
        let mut v = Vec::new();
        std::io::stdin().lock().read_to_end(&mut v).map_err(|e| format!("stdin: {e}"))?;
        return Ok(Input::Owned(v));
    }
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let len = file.metadata().map_err(|e| format!("{}: {e}", path.display()))?.len();
    if len == 0 {
        return Ok(Input::Owned(Vec::new())); // mmap of an empty file fails on Linux
    }
    // SAFETY: the map is read-only; a file truncated under us by another process can SIGBUS, the
    // usual caveat of mmap readers, accepted for the speed on multi-GB tiles.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(Input::Mapped(map))
}

/// The input's format: `--format` if given, else its magic bytes, else its extension.
pub fn input_format(path: &Path, bytes: &[u8], forced: Option<&str>) -> Result<Format, String> {
    if let Some(name) = forced {
        return Format::parse(name).ok_or_else(|| format!("unknown --format {name:?} (kitti, ply, pcd, las, laz)"));
    }
    Format::sniff(bytes).or_else(|| Format::from_extension(path)).ok_or_else(|| {
        format!("{}: cannot tell the point-cloud format (extension or magic); pass --format", path.display())
    })
}

/// The header's `source_format` code (spec §3).
pub fn source_format_code(f: Format) -> u8 {
    match f {
        Format::Kitti => 1,
        Format::Ply => 2,
        Format::Pcd => 3,
        Format::Las => 4,
        Format::Laz => 5,
    }
}

pub fn source_format_name(code: u8) -> &'static str {
    match code {
        1 => "KITTI .bin",
        2 => "PLY",
        3 => "PCD",
        4 => "LAS",
        5 => "LAZ",
        _ => "unknown",
    }
}

/// Where output goes.
pub enum Output {
    Stdout,
    File(AtomicFile),
}

impl Output {
    /// `-` is stdout; anything else is an atomic file next to its final path.
    pub fn create(path: &Path, input: &Path, force: bool) -> Result<Output, String> {
        if path.as_os_str() == "-" {
            return Ok(Output::Stdout);
        }
        let input = (input.as_os_str() != "-").then_some(input);
        AtomicFile::create(path, input, force).map(Output::File).map_err(|e: OutputError| e.to_string())
    }

    /// Writes a whole buffer and commits.
    pub fn write_all(self, bytes: &[u8], path: &Path) -> Result<(), String> {
        match self {
            Output::Stdout => {
                let mut out = std::io::stdout().lock();
                out.write_all(bytes).and_then(|_| out.flush()).map_err(|e| format!("stdout: {e}"))
            }
            Output::File(mut f) => {
                f.file().write_all(bytes).map_err(|e| format!("{}: {e}", path.display()))?;
                f.commit().map_err(|e| e.to_string())
            }
        }
    }
}

/// Parses `x,y,z` or a single value for all three axes.
pub fn parse_triple(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> =
        s.split(',').map(|t| t.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| format!("{s:?}: {e}"))?;
    match v[..] {
        [a] => Ok([a, a, a]),
        [a, b, c] => Ok([a, b, c]),
        _ => Err(format!("{s:?}: expected one value or x,y,z")),
    }
}

/// Prints `prog: error: msg` and returns the failure exit code.
pub fn fail(prog: &str, msg: impl std::fmt::Display) -> std::process::ExitCode {
    eprintln!("{prog}: error: {msg}");
    std::process::ExitCode::FAILURE
}

/// Hex of a model hash; "none" when all zero.
pub fn hash_hex(hash: &[u8; 32]) -> String {
    if hash.iter().all(|&b| b == 0) {
        return "none".into();
    }
    hash.iter().map(|b| format!("{b:02x}")).collect()
}

/// An input path for messages: `-` is stdin.
pub fn input_name(path: &Path) -> String {
    if path.as_os_str() == "-" {
        "stdin".into()
    } else {
        path.display().to_string()
    }
}

/// An output path for messages: `-` is stdout.
pub fn output_name(path: &Path) -> String {
    if path.as_os_str() == "-" {
        "stdout".into()
    } else {
        path.display().to_string()
    }
}

/// Loads a `.pctm` model file for `--model`.
pub fn load_model(path: &Path) -> Result<std::sync::Arc<crate::learned::Model>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    crate::learned::Model::from_bytes(&bytes).map(std::sync::Arc::new).map_err(|e| format!("{}: {e}", path.display()))
}
