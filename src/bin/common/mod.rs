//! What the `pct-*` binaries share (each has `mod common;`, as rav1e's do): reading an input
//! (file via mmap, or `-` for stdin), picking its format, naming and writing outputs (atomically
//! through [`pct::output`], or to stdout), exit statuses, `--version`, progress on stderr, and the
//! flag to change for a library error. None of it is in the library, which knows no flags.
#![allow(dead_code)] // each binary uses a part of it

pub mod decode;
pub mod encode;

use pct::formats::Format;
use pct::output::{AtomicFile, OutputError};
use std::fmt::Display;
use std::io::{IsTerminal, Read, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Exit status 2: the command line cannot work, found before any input is read. (1 is a runtime
/// error; each binary's `--help` lists both, and `doc/cli.md` the rules.)
pub const EXIT_USAGE: u8 = 2;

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
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {}", path.display(), io_words(&e)))?;
    let meta = file.metadata().map_err(|e| format!("{}: {}", path.display(), io_words(&e)))?;
    if meta.is_dir() {
        return Err(format!("{}: is a directory, not a file (give the files in it, as in {0}/*)", path.display()));
    }
    if meta.len() == 0 {
        return Ok(Input::Owned(Vec::new())); // mmap of an empty file fails on Linux
    }
    // SAFETY: the map is read-only; a file truncated under us by another process can SIGBUS, the
    // usual caveat of mmap readers, accepted for the speed on multi-GB tiles.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| format!("{}: {}", path.display(), io_words(&e)))?;
    Ok(Input::Mapped(map))
}

/// An I/O error in words: the kind's description for the common ones, without the OS error
/// number that `std` adds.
pub fn io_words(e: &std::io::Error) -> String {
    use std::io::ErrorKind as K;
    match e.kind() {
        K::NotFound => "no such file or directory".into(),
        K::PermissionDenied => "permission denied".into(),
        K::IsADirectory => "is a directory, not a file".into(),
        K::NotADirectory => "a component of the path is not a directory".into(),
        _ => e.to_string(),
    }
}

/// The fixed header of a `.pct` input file (not stdin), if it can be read and parsed.
pub fn read_input_header(path: &Path) -> Option<pct::container::raw::FileHeader> {
    if path.as_os_str() == "-" {
        return None;
    }
    let mut head = [0u8; pct::container::raw::FILE_HEADER_SIZE];
    std::fs::File::open(path).ok()?.read_exact(&mut head).ok()?;
    pct::container::raw::FileHeader::parse(&head).ok()
}

/// Parses a `--format` value, for the formats of `names` (as the help lists them).
pub fn parse_format(name: &str, names: &str) -> Result<Format, String> {
    Format::parse(name).ok_or_else(|| format!("--format {name:?}: unknown format (one of {names})"))
}

/// The input's format: `forced` if given, else its magic bytes, else its extension.
pub fn input_format(path: &Path, bytes: &[u8], forced: Option<Format>) -> Result<Format, String> {
    forced.or_else(|| Format::detect(path, bytes)).ok_or_else(|| {
        format!("{}: cannot tell the point-cloud format (extension or magic); pass --format", input_name(path))
    })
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
        AtomicFile::create(path, input, force).map(Output::File).map_err(|e| match e {
            OutputError::Exists { .. } => format!("{e} (pass --force to overwrite)"),
            e => e.to_string(),
        })
    }

    /// Writes a whole buffer and commits.
    pub fn write_all(self, bytes: &[u8], path: &Path) -> Result<(), String> {
        match self {
            Output::Stdout => {
                let mut out = std::io::stdout().lock();
                out.write_all(bytes).and_then(|_| out.flush()).map_err(|e| format!("stdout: {e}"))
            }
            Output::File(mut f) => {
                f.file().write_all(bytes).map_err(|e| format!("{}: {}", path.display(), io_words(&e)))?;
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

/// Parses `--precision`: a positive number of metres.
pub fn parse_precision(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(_) => Err("the precision must be a positive number of metres (as 0.01 for 1 cm)".into()),
        Err(_) => Err("not a number of metres (as 0.01 for 1 cm)".into()),
    }
}

/// Prints `prog: error: msg` and returns exit status 1 (runtime error).
pub fn fail(prog: &str, msg: impl Display) -> ExitCode {
    eprintln!("{prog}: error: {msg}");
    ExitCode::FAILURE
}

/// Prints `prog: error: msg` and returns exit status 2 (bad usage).
pub fn usage(prog: &str, msg: impl Display) -> ExitCode {
    eprintln!("{prog}: error: {msg}\n(see {prog} --help)");
    ExitCode::from(EXIT_USAGE)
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
pub fn load_model(path: &Path) -> Result<std::sync::Arc<pct::learned::Model>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("--model {}: {}", path.display(), io_words(&e)))?;
    pct::learned::Model::from_bytes(&bytes)
        .map(std::sync::Arc::new)
        .map_err(|e| format!("--model {}: {e}", path.display()))
}

/// The embedded model of `--code-len`, loaded.
pub fn embedded_model(code_len: usize) -> Result<std::sync::Arc<pct::learned::Model>, String> {
    let m = pct::learned::embedded_for_code_len(code_len).ok_or_else(|| {
        let mut shipped: Vec<usize> = pct::learned::embedded_models().iter().map(|m| m.code_len).collect();
        shipped.dedup();
        let shipped: Vec<String> = shipped.iter().map(usize::to_string).collect();
        format!("--code-len {code_len}: no embedded model of that code length (this build has {})", shipped.join(", "))
    })?;
    m.load().map(std::sync::Arc::new).map_err(|e| format!("embedded model {}: {e}", m.name))
}

/// A decoding error, with the flag to change where one helps (library messages name no flags).
pub fn decode_error(e: &pct::codec::DecodeError, model: Option<&Path>) -> String {
    use pct::container::ContainerError;
    match e {
        pct::codec::DecodeError::Container(ContainerError::UnknownModel { hash }) => {
            let hint = match model {
                Some(p) => format!("--model {} is another model (hash {})", p.display(), file_hash(p)),
                None => "pass --model FILE with the model it was made with".into(),
            };
            format!("the file was made with model {hash}, which this build does not have; {hint}")
        }
        _ => e.to_string(),
    }
}

/// The SHA-256 of a model file as the tools print it, or why it cannot be read.
fn file_hash(path: &Path) -> String {
    std::fs::read(path).map(|b| pct::learned::hash_hex(&pct::learned::model_hash(&b))).unwrap_or_else(|e| io_words(&e))
}

/// `msg; hint`, unless the message already carries the hint.
pub fn with_hint(msg: String, hint: &str) -> String {
    if msg.contains(hint) {
        msg
    } else {
        format!("{msg}; {hint}")
    }
}

/// The `--version` text: the binary, the `.pct` versions it writes and reads, and the embedded
/// models with their SHA-256 hashes.
pub fn version(prog: &str) -> &'static str {
    let newest = pct::container::raw::VERSION_MINOR;
    let mut s = format!(
        "{} ({prog})\n.pct format: writes 1.1 to 1.{newest} (the oldest version that holds what a file uses; \
         --max-version caps it), reads 1.0 to 1.{newest}\nembedded models:",
        env!("CARGO_PKG_VERSION")
    );
    for m in pct::learned::embedded_models() {
        s.push_str(&format!("\n  {} (code length {}) sha256 {}", m.name, m.code_len, m.sha256_hex));
    }
    // Built once per run; clap wants a `'static` string.
    Box::leak(s.into_boxed_str())
}

/// Parses the arguments with [`version`] as `--version` (clap's own prints the crate version
/// only). Usage errors exit 2, as clap's do.
pub fn parse_args<A: clap::Parser>(prog: &str) -> A {
    let cmd = A::command().version(version(prog));
    let matches = cmd.get_matches();
    A::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}

/// Parses the arguments (as [`parse_args`]) and checks them with `check`, before any input is
/// read: a failed check is printed as a usage error, and `Err` holds its exit status (2).
pub fn parse_checked<A: clap::Parser, S>(
    prog: &str,
    check: impl FnOnce(&A) -> Result<S, String>,
) -> Result<(A, S), ExitCode> {
    let args = parse_args::<A>(prog);
    let checked = check(&args).map_err(|e| usage(prog, e))?;
    Ok((args, checked))
}

/// The inputs and output of a binary that writes an output per input (`#[command(flatten)]`);
/// each binary gives their help, which names its formats, with [`Files::help`].
#[derive(clap::Args)]
pub struct Files {
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

impl Files {
    /// Gives `inputs` and `output` their help: for `#[command(mut_args = ...)]`.
    pub fn help(inputs: &'static str, output: &'static str) -> impl FnMut(clap::Arg) -> clap::Arg {
        move |arg| match arg.get_id().as_str() {
            "inputs" => arg.help(inputs),
            "output" => arg.help(output),
            _ => arg,
        }
    }

    /// Where each input's output goes: [`output_paths`].
    pub fn output_paths(&self, extension: impl Fn(usize) -> &'static str) -> Result<Outputs, String> {
        output_paths(&self.inputs, self.output.as_deref(), extension)
    }
}

/// Where each input's output goes, for binaries that take several inputs (`pct-enc a.bin b.bin`):
///
/// - no `-o`: beside each input, its extension replaced by `extension(i)` (`sweep.bin` ->
///   `sweep.pct`), as gzip and flac do;
/// - `-o DIR`, an existing directory or a path ending in `/` (created if missing, by
///   [`Outputs::create_dir`]): `DIR/<stem>.<ext>`;
/// - `-o FILE` or `-o -` (stdout): one input only.
///
/// Stdin (`-`) may only be the single input and needs `-o`. Two inputs that would be written to
/// the same path are an error naming both, before anything is written. Every error here is one of
/// usage (exit 2); nothing is created.
pub fn output_paths(
    inputs: &[PathBuf],
    output: Option<&Path>,
    extension: impl Fn(usize) -> &'static str,
) -> Result<Outputs, String> {
    let stdin = inputs.iter().any(|i| i.as_os_str() == "-");
    if stdin && inputs.len() > 1 {
        return Err("- (stdin) can only be the single input".into());
    }
    let slash = output.is_some_and(|o| o.as_os_str().to_string_lossy().ends_with('/'));
    // `-o DIR/` without its slashes, as the directory to create.
    let output = output.map(|o| match o.to_str().map(|s| s.trim_end_matches('/')) {
        Some(trimmed) if slash && !trimmed.is_empty() => Path::new(trimmed),
        _ => o,
    });
    if let Some(o) = output.filter(|o| slash && o.exists() && !o.is_dir()) {
        return Err(format!("-o {}/: {} exists and is not a directory", o.display(), o.display()));
    }
    let dir_like = output.filter(|o| o.is_dir() || slash);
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
    let missing_dir = dir_like.filter(|d| !d.is_dir()).map(Path::to_path_buf);
    Ok(Outputs { paths, named: dir_like.is_some() || output.is_none(), beside: output.is_none(), missing_dir })
}

/// Each input's output path, and how they were chosen.
pub struct Outputs {
    pub paths: Vec<PathBuf>,
    /// Named after the inputs (no `-o`, or a directory) rather than given.
    pub named: bool,
    /// Beside each input (no `-o`).
    pub beside: bool,
    /// `-o DIR/` that does not exist yet.
    missing_dir: Option<PathBuf>,
}

impl Outputs {
    /// Creates the `-o DIR/` that does not exist yet, once every option has been checked.
    fn create_dir(&self) -> Result<(), String> {
        match &self.missing_dir {
            Some(dir) => std::fs::create_dir_all(dir).map_err(|e| format!("-o {}/: {}", dir.display(), io_words(&e))),
            None => Ok(()),
        }
    }

    /// Creates the output directory, says where the outputs go, and runs `one` on each input in
    /// turn, with progress on stderr. A failed input is reported and the others still go ahead,
    /// as gzip does. Returns the results of those that worked and how many failed; `Err` with
    /// the exit status when the directory cannot be created.
    pub fn run<T>(
        &self,
        prog: &str,
        quiet: bool,
        mut one: impl FnMut(usize, &Progress) -> Result<T, String>,
    ) -> Result<(Vec<T>, usize), ExitCode> {
        self.create_dir().map_err(|e| fail(prog, e))?;
        if !quiet {
            self.note_beside(prog);
        }
        let progress = Progress::new(self.paths.len(), quiet);
        let (mut done, mut failed) = (Vec::new(), 0);
        for i in 0..self.paths.len() {
            match one(i, &progress) {
                Ok(t) => done.push(t),
                Err(e) => {
                    progress.say(format_args!("{prog}: error: {e}"));
                    failed += 1;
                }
            }
            progress.done();
        }
        progress.finish();
        Ok((done, failed))
    }

    /// Says where the output went when stdout is redirected but no `-o` was given: a user of
    /// `pct-enc in.bin > out.pct` gets an empty `out.pct` and the output beside the input, as
    /// gzip gives.
    fn note_beside(&self, prog: &str) {
        if self.beside && !std::io::stdout().is_terminal() {
            if let [one] = &self.paths[..] {
                eprintln!(
                    "{prog}: note: no -o given: the output is {} (beside the input), not stdout; use -o - for stdout",
                    one.display()
                );
            } else {
                eprintln!("{prog}: note: no -o given: each output is beside its input, not on stdout");
            }
        }
    }
}

/// The last line of a run over several inputs: `N of M inputs failed` when some did, and, for
/// binaries that write an output per input, that nothing of theirs was written or overwritten.
pub fn batch_result(prog: &str, failed: usize, total: usize, writes: bool) -> ExitCode {
    if failed == 0 {
        return ExitCode::SUCCESS;
    }
    if total > 1 {
        let outputs = if writes {
            ": nothing was written for them, and a file already at one of their output paths is as it was"
        } else {
            ""
        };
        eprintln!("{prog}: {failed} of {total} inputs failed (see above){outputs}");
    }
    ExitCode::FAILURE
}

/// Progress on stderr for work that takes more than about a second: a bar over the inputs of a
/// batch, or a spinner for one large input. Hidden when stderr is not a terminal; messages go
/// through [`Progress::say`] so that they are not drawn over.
pub struct Progress {
    bar: indicatif::ProgressBar,
    /// The spinner of the one large input being worked on.
    spinner: std::cell::RefCell<Option<indicatif::ProgressBar>>,
    quiet: bool,
}

/// Points above which one input takes about a second to code or write (a spinner is shown).
pub const LARGE_INPUT_POINTS: usize = 1_000_000;

impl Progress {
    /// A bar over `inputs` files when there are several and stderr is a terminal.
    fn new(inputs: usize, quiet: bool) -> Progress {
        let bar = if inputs > 1 && !quiet && std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new(inputs as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} files, {eta} left {msg}") {
                bar.set_style(style);
            }
            bar
        } else {
            indicatif::ProgressBar::hidden()
        };
        Progress { bar, spinner: std::cell::RefCell::new(None), quiet }
    }

    /// Starts the work on one input of `points` points.
    pub fn start(&self, name: &str, points: usize) {
        self.bar.set_message(name.to_string());
        if self.bar.is_hidden() && points >= LARGE_INPUT_POINTS && !self.quiet && std::io::stderr().is_terminal() {
            let spinner = indicatif::ProgressBar::new_spinner();
            spinner.set_message(format!("{name}: {points} points"));
            spinner.enable_steady_tick(std::time::Duration::from_millis(120));
            *self.spinner.borrow_mut() = Some(spinner);
        }
    }

    /// One input is done.
    fn done(&self) {
        if let Some(spinner) = self.spinner.borrow_mut().take() {
            spinner.finish_and_clear();
        }
        self.bar.inc(1);
    }

    /// Prints a line on stderr, above the bar or spinner.
    pub fn say(&self, msg: impl Display) {
        let say = || eprintln!("{msg}");
        match &*self.spinner.borrow() {
            Some(spinner) => spinner.suspend(say),
            None => self.bar.suspend(say),
        }
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
