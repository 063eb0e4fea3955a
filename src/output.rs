//! Writing output files so that nothing already written is lost or silently replaced.
//!
//! Every file mbrl writes goes through a [`Pending`] file: the bytes go to a temporary file
//! with a name of its own (`NAME.<pid>.partial`) next to the real target (a symlink is
//! followed, so the link stays and its target is updated), and only a finished file is
//! renamed over the target. A path that exists and is not a regular file (a folder, a
//! device, a FIFO) is refused: a rename would replace it. One [`Lock`] per output name
//! (`.NAME.lock` beside it, an advisory `File::try_lock` holding the writer's pid) makes a
//! second writer of the same output fail at once, naming the first; lock files stay in
//! place, empty of meaning once their writer is gone; the temporary files of a killed writer
//! are removed by the next writer of the same output ([`Pending::remove_stale`]). Binary formats are read back before
//! the rename ([`verify_parquet`] here, the MCAP check in `trace::mcap_io::verify`), so a
//! file that appears under its real name is one its readers accept.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// Where a write to `path` really goes: a symlink's final target (resolved relative to the
/// link's folder), else `path` itself.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    let mut target = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&target) {
            Ok(m) if m.file_type().is_symlink() => {
                let link = std::fs::read_link(&target)
                    .with_context(|| format!("{}: cannot read the symlink", target.display()))?;
                target = match target.parent() {
                    Some(dir) if link.is_relative() => dir.join(link),
                    _ => link,
                };
            }
            Ok(m) if !m.is_file() => bail!(
                "{}: exists and is not a regular file (a folder, device or FIFO); refusing to replace it",
                path.display()
            ),
            _ => return Ok(target),
        }
    }
    bail!("{}: too many levels of symlinks", path.display())
}

/// An advisory lock on one output name, held until dropped.
pub struct Lock {
    _file: File,
}

impl Lock {
    /// Locks the output `target` (a resolved path) for this process, or fails naming the
    /// process that holds it.
    pub fn acquire(target: &Path) -> Result<Self> {
        let path = lock_path(target)?;
        let dir = parent_of(target);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("{}: cannot create the lock file", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                bail!(
                    "{}: another mbrl process{} is writing it; wait for it or choose another output",
                    target.display(),
                    if holder.is_empty() {
                        String::new()
                    } else {
                        format!(" (pid {holder})")
                    }
                );
            }
            Err(TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("{}: cannot lock", path.display()))
            }
        }
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", std::process::id())?;
        file.flush()?;
        Ok(Lock { _file: file })
    }
}

impl Lock {
    /// The pid of the process that holds the lock on `target` now, if one does.
    pub fn holder(target: &Path) -> Option<u32> {
        let mut file = File::open(lock_path(target).ok()?).ok()?;
        match file.try_lock_shared() {
            Err(TryLockError::WouldBlock) => {
                let mut pid = String::new();
                file.read_to_string(&mut pid).ok()?;
                pid.trim().parse().ok()
            }
            _ => None,
        }
    }
}

/// `.NAME.lock` beside `target`.
fn lock_path(target: &Path) -> Result<PathBuf> {
    let name = target
        .file_name()
        .with_context(|| format!("{}: not a file name", target.display()))?;
    Ok(parent_of(target).join(format!(".{}.lock", name.to_string_lossy())))
}

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// A file being written: its temporary path, and the target it replaces on [`commit`].
///
/// [`commit`]: Pending::commit
pub struct Pending {
    /// The output as the user named it (for messages).
    path: PathBuf,
    target: PathBuf,
    temp: PathBuf,
    /// Keep the temporary file when the write fails (a killed or failed trace writer leaves a
    /// `.partial` MCAP whose complete episodes `--recover` reads).
    keep_on_failure: bool,
    committed: bool,
}

impl Pending {
    /// Starts writing `path`. The caller holds the output's [`Lock`] (one lock can cover
    /// several files written as a set, such as a trace's MCAP and Parquet).
    pub fn begin(path: &Path) -> Result<Self> {
        let target = resolve(path)?;
        let dir = parent_of(&target);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
        let name = target
            .file_name()
            .with_context(|| format!("{}: not a file name", path.display()))?;
        let temp = dir.join(format!(
            "{}.{}.partial",
            name.to_string_lossy(),
            std::process::id()
        ));
        Ok(Pending {
            path: path.to_path_buf(),
            target,
            temp,
            keep_on_failure: false,
            committed: false,
        })
    }

    /// Keeps the temporary file if the write does not complete.
    pub fn keep_on_failure(mut self) -> Self {
        self.keep_on_failure = true;
        self
    }

    /// Where to write the bytes.
    pub fn temp(&self) -> &Path {
        &self.temp
    }

    /// The resolved target (a symlink's final target).
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Removes the temporary files that earlier writers of this output left behind (killed
    /// ones: a live writer would still hold the output's lock, so call this with the lock
    /// held). `keep` spares a file that still holds something to recover.
    pub fn remove_stale(&self, keep: impl Fn(&Path) -> bool) {
        let Some(name) = self
            .target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
        else {
            return;
        };
        let Ok(entries) = std::fs::read_dir(parent_of(&self.target)) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let file = entry.file_name().to_string_lossy().into_owned();
            let stale = file
                .strip_prefix(&name)
                .and_then(|rest| rest.strip_prefix('.'))
                .and_then(|rest| rest.strip_suffix(".partial"))
                .is_some_and(|pid| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()));
            if stale && path != self.temp && !keep(&path) {
                let _ = std::fs::remove_file(&path);
            }
        }
    }

    /// Moves the finished file into place, replacing the previous version.
    pub fn commit(mut self) -> Result<PathBuf> {
        std::fs::rename(&self.temp, &self.target).with_context(|| {
            format!(
                "{}: cannot move the finished file into place",
                self.path.display()
            )
        })?;
        self.committed = true;
        Ok(self.path.clone())
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        if !self.committed && !self.keep_on_failure {
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}

/// Writes one file: `write` fills the temporary file of a locked [`Pending`], which is
/// moved into place only when `write` succeeds.
pub fn write_with(path: &Path, write: impl FnOnce(File) -> Result<()>) -> Result<()> {
    write_verified(path, write, |_| Ok(()))
}

/// [`write_with`], and `verify` must accept the finished temporary file before it is moved
/// into place.
pub fn write_verified(
    path: &Path,
    write: impl FnOnce(File) -> Result<()>,
    verify: fn(&Path) -> Result<()>,
) -> Result<()> {
    let pending = Pending::begin(path)?;
    let _lock = Lock::acquire(pending.target())?;
    pending.remove_stale(|_| false);
    let file = File::create(pending.temp())
        .with_context(|| format!("{}: cannot create", path.display()))?;
    write(file)?;
    verify(pending.temp())
        .with_context(|| format!("{}: the finished file does not read back", path.display()))?;
    pending.commit()?;
    Ok(())
}

/// Checks that a finished Parquet file's footer (schema, row groups, key-value metadata)
/// reads back.
pub fn verify_parquet(path: &Path) -> Result<()> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let file = File::open(path).context("cannot read back")?;
    let reader = SerializedFileReader::new(file).context("Parquet footer unreadable")?;
    let rows: i64 = reader
        .metadata()
        .row_groups()
        .iter()
        .map(|g| g.num_rows())
        .sum();
    if rows != reader.metadata().file_metadata().num_rows() {
        bail!("Parquet row groups disagree with the footer's row count");
    }
    Ok(())
}

/// For outputs that people read through pipes (CSV): a path that already is a device, FIFO
/// or pipe (`/dev/stdout`, a shell's `>(…)`) is a stream, written to directly (no temporary
/// file: nothing there is replaced); anything else goes through [`write_bytes`].
pub fn write_streamable(path: &Path, bytes: &[u8]) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if !m.is_file() && !m.is_dir() => {
            let mut stream = OpenOptions::new()
                .write(true)
                .open(path)
                .with_context(|| format!("{}: cannot open for writing", path.display()))?;
            stream
                .write_all(bytes)
                .and_then(|()| stream.flush())
                .with_context(|| format!("{}: cannot write", path.display()))
        }
        _ => write_bytes(path, bytes),
    }
}

/// Writes `bytes` to `path` through [`write_with`].
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_with(path, |mut f| {
        f.write_all(bytes)
            .and_then(|()| f.sync_all())
            .with_context(|| format!("{}: cannot write", path.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symlink_is_written_through_and_stays_a_symlink() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.txt");
        let link = dir.path().join("link.txt");
        std::fs::write(&real, "old").unwrap();
        std::os::unix::fs::symlink("real.txt", &link).unwrap();
        write_bytes(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read_to_string(&real).unwrap(), "new");
    }

    #[test]
    fn folders_are_refused_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("x.csv");
        std::fs::create_dir(&folder).unwrap();
        let err = format!("{:#}", write_bytes(&folder, b"data").unwrap_err());
        assert!(err.contains("not a regular file"), "{err}");
        assert!(folder.is_dir());
    }

    #[test]
    fn a_second_writer_fails_naming_the_first() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.bin");
        let held = Lock::acquire(&out).unwrap();
        // The lock is per open file description, so a second acquisition in this process
        // conflicts just as another process would.
        let err = format!("{:#}", Lock::acquire(&out).err().unwrap());
        assert!(
            err.contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
        drop(held);
        assert!(Lock::acquire(&out).is_ok());
    }

    #[test]
    fn a_failed_write_leaves_the_previous_version_and_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("out.txt");
        std::fs::write(&out, "previous").unwrap();
        {
            let pending = Pending::begin(&out).unwrap();
            std::fs::write(pending.temp(), "half").unwrap();
            // Dropped without commit: a failure half way.
        }
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
