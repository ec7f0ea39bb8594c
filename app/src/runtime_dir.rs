//! A private `XDG_RUNTIME_DIR` when the environment has none. Mesa's Vulkan drivers (the
//! headless renderer's lavapipe included) print `error: XDG_RUNTIME_DIR is invalid or not set
//! in the environment.` on every start without one, which reads as a failure in a healthy
//! run; with a valid directory they say nothing, and real GPU errors still reach the user.

use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};

/// Whether `dir` is a directory the runtime-directory convention allows: ours, mode 0700.
fn usable(dir: &Path) -> bool {
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    std::fs::metadata(dir).is_ok_and(|m| m.is_dir() && m.uid() == uid && m.mode() & 0o777 == 0o700)
}

/// `$TMPDIR/geomvla-runtime-UID`, created with mode 0700 if it does not exist.
fn private_dir() -> Option<PathBuf> {
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    let dir = std::env::temp_dir().join(format!("geomvla-runtime-{uid}"));
    let made = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    let exists = made.is_ok()
        || made
            .as_ref()
            .is_err_and(|e| e.kind() == std::io::ErrorKind::AlreadyExists);
    (exists && usable(&dir)).then_some(dir)
}

/// Points `XDG_RUNTIME_DIR` at a private directory when it is unset or not a directory.
/// Call it from `main` before any other thread exists.
pub fn ensure() {
    let set = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| Path::new(&d).is_dir());
    if set {
        return;
    }
    if let Some(dir) = private_dir() {
        // SAFETY: called from `main` before any other thread exists, so nothing reads the
        // environment concurrently.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", dir) };
    }
}
