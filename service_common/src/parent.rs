//! A service that exoctl's stack started ends with exoctl, even a SIGKILLed one: told exoctl's
//! pid on its command line (`--end-with-parent PID`), it asks the kernel for SIGKILL when its
//! parent goes (`ipc_service::parent_death`) and refuses to start if that parent is already
//! gone (it may have gone between the fork and the request; the kernel would then never send
//! the signal). An explicit flag, not an environment variable: it is visible in `ps`, and it
//! is not inherited by anything the service might start. Under systemd no unit passes it: the
//! services are not exoctl's children there.

/// The command-line flag naming the pid of the process the service ends with.
pub const END_WITH_PARENT_FLAG: &str = "--end-with-parent";

/// Arms the parent-death signal with `arm`, then checks with `parent` (the current parent's
/// pid) that the parent is still `expected`: after the request a parent's exit kills this
/// process, and a parent gone before it shows as another parent (init or a subreaper). The
/// error says which.
pub fn end_with_parent(
    expected: u32,
    arm: impl FnOnce() -> std::io::Result<()>,
    parent: impl FnOnce() -> u32,
) -> Result<(), String> {
    arm().map_err(|e| {
        format!(
            "{END_WITH_PARENT_FLAG} {expected}: the kernel refused the parent-death signal \
             (prctl PR_SET_PDEATHSIG): {e}; not starting a service that could outlive its stack"
        )
    })?;
    let now = parent();
    if now != expected {
        return Err(format!(
            "{END_WITH_PARENT_FLAG} {expected}: the process that started this service is gone \
             (the parent is now pid {now}); not starting"
        ));
    }
    Ok(())
}

/// [`end_with_parent`] for the calling process: the kernel's parent-death signal and
/// `getppid`.
pub fn end_with_parent_process(expected: u32) -> Result<(), String> {
    end_with_parent(
        expected,
        ipc_service::parent_death::kill_me_when_my_parent_exits,
        std::os::unix::process::parent_id,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_service_whose_parent_is_there_starts() {
        let mut armed = false;
        let r = end_with_parent(
            42,
            || {
                armed = true;
                Ok(())
            },
            || 42,
        );
        assert_eq!(r, Ok(()));
        assert!(armed);
    }

    #[test]
    fn a_service_whose_parent_went_before_the_signal_was_armed_does_not_start() {
        let e = end_with_parent(42, || Ok(()), || 1).expect_err("refused");
        assert!(
            e.contains("--end-with-parent 42") && e.contains("gone"),
            "{e}"
        );
        assert!(e.contains("pid 1"), "{e}");
    }

    #[test]
    fn the_parent_is_checked_only_after_the_signal_is_armed() {
        // Checked before, a parent exiting between the check and the request would leave the
        // service running with no signal to come.
        let order = std::cell::RefCell::new(Vec::new());
        let _ = end_with_parent(
            42,
            || {
                order.borrow_mut().push("arm");
                Ok(())
            },
            || {
                order.borrow_mut().push("check");
                42
            },
        );
        assert_eq!(*order.borrow(), ["arm", "check"]);
    }

    #[test]
    fn a_refused_signal_refuses_the_start() {
        let e = end_with_parent(42, || Err(std::io::Error::from_raw_os_error(22)), || 42)
            .expect_err("refused");
        assert!(
            e.contains("PR_SET_PDEATHSIG") && e.contains("outlive"),
            "{e}"
        );
    }
}
