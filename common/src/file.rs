//! Files that are either wholly written or not at all: every artifact (dataset chunk,
//! checkpoint, report) is written through [`write_atomic`], so a crash or a full disk
//! never leaves a truncated file under the final name.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: to `path` with the extension `tmp` first, synced
/// to disk, then renamed over `path` (a rename within one folder is atomic on POSIX file
/// systems). On error the previous content of `path`, if any, is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, bytes, &std::fs::OpenOptions::new())
}

/// [`write_atomic`] for a secret (a private key): on Unix the file is readable and
/// writable by its owner only (mode 0600) from its creation on.
pub fn write_atomic_secret(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut options = std::fs::OpenOptions::new();
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    write_atomic_with(path, bytes, &options)
}

fn write_atomic_with(path: &Path, bytes: &[u8], options: &std::fs::OpenOptions) -> std::io::Result<()> {
    let tmp = temporary_for(path);
    // A leftover temporary file of an earlier attempt would keep its mode: start afresh.
    let _ = std::fs::remove_file(&tmp);
    let write = || -> std::io::Result<()> {
        let mut f = options.clone().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    let result = write();
    if result.is_err() {
        // Best effort: a leftover temporary file is harmless but untidy.
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

fn temporary_for(path: &Path) -> PathBuf {
    path.with_extension("tmp")
}
