//! Files that are either wholly written or not at all: every artifact (dataset chunk,
//! checkpoint, report) is written through [`write_atomic`], so a crash or a full disk
//! never leaves a truncated file under the final name.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: to `path` with the extension `tmp` first, synced
/// to disk, then renamed over `path` (a rename within one folder is atomic on POSIX file
/// systems). On error the previous content of `path`, if any, is untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temporary_for(path);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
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
