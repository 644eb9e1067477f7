//! The loop's CPU (`control.cpu`) against the CPUs this process may run on.

use super::ConfigError;
use super::validate::bad;

#[cfg(target_os = "linux")]
pub(super) fn check_cpu(cpu: usize) -> Result<(), ConfigError> {
    let allowed = allowed_cpus().map_err(|e| {
        bad(
            "control.cpu",
            format!("cannot read this process's CPUs to check it: {e}"),
        )
    })?;
    if allowed.contains(&cpu) {
        return Ok(());
    }
    let list: Vec<String> = allowed.iter().map(usize::to_string).collect();
    Err(bad(
        "control.cpu",
        format!(
            "CPU {cpu} does not exist or this process may not run on it (allowed: {}); \
             use one of those, or -1 for no pinning",
            list.join(", ")
        ),
    ))
}

#[cfg(not(target_os = "linux"))]
pub(super) fn check_cpu(_cpu: usize) -> Result<(), ConfigError> {
    Err(bad(
        "control.cpu",
        "pinning is only supported on Linux; use -1",
    ))
}

/// The CPUs this process may run on (its affinity mask), in order.
#[cfg(target_os = "linux")]
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity
    // fills it for this process, CPU_ISSET only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::config::Config;

    #[test]
    fn the_loop_cpu_must_be_one_this_process_runs_on() {
        let mut c = Config::default();
        assert!(c.check_host().is_ok(), "-1: no pinning");
        let allowed = allowed_cpus().unwrap();
        c.control.cpu = i32::try_from(allowed[0]).unwrap();
        assert!(c.check_host().is_ok());
        let missing = (0..1024).find(|n| !allowed.contains(n)).unwrap();
        c.control.cpu = i32::try_from(missing).unwrap();
        assert!(
            c.check_host()
                .unwrap_err()
                .to_string()
                .contains("control.cpu")
        );
    }
}
