//! What the sensor and controller threads share: the lock helper, the read-timeout test
//! and the background reader thread that stops when its owner is dropped.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

/// Locks `m`, taking the value even if a thread panicked while holding it: the shared
/// values are whole readings (the newest package, pose or wrench), each written in one
/// assignment, so a poisoned lock still holds a complete one, and a reader thread's panic
/// must not take the driver down with it (its staleness check reports the dead stream).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Whether a read failed only because its timeout ran out: the reader loops poll with a
/// short timeout so they can see their stop flag, and read again.
pub(crate) fn timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

/// A background reader thread (one per sensor stream) that runs until its owner drops it.
#[derive(Debug)]
pub(crate) struct Reader {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Reader {
    /// Runs `body(running)` on a new thread; `body` polls `running()` between reads and
    /// returns once it is false.
    pub(crate) fn spawn(body: impl FnOnce(&dyn Fn() -> bool) + Send + 'static) -> Reader {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || body(&|| !flag.load(Ordering::Relaxed)));
        Reader {
            stop,
            thread: Some(thread),
        }
    }

    /// Asks the thread to stop at its next poll (dropping also waits for it).
    pub(crate) fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl Drop for Reader {
    fn drop(&mut self) {
        self.stop();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
