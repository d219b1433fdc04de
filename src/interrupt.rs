//! Ctrl-C as a flag, not a kill: long writers poll `requested()` between
//! records and bail with an error, so their temporary output file is dropped
//! (deleted) and the file at the destination is never left half-written.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C handler once; later calls are harmless no-ops.
pub fn install_handler() {
    // A second install returns an error we do not care about: the flag is shared.
    let _ = ctrlc::set_handler(|| REQUESTED.store(true, Ordering::SeqCst));
}

/// True once the user pressed Ctrl-C.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}

/// Errors out when Ctrl-C was pressed, for use with `?` in write loops.
pub fn check() -> anyhow::Result<()> {
    if requested() {
        anyhow::bail!("interrupted by Ctrl-C; nothing was written");
    }
    Ok(())
}
