//! The parent-death signal of the calling process (`prctl(PR_SET_PDEATHSIG)`): the one system
//! call with which a service started by exoctl's stack ends with it, even when exoctl is
//! SIGKILLed and runs no clean-up code. Here because this is the workspace's one crate that may
//! call the kernel directly (`unsafe`); what the services do with it is `service_common`'s.
//!
//! The kernel sends the signal when the *thread* that forked the process exits, not when its
//! whole process does: the starter must spawn from a thread that lives as long as it does.

/// Asks the kernel to SIGKILL the calling process when the thread that started it exits.
/// SIGKILL, not SIGTERM: a stopped (SIGSTOPped) or hung process cannot act on SIGTERM, and
/// there is no parent left to escalate.
pub fn kill_me_when_my_parent_exits() -> std::io::Result<()> {
    // SAFETY: PR_SET_PDEATHSIG takes a signal number as its second argument and reads and
    // writes no memory; the remaining arguments are unused and passed as 0, as prctl(2) asks.
    #[allow(unsafe_code)]
    let rc = unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The calling process's parent-death signal (0: none), as the kernel holds it.
pub fn parent_death_signal() -> std::io::Result<i32> {
    let mut signal: libc::c_int = 0;
    // SAFETY: PR_GET_PDEATHSIG writes one int to the address in its second argument, which
    // points to `signal`, alive and aligned across the call; the rest are unused.
    #[allow(unsafe_code)]
    let rc = unsafe {
        libc::prctl(
            libc::PR_GET_PDEATHSIG,
            &mut signal as *mut libc::c_int as libc::c_ulong,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
            0 as libc::c_ulong,
        )
    };
    if rc == 0 {
        Ok(signal)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_signal_set_is_the_one_the_kernel_reports() {
        // In a thread of its own: the setting is per thread and the test harness's threads
        // are shared. (The kernel keeps it per task; a new thread starts without one.)
        std::thread::spawn(|| {
            assert_eq!(parent_death_signal().expect("PR_GET_PDEATHSIG"), 0);
            kill_me_when_my_parent_exits().expect("PR_SET_PDEATHSIG");
            assert_eq!(
                parent_death_signal().expect("PR_GET_PDEATHSIG"),
                libc::SIGKILL
            );
        })
        .join()
        .expect("the thread ran");
    }
}
