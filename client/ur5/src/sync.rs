//! The one lock helper of the sensor and controller threads.

use std::sync::{Mutex, MutexGuard};

/// Locks `m`, taking the value even if a thread panicked while holding it: the shared
/// values are whole readings (the newest package, pose or wrench), each written in one
/// assignment, so a poisoned lock still holds a complete one, and a reader thread's panic
/// must not take the driver down with it (its staleness check reports the dead stream).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
