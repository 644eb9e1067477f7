//! The last line: whatever ends the process, the car gets zero first.
//!
//! A panic on any thread sets the halt flag (the loop stops commanding at
//! its next tick), calls the registered [`Stopper`] to send zero to the car
//! and the arm from the panicking thread itself, and ends the process: a
//! panic is a bug, and a gateway in an unknown state must not keep driving.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::devices::Stopper;

static HALT: AtomicBool = AtomicBool::new(false);
static STOPPER: OnceLock<Stopper> = OnceLock::new();

/// Whether the process is going down after a panic.
pub fn halted() -> bool {
    HALT.load(Ordering::Relaxed)
}

/// Register the zeroing path used by the panic hook (first call wins).
pub fn register_stopper(stopper: Stopper) {
    let _ = STOPPER.set(stopper);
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
