//! A single-slot mailbox: the writer overwrites, the I/O thread takes; neither waits on I/O.

use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

/// One value, overwritten by `put`, taken by `take_timeout`.
#[derive(Debug, Default)]
pub(crate) struct Slot<T> {
    value: Mutex<Option<T>>,
    ready: Condvar,
}

impl<T> Slot<T> {
    pub(crate) fn new() -> Self {
        Self {
            value: Mutex::new(None),
            ready: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Option<T>> {
        // A panicking holder cannot leave an Option half-written.
        self.value.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Replace the value (an unsent older one is dropped: only the newest matters).
    pub(crate) fn put(&self, v: T) {
        *self.lock() = Some(v);
        self.ready.notify_one();
    }

    /// Wake a waiting taker without a value (to make it notice a stop flag).
    pub(crate) fn wake(&self) {
        self.ready.notify_all();
    }

    /// Drop any pending value.
    pub(crate) fn clear(&self) {
        *self.lock() = None;
    }

    /// Take the value, waiting up to `timeout` for one.
    pub(crate) fn take_timeout(&self, timeout: Duration) -> Option<T> {
        let guard = self.lock();
        let (mut guard, _) = self
            .ready
            .wait_timeout_while(guard, timeout, |v| v.is_none())
            .unwrap_or_else(PoisonError::into_inner);
        guard.take()
    }
}

/// Lock a mutex, ignoring poisoning (the data are plain values, valid at every write).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// An adapter thread's ending: the handle asks it to stop, the thread says
/// when its last words are out, and the handle waits for that, bounded.
#[derive(Debug, Default)]
pub(crate) struct Closing {
    requested: std::sync::atomic::AtomicBool,
    done: Mutex<bool>,
    done_cv: Condvar,
}

impl Closing {
    /// Whether the handle asked the thread to stop.
    pub(crate) fn requested(&self) -> bool {
        self.requested.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// The thread's last words are out; it is about to return.
    pub(crate) fn done(&self) {
        *lock(&self.done) = true;
        self.done_cv.notify_all();
    }

    /// Ask `thread` to stop, wait up to `wait` for its last words, then join
    /// it (a thread that did not finish in time is left to end by itself).
    /// Later calls return at once.
    pub(crate) fn shutdown(
        &self,
        thread: &Mutex<Option<std::thread::JoinHandle<()>>>,
        wait: Duration,
    ) {
        self.requested
            .store(true, std::sync::atomic::Ordering::SeqCst);
        let Some(t) = lock(thread).take() else {
            return;
        };
        t.thread().unpark();
        let done = lock(&self.done);
        let (done, _) = self
            .done_cv
            .wait_timeout_while(done, wait, |d| !*d)
            .unwrap_or_else(PoisonError::into_inner);
        if *done {
            drop(done);
            // The thread never panics on data; a panic here is a bug already reported.
            let _ = t.join();
        }
    }
}
