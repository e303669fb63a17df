//! The cell's side of the registry: an HTTP client, the verified model cache, push,
//! pull with source selection (nearest φ or best fit by data), reporting runs through
//! the on-disk outbox, and publishing what the runs learned.

pub mod cache;
pub mod client;
pub mod outbox;
pub mod publish;
pub mod pull;
pub mod push;
pub mod report;
pub mod select;

pub use client::{RegistryClient, RegistryError};

/// `transam <version>`: the `client_version` of reports.
pub fn client_version() -> String {
    format!("transam {}", env!("CARGO_PKG_VERSION"))
}
