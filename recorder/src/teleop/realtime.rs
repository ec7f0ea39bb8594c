//! Real-time scheduling of the control thread: `SCHED_FIFO` where the process may use it
//! (root, `CAP_SYS_NICE` or an `rtprio` limit), so the 50 Hz loop wakes on time while camera
//! encoding and the MCAP writer keep the other threads busy. Threads it starts fall back to
//! normal scheduling.

/// `SCHED_FIFO` priority of the control thread (1–99; above the default of ordinary threads,
/// below the kernel's own real-time threads).
pub const CONTROL_PRIORITY: i32 = 40;

/// Puts the calling thread under `SCHED_FIFO` at `priority`; `Err` says why not (the loop then
/// runs with normal scheduling).
pub fn make_realtime(priority: i32) -> Result<(), String> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // Threads this one starts later (the episode writer's encoders, started when an episode
    // opens) must not inherit the policy: at the same priority a 5 ms JPEG encode would hold
    // off the control loop. SCHED_RESET_ON_FORK gives them normal scheduling.
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    let rc = unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(format!(
            "SCHED_FIFO unavailable: {}",
            std::io::Error::last_os_error()
        ))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_invalid_priority_is_refused_with_the_os_reason() {
        let e = super::make_realtime(1000).unwrap_err();
        assert!(e.starts_with("SCHED_FIFO unavailable: "), "{e}");
    }
}
