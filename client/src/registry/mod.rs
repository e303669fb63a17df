//! The cell's side of the registry: an HTTP client, the verified model cache, source
//! selection (nearest φ or best fit by data) and the on-disk report outbox.

pub mod cache;
pub mod client;
pub mod outbox;
pub mod select;

pub use client::{RegistryClient, RegistryError};

/// `transam <version>`: the `client_version` of reports.
pub fn client_version() -> String {
    format!("transam {}", env!("CARGO_PKG_VERSION"))
}
