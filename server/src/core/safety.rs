//! The last line: whatever ends the process, the car gets zero first.
//!
//! A panic on any thread sets the halt flag (the loop stops commanding at
//! its next tick), calls the registered [`Stopper`] to send zero to the car
//! and the arm from the panicking thread itself, and ends the process: a
//! panic is a bug, and a gateway in an unknown state must not keep driving.
//!
//! SIGINT and SIGTERM are taken by a thread of their own ([`SignalThread`]),
//! blocked in `sigwait` at real-time priority where allowed: it latches the
//! e-stop the moment the signal comes, before the runtime hears of it, so no
//! command but zero leaves after the signal.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::core::devices::Stopper;

static HALT: AtomicBool = AtomicBool::new(false);
static STOPPER: OnceLock<Stopper> = OnceLock::new();
static ESTOP: OnceLock<Stopper> = OnceLock::new();

/// Whether the process is going down after a panic.
pub fn halted() -> bool {
    HALT.load(Ordering::Relaxed)
}

/// Register the zeroing path used by the panic hook (first call wins).
pub fn register_stopper(stopper: Stopper) {
    let _ = STOPPER.set(stopper);
}

/// Register the gateway's e-stop (latch, then zero through the stopper), for
/// the signal thread (first call wins).
pub fn register_estop(estop: Stopper) {
    let _ = ESTOP.set(estop);
}

/// Latch the e-stop if a gateway runs, else send zero through the stopper.
pub fn estop_now() {
    match ESTOP.get() {
        Some(estop) => estop(),
        None => zero_now(),
    }
}

/// Send zero through the registered stopper, if any.
pub fn zero_now() {
    if let Some(stop) = STOPPER.get() {
        stop();
    }
}

/// Install the panic hook described in the module doc.
pub fn install_panic_hook() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        HALT.store(true, Ordering::SeqCst);
        zero_now();
        default(info);
        // Once more, in case the loop sent something between the two.
        std::thread::sleep(std::time::Duration::from_millis(3));
        zero_now();
        eprintln!("teleop-gateway: panic; the car and the arm were commanded to zero; exiting");
        std::process::exit(101);
    }));
}

/// The signal thread, for [`forward_to_signal_thread`] (0 before it runs).
static SIGNAL_THREAD: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The handler of SIGINT/SIGTERM on a thread that had them unblocked: hand
/// the signal to the signal thread, which has them blocked and waits for
/// them. Async-signal-safe: an atomic load and `pthread_kill` (or `_exit`).
extern "C" fn forward_to_signal_thread(sig: libc::c_int) {
    let t = SIGNAL_THREAD.load(Ordering::SeqCst);
    if t == 0 {
        // SAFETY: _exit is async-signal-safe; nothing is driven yet.
        unsafe { libc::_exit(128 + sig) };
    }
    // SAFETY: pthread_kill is async-signal-safe; `t` is the live signal thread's id.
    #[allow(clippy::useless_conversion)]
    unsafe {
        libc::pthread_kill(t as libc::pthread_t, sig);
    }
}

/// SIGINT and SIGTERM, taken by a thread of their own (see the module doc).
pub struct SignalThread {
    got: tokio::sync::watch::Receiver<bool>,
}

impl SignalThread {
    /// Block SIGINT and SIGTERM in this thread, so in every thread started
    /// after it, and start the thread that waits for them. Call it first in
    /// `main`, before any other thread exists.
    pub fn install() -> std::io::Result<Self> {
        // A thread may still take a signal with the mask lifted for the
        // length of a call (serialport's `ppoll` waits with an empty mask):
        // there, instead of the default action (the process killed, the
        // car not stopped), this handler hands it on to the signal thread.
        // SAFETY: sigaction with a zeroed struct whose handler is a valid
        // `extern "C" fn(c_int)`; both signals are ours to handle.
        unsafe {
            let mut act: libc::sigaction = std::mem::zeroed();
            act.sa_sigaction = forward_to_signal_thread as *const () as libc::sighandler_t;
            act.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut act.sa_mask);
            for sig in [libc::SIGINT, libc::SIGTERM] {
                if libc::sigaction(sig, &act, std::ptr::null_mut()) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
        }
        // SAFETY: plain libc calls on a local sigset_t, initialised by sigemptyset.
        let set = unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGINT);
            libc::sigaddset(&mut set, libc::SIGTERM);
            let rc = libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            if rc != 0 {
                return Err(std::io::Error::from_raw_os_error(rc));
            }
            set
        };
        let (tx, got) = tokio::sync::watch::channel(false);
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                // SAFETY: pthread_self has no preconditions.
                let me = unsafe { libc::pthread_self() };
                #[allow(clippy::useless_conversion)] // pthread_t is u64 on Linux, not everywhere
                SIGNAL_THREAD.store(u64::from(me), Ordering::SeqCst);
                // Above the link threads and below the loop (see docs/safety.md).
                drivers::rt::set_fifo(crate::config::SIGNAL_PRIORITY);
                loop {
                    let mut sig: libc::c_int = 0;
                    // SAFETY: sigwait reads the set and writes the signal number into `sig`.
                    let rc = unsafe { libc::sigwait(&set, &mut sig) };
                    if rc != 0 {
                        continue;
                    }
                    if ESTOP.get().is_none() {
                        // Still starting (no gateway to stop cleanly): end now,
                        // as the default action would, after zero to whatever
                        // link is already open.
                        zero_now();
                        eprintln!("teleop-gateway: signal {sig} while starting; exiting");
                        std::process::exit(128 + sig);
                    }
                    // Latch first, then anything else.
                    estop_now();
                    let _ = tx.send(true);
                }
            })?;
        Ok(Self { got })
    }

    /// Wait for the first SIGINT or SIGTERM (already latched when this returns).
    pub async fn wait(mut self) {
        let _ = self.got.wait_for(|g| *g).await;
    }
}
