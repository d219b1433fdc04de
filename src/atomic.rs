//! Outputs that appear whole or not at all, and one writer per file.
//!
//! Every file kanodo writes goes to a temporary file beside its destination
//! (same directory, so the final rename is atomic on one filesystem) and is
//! renamed into place only once complete. On an error, a full disk, a file
//! size limit or Ctrl-C the temporary file is dropped, which deletes it, and
//! whatever was at the destination before stays as it was. Readers never lock:
//! they open either the old file or the new one, never a half-written one.
//!
//! # One writer per destination
//!
//! A rewrite (read the file, add results, rename the new version over it)
//! loses the other's results if two processes do it at once. So a writer holds
//! an exclusive advisory lock ([`File::lock`], `flock` on Linux) from before
//! its first read until after its rename. The lock cannot be taken on the
//! destination itself: the rename replaces the destination's inode, and a
//! process that opened the new inode would lock a different file from one still
//! holding the old. Instead the lock is on a sidecar file,
//! `.<name>.kanodo-lock` beside the destination, which is never renamed. The
//! holder deletes the sidecar before it unlocks, so none is left behind; a
//! process that opened the sidecar before that deletion and then got the lock
//! finds that the path no longer names the file it locked, and starts over.
//! A process that dies holding the lock leaves the sidecar, unlocked, for the
//! next writer to take and delete.
//!
//! A second writer waits, saying so on stderr, polling so that Ctrl-C still
//! ends the wait; with `--no-wait` ([`set_wait_for_other_writers`]) it fails at
//! once instead. Locks are per process and re-entrant within it: a command
//! that locks its target at the start, then writes it through [`AtomicOutput`],
//! shares its own lock.
//!
//! Programs that ignore the lock (an older kanodo, `cp`) can still change the
//! destination. The lock records the destination's identity (device, inode,
//! size, modification time) when taken, and [`AtomicOutput::commit`] refuses
//! to rename over a destination whose identity changed since: it fails and
//! leaves both files alone. (A change in the microseconds between that check
//! and the rename is not caught; rename has no compare-and-swap.)

use crate::interrupt;
use anyhow::{bail, Context, Result};
use std::collections::BTreeMap;
use std::fs::{self, File, Metadata, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError, Weak};
use std::time::{Duration, SystemTime};
use tempfile::NamedTempFile;

/// Whether a writer that finds its destination locked waits (true) or fails.
static WAIT_FOR_OTHER_WRITERS: AtomicBool = AtomicBool::new(true);

/// The random part of a temporary file's name, by which a later run
/// recognises the ones a killed run left.
const TEMP_RANDOM_CHARS: usize = 6;

/// How often a waiting writer tries the lock again (and checks for Ctrl-C).
const LOCK_POLL: Duration = Duration::from_millis(50);

/// Chooses, for this process, whether a writer waits for another one holding
/// its destination (the default) or fails at once (`--no-wait`).
pub fn set_wait_for_other_writers(wait: bool) {
    WAIT_FOR_OTHER_WRITERS.store(wait, Ordering::SeqCst);
}

/// Makes a write past a file size limit (`ulimit -f`) fail with EFBIG, which
/// the error path handles like a full disk, instead of raising SIGXFSZ, whose
/// default action kills the process before its temporary file is deleted.
pub fn fail_writes_past_size_limit() {
    // SAFETY: setting a signal's disposition to "ignore" installs no handler
    // code, so nothing can run in signal context; it is sound at any time.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

/// What tells one version of a file from the next: a rename gives a new
/// inode, an in-place write a new size or modification time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Identity {
    device_and_inode: (u64, u64),
    size: u64,
    modified: Option<SystemTime>,
}

impl Identity {
    fn of(metadata: &Metadata) -> Self {
        Self {
            device_and_inode: device_and_inode(metadata),
            size: metadata.len(),
            modified: metadata.modified().ok(),
        }
    }

    /// The identity of what `path` names now; `None` when nothing is there.
    fn at(path: &Path) -> Result<Option<Self>> {
        match fs::metadata(path) {
            Ok(metadata) => Ok(Some(Self::of(&metadata))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("reading the metadata of {}", path.display())),
        }
    }
}

#[cfg(unix)]
fn device_and_inode(metadata: &Metadata) -> (u64, u64) {
    use std::os::unix::fs::MetadataExt;
    (metadata.dev(), metadata.ino())
}

/// Without inode numbers, size and modification time carry the identity.
#[cfg(not(unix))]
fn device_and_inode(_: &Metadata) -> (u64, u64) {
    (0, 0)
}

/// One locked destination, shared by every holder in this process.
struct Held {
    destination: PathBuf,
    sidecar: PathBuf,
    /// The locked sidecar, only kept open: closing it releases the lock.
    _locked_sidecar: File,
    /// The destination as it was when locked, or as this process last renamed it.
    identity: Mutex<Option<Identity>>,
}

impl Drop for Held {
    fn drop(&mut self) {
        LOCKS_HELD.lock().unwrap_or_else(PoisonError::into_inner).remove(&self.sidecar);
        // Deleted while still locked, so no other process can hold this inode
        // now; one that opened it earlier sees it gone once it gets the lock.
        // A sidecar that cannot be deleted is only clutter: the next writer
        // locks and reuses it.
        let _ = fs::remove_file(&self.sidecar);
    }
}

/// The locks this process holds, by sidecar path, so that a command holding
/// its destination can write it through [`AtomicOutput`] without waiting for
/// itself (`flock` locks of one process on two opens of a file conflict).
static LOCKS_HELD: Mutex<BTreeMap<PathBuf, Weak<Held>>> = Mutex::new(BTreeMap::new());

/// An exclusive lock on a destination file, held until dropped (see the
/// module documentation for what it guards against and how).
#[derive(Clone)]
pub struct DestinationLock(Arc<Held>);

/// Locks `destination` for writing, waiting for (or, under `--no-wait`,
/// failing on) another process that holds it. Take it before the first read of
/// a file the command will rewrite, and keep it until the rewrite is renamed.
pub fn lock_destination(destination: &Path) -> Result<DestinationLock> {
    let sidecar = sidecar_path(destination)?;
    let existing =
        LOCKS_HELD.lock().unwrap_or_else(PoisonError::into_inner).get(&sidecar).and_then(Weak::upgrade);
    if let Some(held) = existing {
        return Ok(DestinationLock(held));
    }
    let file = lock_sidecar(&sidecar, destination)?;
    remove_leftover_temporaries(destination);
    let held = Arc::new(Held {
        destination: destination.to_path_buf(),
        identity: Mutex::new(Identity::at(destination)?),
        sidecar: sidecar.clone(),
        _locked_sidecar: file,
    });
    LOCKS_HELD.lock().unwrap_or_else(PoisonError::into_inner).insert(sidecar, Arc::downgrade(&held));
    Ok(DestinationLock(held))
}

impl DestinationLock {
    /// Fails, naming the file, if the destination is no longer what this
    /// process locked (or last wrote): someone wrote it without the lock.
    fn check_unchanged(&self) -> Result<()> {
        let held = &self.0;
        let recorded = *held.identity.lock().unwrap_or_else(PoisonError::into_inner);
        if Identity::at(&held.destination)? != recorded {
            bail!(
                "{} changed while kanodo was rewriting it (another program wrote it without kanodo's lock); \
                 nothing was renamed, run the command again",
                held.destination.display()
            );
        }
        Ok(())
    }

    /// Records the destination this process just renamed into place.
    fn record_current(&self) -> Result<()> {
        let current = Identity::at(&self.0.destination)?;
        *self.0.identity.lock().unwrap_or_else(PoisonError::into_inner) = current;
        Ok(())
    }
}

/// `.<name>.kanodo-lock` in the destination's (canonical) folder.
fn sidecar_path(destination: &Path) -> Result<PathBuf> {
    let name =
        destination.file_name().with_context(|| format!("{} does not name a file", destination.display()))?;
    let dir = folder_of(destination)?
        .canonicalize()
        .with_context(|| format!("resolving the folder of {}", destination.display()))?;
    let mut sidecar_name = std::ffi::OsString::from(".");
    sidecar_name.push(name);
    sidecar_name.push(".kanodo-lock");
    Ok(dir.join(sidecar_name))
}

/// The folder holding `path`, which must exist.
fn folder_of(path: &Path) -> Result<&Path> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        bail!("output folder {} does not exist", dir.display());
    }
    Ok(dir)
}

/// Opens and locks the sidecar, retrying when the holder before us deleted
/// the file we opened, and leaves this process's id in it for a waiter's message.
fn lock_sidecar(sidecar: &Path, destination: &Path) -> Result<File> {
    let mut announced = false;
    loop {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(sidecar)
            .with_context(|| format!("opening the lock file {}", sidecar.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let holder = holder_of(&mut file);
                if !WAIT_FOR_OTHER_WRITERS.load(Ordering::SeqCst) {
                    bail!(
                        "{} is being written by another kanodo{holder}; nothing was changed (run again \
                         when it has finished, or without --no-wait to wait for it)",
                        destination.display()
                    );
                }
                if !announced {
                    eprintln!(
                        "kanodo: waiting for another kanodo{holder} to finish writing {} (Ctrl-C to give up)",
                        destination.display()
                    );
                    announced = true;
                }
                interrupt::check()?;
                std::thread::sleep(LOCK_POLL);
                continue;
            }
            Err(TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("locking {}", sidecar.display()));
            }
        }
        let locked = file.metadata().with_context(|| format!("reading {}", sidecar.display()))?;
        if Identity::at(sidecar)?.map(|now| now.device_and_inode) != Some(device_and_inode(&locked)) {
            continue;
        }
        file.set_len(0)
            .and_then(|()| file.write_all(format!("{}\n", std::process::id()).as_bytes()))
            .with_context(|| format!("writing the lock file {}", sidecar.display()))?;
        return Ok(file);
    }
}

/// " (pid N)" from a sidecar another process holds, when it says.
fn holder_of(file: &mut File) -> String {
    let mut text = String::new();
    match file.rewind().and_then(|()| file.read_to_string(&mut text)) {
        Ok(_) => match text.trim().parse::<u32>() {
            Ok(pid) => format!(" (pid {pid})"),
            Err(_) => String::new(),
        },
        Err(_) => String::new(),
    }
}

/// A pending output file; call [`AtomicOutput::commit`] when it is complete.
/// It holds the destination's lock (its own, or the one this process already
/// holds) from creation until it is committed or dropped.
pub struct AtomicOutput {
    temp: NamedTempFile,
    destination: PathBuf,
    lock: DestinationLock,
}

impl AtomicOutput {
    /// Locks `destination` and creates the temporary file beside it.
    pub fn new(destination: &Path) -> Result<Self> {
        let dir = folder_of(destination)?;
        let lock = lock_destination(destination)?;
        // Named after the destination, so an error about it names both.
        let name = destination.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
        let mut builder = tempfile::Builder::new();
        // The mode of a plain new file (0666 less the umask), not tempfile's
        // private 0600, since the temporary file becomes the output.
        #[cfg(unix)]
        builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
        let temp = builder
            .prefix(&format!(".{name}.kanodo-"))
            .suffix(".partial")
            .rand_bytes(TEMP_RANDOM_CHARS)
            .tempfile_in(dir)
            .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
        Ok(Self { temp, destination: destination.to_path_buf(), lock })
    }

    /// Where the content is being written until commit.
    pub fn temp_path(&self) -> &Path {
        self.temp.path()
    }

    /// Flushes the finished temporary file to disk and renames it over the
    /// destination, so a crash right after never leaves an empty file there;
    /// refuses if the destination changed since it was locked.
    pub fn commit(self) -> Result<()> {
        let destination = self.destination;
        self.temp.as_file().sync_all().with_context(|| format!("syncing {}", self.temp.path().display()))?;
        self.lock.check_unchanged()?;
        self.temp
            .persist(&destination)
            .map_err(|e| e.error)
            .with_context(|| format!("renaming the finished output to {}", destination.display()))?;
        self.lock.record_current()
    }
}

/// Writes `destination` whole or not at all: `write` fills the temporary
/// file (buffered), which is committed once it returns; on its error the
/// destination stays as it was. For outputs written in one go; a caller that
/// hands the temporary file to another writer uses [`AtomicOutput`] itself.
pub fn write_file(destination: &Path, write: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<()> {
    let output = AtomicOutput::new(destination)?;
    let mut buffered = std::io::BufWriter::new(output.temp.as_file());
    write(&mut buffered)
        .and_then(|()| Ok(buffered.flush()?))
        .with_context(|| format!("writing {}", destination.display()))?;
    drop(buffered);
    output.commit()
}

/// What a command writes at a path: one file, or a folder of files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputKind {
    File,
    Folder,
}

/// Checks, before any work, that `output` can be written as `kind` and is
/// none of `inputs` under any spelling (`./`, a symlink, a hard link): a
/// file output must not be a folder, a folder output not a file, and the
/// folder that will hold it must exist (for a folder output: its nearest
/// existing ancestor) and take a new file.
pub fn check_output(output: &Path, kind: OutputKind, inputs: &[&Path]) -> Result<()> {
    let existing = fs::metadata(output).ok();
    match (kind, &existing) {
        (OutputKind::File, Some(m)) if m.is_dir() => {
            bail!("{} is a folder: give the output a file name", output.display())
        }
        (OutputKind::Folder, Some(m)) if !m.is_dir() => {
            bail!("{} is a file, not a folder: give a folder for the output", output.display())
        }
        _ => {}
    }
    if let Some(out) = &existing {
        for input in inputs {
            if fs::metadata(input).is_ok_and(|m| device_and_inode(&m) == device_and_inode(out)) {
                bail!("refusing to write the output {} over the input {}", output.display(), input.display());
            }
        }
    }
    let writable_folder = match (kind, &existing) {
        (OutputKind::Folder, Some(_)) => output.to_path_buf(),
        (OutputKind::File, _) => folder_of(output)?.to_path_buf(),
        (OutputKind::Folder, None) => nearest_existing_ancestor(output)?,
    };
    // An unnamed temporary file (O_TMPFILE on Linux) leaves nothing behind.
    tempfile::tempfile_in(&writable_folder).with_context(|| {
        format!("cannot write {}: {} takes no new file", output.display(), writable_folder.display())
    })?;
    Ok(())
}

/// The deepest folder above (or at) `path` that exists; an existing file on
/// the way is an error, since no folder can be made through it.
fn nearest_existing_ancestor(path: &Path) -> Result<PathBuf> {
    let mut at = path;
    loop {
        match fs::metadata(at) {
            Ok(m) if m.is_dir() => return Ok(at.to_path_buf()),
            Ok(_) => bail!("cannot make the folder {}: {} is a file", path.display(), at.display()),
            Err(_) => {}
        }
        at = match at.parent() {
            Some(parent) if !parent.as_os_str().is_empty() => parent,
            _ => return Ok(PathBuf::from(".")),
        };
    }
}

/// Removes the temporary files that runs killed while writing `destination`
/// left beside it (`.<name>.kanodo-`, a random suffix, then `.partial`);
/// called with the lock held, so their writers are gone. Says on stderr how
/// much it removed.
fn remove_leftover_temporaries(destination: &Path) {
    let (Some(name), Ok(dir)) = (destination.file_name(), folder_of(destination)) else { return };
    let prefix = format!(".{}.kanodo-", name.to_string_lossy());
    let Ok(entries) = fs::read_dir(dir) else { return };
    let (mut count, mut bytes) = (0usize, 0u64);
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let file_name = file_name.to_string_lossy();
        let is_leftover = file_name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".partial"))
            .is_some_and(|random| {
                random.len() == TEMP_RANDOM_CHARS && random.chars().all(|c| c.is_ascii_alphanumeric())
            });
        if !is_leftover {
            continue;
        }
        let size = entry.metadata().map_or(0, |m| m.len());
        if fs::remove_file(entry.path()).is_ok() {
            count += 1;
            bytes += size;
        }
    }
    if count > 0 {
        eprintln!(
            "kanodo: removed {count} temporary file{} ({:.1} MB) that interrupted runs left beside {}",
            if count == 1 { "" } else { "s" },
            bytes as f64 / 1e6,
            destination.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    #[test]
    fn dropped_output_leaves_the_old_file_and_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out.mcap");
        fs::write(&dest, b"old").unwrap();
        {
            let out = AtomicOutput::new(&dest).unwrap();
            fs::write(out.temp_path(), b"half").unwrap();
        }
        assert_eq!(fs::read(&dest).unwrap(), b"old");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn committed_output_replaces_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out.mcap");
        fs::write(&dest, b"old").unwrap();
        let out = AtomicOutput::new(&dest).unwrap();
        fs::write(out.temp_path(), b"new").unwrap();
        out.commit().unwrap();
        assert_eq!(fs::read(&dest).unwrap(), b"new");
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::fs::PermissionsExt;
            let status = fs::read_to_string("/proc/self/status").unwrap();
            let umask = status.lines().find_map(|l| l.strip_prefix("Umask:")).unwrap().trim();
            let umask = u32::from_str_radix(umask, 8).unwrap();
            let mode = fs::metadata(&dest).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o666 & !umask, "the mode of a plain new file");
        }
    }

    #[test]
    fn write_file_commits_what_the_closure_wrote_and_nothing_when_it_fails() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("model.json");
        fs::write(&dest, b"old").unwrap();
        let err = write_file(&dest, |w| {
            w.write_all(b"half")?;
            bail!("the disk is full")
        })
        .unwrap_err();
        let err = format!("{err:#}");
        assert!(
            err.contains("writing") && err.contains("model.json") && err.contains("disk is full"),
            "{err}"
        );
        assert_eq!(fs::read(&dest).unwrap(), b"old");
        assert_eq!(entries(dir.path()), ["model.json"], "no temporary file, no sidecar");
        // More than the buffer holds, so the flush matters.
        let content: Vec<u8> = (0..100_000u32).map(|i| (i % 251) as u8).collect();
        write_file(&dest, |w| Ok(w.write_all(&content)?)).unwrap();
        assert_eq!(fs::read(&dest).unwrap(), content);
        assert_eq!(entries(dir.path()), ["model.json"]);
    }

    /// Holds `destination`'s lock the way another process would: its own
    /// open of the sidecar, which this process's registry knows nothing of.
    fn foreign_holder(destination: &Path) -> File {
        let sidecar = sidecar_path(destination).unwrap();
        let file = OpenOptions::new().write(true).create(true).truncate(false).open(sidecar).unwrap();
        file.lock().unwrap();
        file
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn a_command_holding_its_destination_writes_it_without_waiting_for_itself() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("v.mcap");
        fs::write(&dest, b"old").unwrap();
        let held = lock_destination(&dest).unwrap();
        assert_eq!(entries(dir.path()), [".v.mcap.kanodo-lock", "v.mcap"]);
        let pid = fs::read_to_string(dir.path().join(".v.mcap.kanodo-lock")).unwrap();
        assert_eq!(pid.trim(), std::process::id().to_string());
        for round in 0..2 {
            let out = AtomicOutput::new(&dest).unwrap();
            fs::write(out.temp_path(), format!("new {round}")).unwrap();
            // The second commit checks against what the first renamed, not the original.
            out.commit().unwrap();
        }
        drop(held);
        assert_eq!(fs::read(&dest).unwrap(), b"new 1");
        assert_eq!(entries(dir.path()), ["v.mcap"], "the sidecar goes with the last holder");
    }

    #[test]
    fn a_destination_changed_without_the_lock_is_not_renamed_over() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("v.mcap");
        fs::write(&dest, b"old").unwrap();
        let out = AtomicOutput::new(&dest).unwrap();
        fs::write(out.temp_path(), b"ours").unwrap();
        // Another program replaces the file (a new inode), ignoring the lock.
        let theirs = dir.path().join("theirs");
        fs::write(&theirs, b"their").unwrap();
        fs::rename(&theirs, &dest).unwrap();
        let err = format!("{:#}", out.commit().unwrap_err());
        assert!(err.contains("v.mcap changed while kanodo was rewriting it"), "{err}");
        assert_eq!(fs::read(&dest).unwrap(), b"their");
        assert_eq!(entries(dir.path()), ["v.mcap"], "no temporary file, no sidecar");

        // Created where there was nothing, too.
        let fresh = dir.path().join("fresh.mcap");
        let out = AtomicOutput::new(&fresh).unwrap();
        fs::write(&fresh, b"their").unwrap();
        assert!(out.commit().is_err());
        assert_eq!(fs::read(&fresh).unwrap(), b"their");
    }

    #[test]
    fn a_second_writer_waits_for_the_first_or_fails_at_once_when_told_not_to_wait() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("v.mcap");
        let holder = foreign_holder(&dest);
        let waiter = {
            let dest = dest.clone();
            std::thread::spawn(move || {
                let started = std::time::Instant::now();
                let lock = lock_destination(&dest).unwrap();
                (started.elapsed(), lock)
            })
        };
        std::thread::sleep(Duration::from_millis(300));
        assert!(!waiter.is_finished(), "the waiter got a lock that is held");
        drop(holder);
        let (waited, lock) = waiter.join().unwrap();
        assert!(waited >= Duration::from_millis(300), "{waited:?}");
        drop(lock);

        // Fail-at-once is process-wide; no other test here contends for a lock.
        let holder = foreign_holder(&dest);
        set_wait_for_other_writers(false);
        let refused = lock_destination(&dest).err().map(|e| format!("{e:#}"));
        set_wait_for_other_writers(true);
        let err = refused.expect("a held lock refuses under --no-wait");
        assert!(
            err.contains("v.mcap is being written by another kanodo") && err.contains("--no-wait"),
            "{err}"
        );
        drop(holder);
    }

    #[test]
    fn an_output_that_is_an_input_under_any_spelling_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("gt.tum");
        fs::write(&input, b"x").unwrap();
        let other = dir.path().join("other.txt");
        fs::write(&other, b"y").unwrap();
        let inputs = [other.as_path(), input.as_path()];
        let dotted = dir.path().join(".").join("gt.tum");
        let hard = dir.path().join("hard.tum");
        fs::hard_link(&input, &hard).unwrap();
        let soft = dir.path().join("soft.tum");
        #[cfg(unix)]
        std::os::unix::fs::symlink(&input, &soft).unwrap();
        #[cfg(not(unix))]
        fs::copy(&input, &soft).unwrap();
        for spelling in [&input, &dotted, &hard, &soft] {
            let err = format!("{:#}", check_output(spelling, OutputKind::File, &inputs).unwrap_err());
            assert!(err.contains("over the input") && err.contains("gt.tum"), "{spelling:?}: {err}");
        }
        check_output(&dir.path().join("new.mcap"), OutputKind::File, &inputs).unwrap();
        // An existing output that is not an input is replaced as usual.
        check_output(&other, OutputKind::File, &[input.as_path()]).unwrap();
    }

    #[test]
    fn a_folder_where_a_file_is_meant_and_the_reverse_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("a.mcap");
        fs::write(&file, b"x").unwrap();
        let err = format!("{:#}", check_output(dir.path(), OutputKind::File, &[]).unwrap_err());
        assert!(err.contains("is a folder"), "{err}");
        let err = format!("{:#}", check_output(&file, OutputKind::Folder, &[]).unwrap_err());
        assert!(err.contains("is a file, not a folder"), "{err}");
        let err = format!("{:#}", check_output(&file.join("deeper"), OutputKind::Folder, &[]).unwrap_err());
        assert!(err.contains("a.mcap is a file"), "{err}");
        let err = format!(
            "{:#}",
            check_output(&dir.path().join("none/x.mcap"), OutputKind::File, &[]).unwrap_err()
        );
        assert!(err.contains("does not exist"), "{err}");
        check_output(&dir.path().join("new/deeper"), OutputKind::Folder, &[]).unwrap();
        assert_eq!(entries(dir.path()), ["a.mcap"], "checking writes nothing");
    }

    #[test]
    fn a_folder_that_takes_no_new_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let locked = dir.path().join("ro");
        fs::create_dir(&locked).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            fs::set_permissions(&locked, fs::Permissions::from_mode(0o500)).unwrap();
            // root writes into a read-only folder anyway; only a real refusal counts here.
            let refused = tempfile::tempfile_in(&locked).is_err();
            let result = check_output(&locked.join("x.mcap"), OutputKind::File, &[]);
            fs::set_permissions(&locked, fs::Permissions::from_mode(0o700)).unwrap();
            if refused {
                let err = format!("{:#}", result.unwrap_err());
                assert!(err.contains("takes no new file"), "{err}");
            } else {
                result.unwrap();
            }
        }
    }

    #[test]
    fn the_next_writer_removes_the_temporaries_killed_runs_left() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("e.mcap");
        fs::write(&dest, b"old").unwrap();
        // What a run killed mid-write leaves: its temporary file, and others' files that only look alike.
        fs::write(dir.path().join(".e.mcap.kanodo-Ab12Cd.partial"), vec![0u8; 4096]).unwrap();
        fs::write(dir.path().join(".e.mcap.kanodo-Ab12Cd.partial.keep"), b"k").unwrap();
        fs::write(dir.path().join(".f.mcap.kanodo-Ab12Cd.partial"), b"f").unwrap();
        let held = lock_destination(&dest).unwrap();
        assert_eq!(
            entries(dir.path()),
            [
                ".e.mcap.kanodo-Ab12Cd.partial.keep",
                ".e.mcap.kanodo-lock",
                ".f.mcap.kanodo-Ab12Cd.partial",
                "e.mcap"
            ]
        );
        // This process's own temporary file, made under the lock, is its to commit.
        let out = AtomicOutput::new(&dest).unwrap();
        let again = lock_destination(&dest).unwrap();
        assert!(out.temp_path().exists(), "a re-entrant lock removes nothing");
        drop((again, out, held));
        assert_eq!(
            entries(dir.path()),
            [".e.mcap.kanodo-Ab12Cd.partial.keep", ".f.mcap.kanodo-Ab12Cd.partial", "e.mcap"]
        );
    }
}
