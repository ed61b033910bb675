//! Atomic output files: a writer either leaves a complete file at its path or nothing at all.
//!
//! On Linux the data goes to an unnamed `O_TMPFILE` in the target's directory, which the kernel
//! deletes by itself if the process dies (Ctrl-C, OOM kill), and is linked into place only after
//! it has been written and synced. Where `O_TMPFILE` is unavailable a named temporary file is used
//! and removed on error.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

/// Why an output file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{path}: refusing to overwrite the input file")]
    SameAsInput { path: PathBuf },
    #[error("{path}: already exists")]
    Exists { path: PathBuf },
    #[error("{path}: is a directory")]
    IsDirectory { path: PathBuf },
    #[error("{path}: directory {dir} does not exist")]
    NoDirectory { path: PathBuf, dir: PathBuf },
    #[error("{path}: {dir} is not a directory")]
    NotDirectory { path: PathBuf, dir: PathBuf },
    #[error("{path}: cannot create a file in {dir}: permission denied")]
    PermissionDenied { path: PathBuf, dir: PathBuf },
    /// Any other I/O error; its message names the output, never a temporary file.
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: io::Error },
}

/// An output file being written; dropped without [`AtomicFile::commit`], it leaves nothing.
#[derive(Debug)]
pub struct AtomicFile {
    file: File,
    target: PathBuf,
    named: Option<tempfile::TempPath>,
    force: bool,
}

fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

impl AtomicFile {
    /// Starts writing `target`. Fails early if it is the input or exists without `force`.
    pub fn create(target: &Path, input: Option<&Path>, force: bool) -> Result<AtomicFile, OutputError> {
        if input.is_some_and(|i| same_file(i, target)) {
            return Err(OutputError::SameAsInput { path: target.to_path_buf() });
        }
        if target.is_dir() {
            return Err(OutputError::IsDirectory { path: target.to_path_buf() });
        }
        if !force && target.exists() {
            return Err(OutputError::Exists { path: target.to_path_buf() });
        }
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let (path, dir_err) = (target.to_path_buf(), dir.clone());
        match std::fs::metadata(&dir) {
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(OutputError::NoDirectory { path, dir: dir_err })
            }
            Ok(m) if !m.is_dir() => return Err(OutputError::NotDirectory { path, dir: dir_err }),
            _ => {}
        }
        // The temporary's name is never shown: an error is about the output and its directory.
        let io_err = |source: io::Error| match source.kind() {
            io::ErrorKind::PermissionDenied => {
                OutputError::PermissionDenied { path: target.to_path_buf(), dir: dir.clone() }
            }
            kind => OutputError::Io { path: target.to_path_buf(), source: io::Error::from(kind) },
        };
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::fs::OpenOptionsExt;
            let anon = std::fs::OpenOptions::new().write(true).mode(0o644).custom_flags(libc::O_TMPFILE).open(&dir);
            if let Ok(file) = anon {
                return Ok(AtomicFile { file, target: target.to_path_buf(), named: None, force });
            }
        }
        let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp =
            tempfile::Builder::new().prefix(&format!(".{name}.")).suffix(".tmp").tempfile_in(&dir).map_err(io_err)?;
        let (file, path) = tmp.into_parts();
        Ok(AtomicFile { file, target: target.to_path_buf(), named: Some(path), force })
    }

    pub fn file(&mut self) -> &mut File {
        &mut self.file
    }

    /// A second handle to the file, for writers that need to own theirs (the LAS writer).
    pub fn handle(&self) -> Result<File, OutputError> {
        self.file.try_clone().map_err(|source| OutputError::Io { path: self.target.clone(), source })
    }

    /// Syncs the data and moves the file into place.
    pub fn commit(self) -> Result<(), OutputError> {
        let target = self.target.clone();
        let io_err = |source| OutputError::Io { path: target.clone(), source };
        self.file.sync_all().map_err(io_err)?;
        match self.named {
            Some(path) => {
                if self.force {
                    path.persist(&target).map_err(|e| io_err(e.error))?;
                } else {
                    path.persist_noclobber(&target).map_err(|e| match e.error.kind() {
                        io::ErrorKind::AlreadyExists => OutputError::Exists { path: target.clone() },
                        _ => io_err(e.error),
                    })?;
                }
                Ok(())
            }
            None => link_anonymous(&self.file, &target, self.force).map_err(|e| match e.kind() {
                io::ErrorKind::AlreadyExists => OutputError::Exists { path: target.clone() },
                _ => io_err(e),
            }),
        }
    }
}

/// Gives an `O_TMPFILE` a name: linked to a hidden temporary name, then renamed over the target
/// (or linked straight to the target when overwriting is not allowed, which fails if it exists).
#[cfg(target_os = "linux")]
fn link_anonymous(file: &File, target: &Path, force: bool) -> io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    use std::os::unix::io::AsRawFd;
    let proc_path = CString::new(format!("/proc/self/fd/{}", file.as_raw_fd()))?;
    let link = |to: &Path| -> io::Result<()> {
        let to = CString::new(to.as_os_str().as_bytes())?;
        // SAFETY: both paths are valid NUL-terminated strings that outlive the call.
        let rc = unsafe {
            libc::linkat(libc::AT_FDCWD, proc_path.as_ptr(), libc::AT_FDCWD, to.as_ptr(), libc::AT_SYMLINK_FOLLOW)
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(io::Error::last_os_error())
        }
    };
    if !force {
        return link(target);
    }
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = target.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    link(&tmp)?;
    std::fs::rename(&tmp, target).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

#[cfg(not(target_os = "linux"))]
fn link_anonymous(_file: &File, _target: &Path, _force: bool) -> io::Result<()> {
    Err(io::Error::new(io::ErrorKind::Unsupported, "anonymous temporary files need Linux"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn nothing_appears_until_commit_and_drop_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.pct");
        {
            let mut f = AtomicFile::create(&target, None, false).unwrap();
            f.file().write_all(b"partial").unwrap();
            assert!(!target.exists());
        }
        assert!(!target.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no temporary left behind");
        let mut f = AtomicFile::create(&target, None, false).unwrap();
        f.file().write_all(b"whole").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"whole");
    }

    #[test]
    fn existing_output_needs_force_and_input_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.ply");
        std::fs::write(&target, b"old").unwrap();
        assert!(matches!(AtomicFile::create(&target, None, false), Err(OutputError::Exists { .. })));
        assert!(matches!(AtomicFile::create(&target, Some(&target), true), Err(OutputError::SameAsInput { .. })));
        let mut f = AtomicFile::create(&target, None, true).unwrap();
        f.file().write_all(b"new").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_missing_or_odd_directory_is_named_not_a_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nodir/sub/a.ply");
        let msg = AtomicFile::create(&missing, None, false).unwrap_err().to_string();
        assert!(msg.ends_with("nodir/sub does not exist") && !msg.contains(".a.ply."), "{msg}");
        let file = dir.path().join("f");
        std::fs::write(&file, b"x").unwrap();
        let msg = AtomicFile::create(&file.join("a.ply"), None, false).unwrap_err().to_string();
        assert!(msg.ends_with("f is not a directory"), "{msg}");
        let msg = AtomicFile::create(dir.path(), None, true).unwrap_err().to_string();
        assert!(msg.ends_with("is a directory"), "{msg}");
    }
}
