//! Real-time scheduling for the threads that carry a stop.

/// Switch the calling thread to `SCHED_FIFO` at `priority`; false (and a
/// debug line) where that is not allowed, and the thread keeps its priority.
pub fn set_fifo(priority: i32) -> bool {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: valid pointer to a local sched_param; acts on the calling thread.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc != 0 {
            tracing::debug!(priority, error = %std::io::Error::from_raw_os_error(rc), "SCHED_FIFO refused");
        }
        rc == 0
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = priority;
        false
    }
}

/// As [`set_fifo`], with `SCHED_RESET_ON_FORK`: threads (and processes) the
/// calling thread starts begin at normal priority instead of inheriting it.
pub fn set_fifo_not_inherited(priority: i32) -> bool {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: valid pointer to a local sched_param; pid 0 is the calling thread.
        let rc = unsafe {
            libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
        };
        if rc != 0 {
            tracing::debug!(priority, error = %std::io::Error::last_os_error(), "SCHED_FIFO refused");
        }
        rc == 0
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = priority;
        false
    }
}
