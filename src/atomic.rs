//! Outputs that appear whole or not at all: every file kanodo writes goes to a
//! temporary file beside its destination (same directory, so the final rename
//! is atomic on one filesystem) and is renamed into place only once complete.
//! On an error or Ctrl-C the temporary file is dropped, which deletes it, and
//! whatever was at the destination before stays as it was.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use tempfile::NamedTempFile;

/// A pending output file; call [`AtomicOutput::commit`] when it is complete.
pub struct AtomicOutput {
    temp: NamedTempFile,
    destination: PathBuf,
}

impl AtomicOutput {
    /// Creates the temporary file beside `destination`.
    pub fn new(destination: &Path) -> Result<Self> {
        let dir = match destination.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if !dir.is_dir() {
            bail!("output folder {} does not exist", dir.display());
        }
        let temp = tempfile::Builder::new()
            .prefix(".kanodo-")
            .suffix(".partial")
            .tempfile_in(dir)
            .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
        Ok(Self { temp, destination: destination.to_path_buf() })
    }

    /// Where the content is being written until commit.
    pub fn temp_path(&self) -> &Path {
        self.temp.path()
    }

    /// Flushes the finished temporary file to disk and renames it over the
    /// destination, so a crash right after never leaves an empty file there.
    pub fn commit(self) -> Result<()> {
        let destination = self.destination;
        self.temp.as_file().sync_all().with_context(|| format!("syncing {}", self.temp.path().display()))?;
        self.temp
            .persist(&destination)
            .map_err(|e| e.error)
            .with_context(|| format!("renaming the finished output to {}", destination.display()))?;
        Ok(())
    }
}

/// Refuses to write `output` over `input` (the same file, however spelled).
pub fn refuse_overwrite_of_input(input: &Path, output: &Path) -> Result<()> {
    let same = match (input.canonicalize(), output.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        bail!("refusing to write the output over the input {}", input.display());
    }
    Ok(())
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
    }

    #[test]
    fn same_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.zip");
        fs::write(&f, b"x").unwrap();
        let again = dir.path().join(".").join("a.zip");
        assert!(refuse_overwrite_of_input(&f, &again).is_err());
        assert!(refuse_overwrite_of_input(&f, &dir.path().join("b.mcap")).is_ok());
    }
}
