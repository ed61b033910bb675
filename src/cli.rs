//! What the `pct-*` binaries share: reading an input (file via mmap, or `-` for stdin), picking
//! its format, and writing an output atomically (file) or to stdout (`-`).

use crate::formats::Format;
use crate::output::{AtomicFile, OutputError};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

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

/// The fixed header of a `.pct` input file (not stdin), if it can be read and parsed.
pub fn read_input_header(path: &Path) -> Option<crate::container::raw::FileHeader> {
    use std::io::Read as _;
    if path.as_os_str() == "-" {
        return None;
    }
    let mut head = [0u8; crate::container::raw::FILE_HEADER_SIZE];
    std::fs::File::open(path).ok()?.read_exact(&mut head).ok()?;
    crate::container::raw::FileHeader::parse(&head).ok()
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

/// Where each input's output goes, for binaries that take several inputs (`pct-enc a.bin b.bin`):
///
/// - no `-o`: beside each input, its extension replaced by `extension(i)` (`sweep.bin` ->
///   `sweep.pct`), as gzip and flac do;
/// - `-o DIR`, an existing directory or a path ending in `/` (created if missing): `DIR/<stem>.<ext>`;
/// - `-o FILE` or `-o -` (stdout): one input only.
///
/// Stdin (`-`) may only be the single input and needs `-o`. Two inputs that would be written to
/// the same path are an error naming both, before anything is written.
pub fn output_paths(
    inputs: &[PathBuf],
    output: Option<&Path>,
    extension: impl Fn(usize) -> &'static str,
) -> Result<Outputs, String> {
    let stdin = inputs.iter().any(|i| i.as_os_str() == "-");
    if stdin && inputs.len() > 1 {
        return Err("- (stdin) can only be the single input".into());
    }
    let dir_like = output.filter(|o| o.is_dir() || o.as_os_str().to_string_lossy().ends_with('/'));
    let derive = |dir: Option<&Path>, i: usize| -> Result<PathBuf, String> {
        let input = &inputs[i];
        if input.as_os_str() == "-" {
            return Err("stdin has no name to derive an output from: give -o FILE (or -o - for stdout)".into());
        }
        let stem = input.file_stem().ok_or_else(|| format!("{}: not a file name", input.display()))?;
        let mut name = stem.to_os_string();
        name.push(".");
        name.push(extension(i));
        Ok(match dir {
            Some(d) => d.join(name),
            None => input.with_file_name(name),
        })
    };
    let named = dir_like.is_some() || output.is_none();
    let paths: Vec<PathBuf> = match (output, dir_like) {
        (_, Some(dir)) => (0..inputs.len()).map(|i| derive(Some(dir), i)).collect::<Result<_, _>>()?,
        (Some(file), None) if inputs.len() == 1 => vec![file.to_path_buf()],
        (Some(file), None) if file.as_os_str() == "-" => {
            return Err(format!("-o - (stdout) takes a single input, not {}", inputs.len()))
        }
        (Some(file), None) => {
            return Err(format!(
                "-o {}: {} inputs need a directory for their outputs (an existing one, or a path ending in /), \
                 or no -o to write each beside its input",
                file.display(),
                inputs.len()
            ))
        }
        (None, None) => (0..inputs.len()).map(|i| derive(None, i)).collect::<Result<_, _>>()?,
    };
    let mut seen: std::collections::HashMap<&Path, usize> = std::collections::HashMap::new();
    for (i, p) in paths.iter().enumerate() {
        if let Some(&j) = seen.get(p.as_path()) {
            return Err(format!(
                "{} and {} would both be written to {}",
                inputs[j].display(),
                inputs[i].display(),
                p.display()
            ));
        }
        seen.insert(p, i);
    }
    if let Some(dir) = dir_like.filter(|d| !d.is_dir()) {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    }
    Ok(Outputs { paths, named })
}

/// Each input's output path, and whether they were named after the inputs (no `-o`, or a
/// directory) rather than given.
pub struct Outputs {
    pub paths: Vec<PathBuf>,
    pub named: bool,
}

/// The last line of a run over several inputs: `N of M inputs failed` when some did.
pub fn batch_result(prog: &str, failed: usize, total: usize) -> std::process::ExitCode {
    if failed == 0 {
        return std::process::ExitCode::SUCCESS;
    }
    if total > 1 {
        eprintln!("{prog}: {failed} of {total} inputs failed; their outputs were not written");
    }
    std::process::ExitCode::FAILURE
}
