//! glibc's `malloc` tuned for tensors.
//!
//! A forward pass allocates a fresh buffer for nearly every op's output, many of them several
//! MB, and frees it an op or two later. With glibc's defaults a buffer above the sliding mmap
//! threshold gets a mapping of its own, returned to the OS when freed, and freed heap memory
//! above 128 KiB at the top is trimmed: the next op's buffer then takes a page fault (and the
//! kernel zeroes the page) for every 4 KiB it writes. On this project's 2-core VM that was a
//! fifth of the Florence-2 base tower's time (1.1 M page faults, 10.8 s of system time in
//! five runs). Raising both thresholds keeps freed buffers in the heap for the next op.

/// Largest buffer served from the heap: glibc's cap on the mmap threshold (32 MiB on 64-bit).
/// Larger ones (a stage-0 MLP activation of the base tower is 75 MB) keep their own mapping.
pub const HEAP_BUFFER_MAX: usize = 32 << 20;

/// Free heap memory at the top kept for reuse before glibc returns it to the OS.
pub const KEPT_FREE_HEAP: usize = 1 << 30;

/// Serves tensor buffers up to [`HEAP_BUFFER_MAX`] from the heap and keeps up to
/// [`KEPT_FREE_HEAP`] of freed heap memory mapped, so an op reuses the pages the previous ops
/// freed. Call it once at start-up (or once a loader that wants its memory returned is done);
/// a no-op off glibc.
pub fn reuse_freed_tensor_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes the allocator's tuning and may be called at any time; both
    // values are within glibc's accepted ranges.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, HEAP_BUFFER_MAX as libc::c_int);
        libc::mallopt(libc::M_TRIM_THRESHOLD, KEPT_FREE_HEAP as libc::c_int);
    }
}
