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

/// Switch every thread of this process whose name starts with `prefix` to
/// `SCHED_FIFO` at `priority` (threads a library started, named by it);
/// how many were switched.
pub fn set_fifo_threads(prefix: &str, priority: i32) -> usize {
    #[cfg(target_os = "linux")]
    {
        let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
            return 0;
        };
        let param = libc::sched_param {
            sched_priority: priority,
        };
        dir.filter_map(Result::ok)
            .filter(|t| {
                std::fs::read_to_string(t.path().join("comm"))
                    .is_ok_and(|c| c.trim_end().starts_with(prefix))
            })
            .filter_map(|t| t.file_name().to_str()?.parse::<libc::pid_t>().ok())
            // SAFETY: sched_setscheduler on a thread id of this process, with a valid local sched_param.
            .filter(|&tid| unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) } == 0)
            .count()
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (prefix, priority);
        0
    }
}
