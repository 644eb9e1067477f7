//! The processes beside the bench: the gateways, their cars and arm, the
//! busy loops.

use super::*;

/// A child process, killed when dropped.
pub(crate) struct Proc {
    pub(crate) child: Child,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Every child: normal scheduling whatever the spawning thread runs at (a
/// policy is inherited), and killed with the bench (whatever ends it).
pub(crate) fn child(cmd: &mut Command) -> &mut Command {
    use std::os::unix::process::CommandExt as _;
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let param = libc::sched_param { sched_priority: 0 };
            libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        })
    }
}

/// Start `cmd` with piped stdin and stdout (stderr to `log`); the first
/// stdout line starting with `prefix` (what follows it), and the rest of
/// stdout line by line on `rest`.
pub(crate) fn start(
    mut cmd: Command,
    prefix: &'static str,
    log: &Path,
    rest: Option<Sender<String>>,
) -> Result<(Proc, String)> {
    let mut child = child(&mut cmd)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log)?)
        .spawn()
        .with_context(|| format!("starting {cmd:?}"))?;
    let stdout = child.stdout.take().context("no stdout")?;
    let proc = Proc { child };
    let (first_tx, first_rx) = channel();
    std::thread::spawn(move || {
        // The cars' reports come through here: read them promptly.
        fifo(1);
        let mut first = Some(first_tx);
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if let Some(v) = line.strip_prefix(prefix)
                && let Some(tx) = first.take()
            {
                let _ = tx.send(v.trim().to_string());
                continue;
            }
            if let Some(r) = &rest {
                let _ = r.send(line);
            }
        }
    });
    match first_rx.recv_timeout(WAIT) {
        Ok(v) => Ok((proc, v)),
        Err(_) => bail!(
            "{cmd:?} printed no {prefix:?}; its log ({}):\n{}",
            log.display(),
            std::fs::read_to_string(log).unwrap_or_default()
        ),
    }
}

/// This binary again as the helper `role` (`car` or `arm`); `name` names its log.
pub(crate) fn helper(
    role: &str,
    name: &str,
    dir: &Path,
    key: &Path,
    events: Option<Sender<String>>,
) -> Result<(Proc, String)> {
    let mut cmd = Command::new(std::env::current_exe()?);
    cmd.env(ROLE, role).env(KEY, key);
    let prefix = if role == "car" { "addr " } else { "pty " };
    start(cmd, prefix, &dir.join(format!("{name}.log")), events)
}

/// A car's reports (`estop NS` / `plain NS` lines), and the last state read from them.
pub(crate) struct CarEvents {
    pub(crate) lines: Receiver<String>,
    /// Whether the car's newest report was `estop` (`None` before the first).
    pub(crate) estop: std::cell::Cell<Option<bool>>,
}

impl CarEvents {
    pub(crate) fn new(lines: Receiver<String>) -> Self {
        Self {
            lines,
            estop: std::cell::Cell::new(None),
        }
    }

    pub(crate) fn take(&self, line: &str) -> Option<(bool, i64)> {
        let (kind, at) = line.split_once(' ')?;
        let estop = match kind {
            "estop" => true,
            "plain" => false,
            _ => return None,
        };
        self.estop.set(Some(estop));
        Some((estop, at.trim().parse().ok()?))
    }

    /// Read every report waiting (keeping the state they end in).
    pub(crate) fn drain(&self) {
        while let Ok(line) = self.lines.try_recv() {
            self.take(&line);
        }
    }

    /// Until the car reports plain commands (at once if it does already).
    pub(crate) fn until_driving(&self) -> Result<()> {
        self.drain();
        if self.estop.get() == Some(false) {
            return Ok(());
        }
        self.next(false).map(|_| ())
    }

    /// The next report of `estop` (true) or plain commands (false) in
    /// order, its kernel time.
    pub(crate) fn next(&self, estop: bool) -> Result<i64> {
        let end = Instant::now() + WAIT;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    if let Some((e, at)) = self.take(&line)
                        && e == estop
                    {
                        return Ok(at);
                    }
                }
                Err(RecvTimeoutError::Timeout) => bail!(
                    "no {} command at the car within {WAIT:?}",
                    if estop { "e-stop" } else { "plain" }
                ),
                Err(RecvTimeoutError::Disconnected) => bail!("the car process ended"),
            }
        }
    }
}

pub(crate) fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TELEOP_PYTHON") {
        return p.into();
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/py-venv/bin/python");
    if venv.exists() {
        return venv;
    }
    "python3".into()
}

/// `n` processes that spin on a core each, at normal priority.
pub(crate) fn busy(n: usize) -> Result<Vec<Proc>> {
    (0..n)
        .map(|_| {
            let child = child(&mut Command::new("sh"))
                .args(["-c", "while :; do :; done"])
                .stdin(Stdio::null())
                .spawn()?;
            Ok(Proc { child })
        })
        .collect()
}
