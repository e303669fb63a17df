//! The registry's HTTP contract as Rust types: what `transam-registry` serves and what the
//! `transam` cell client sends and reads, with the rules both sides apply (scopes,
//! methods, success horizons). No I/O, no framework: the client links this crate and never
//! the server. The OpenAPI schemas are behind the `openapi` feature, which the server
//! turns on.

pub mod auth;
pub mod integer;
pub mod models;
pub mod runs;
