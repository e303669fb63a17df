//! Test support shared by the workspace's integration tests — one copy of what each test
//! crate used to carry its own of.
//!
//! | module | holds | feature |
//! |---|---|---|
//! | [`session`] | the tiny MBRL session settings (`TINY`, `TINY_E2E`) | — |
//! | `dynamics` | `MemberFn`: a `Dynamics` from a closure over members, optionally recording its calls | `models` |
//! | `ensemble` | a random but valid ensemble, the small training configuration | `models` |
//! | [`process`] | the output of a program that must succeed (`ok`) or fail (`failed`) | — |
//! | `raw` | a safetensors file joined and split byte for byte | — |
//! | `postgres` | a throw-away PostgreSQL cluster; `TRANSAM_TEST_DATABASE=postgres` puts every `Server` on it | `registry` |
//! | `registry` | the registry in-process on loopback: async `TestRegistry`, blocking `Registry` | `registry` (`cli` adds the client side) |
//! | `s3` | moto's S3 server once per process, a bucket per test, a proxy a test can cut; `TRANSAM_TEST_BLOB_STORE=s3` puts the registry's blobs there | `registry` |
//! | `requests` | the requests the registry tests send most: run and episode bodies, `TestRegistry::{create_run, add_episodes, complete_run, post_token}`; for a plain client (replicas, nginx): a model upload, a GET with a token, requests sent at once, and the download, range and problem checks | `registry` |
//! | `ur5` | the controller emulator on ephemeral ports and a cell configuration for it | `ur5` |
//!
//! Features keep what a test crate builds to what it uses: `transam-models`' tests take
//! `models` and never build the server or the client; the server's take `registry` (and
//! `models`); the client's `ur5`; the end-to-end crate `cli`. `cli` is `registry` plus
//! the `transam` crate: `Registry::client` and `session::session_args`.
//!
//! **Integration tests only.** Use this crate as a dev-dependency of `tests/*.rs` files,
//! never from a crate's unit tests (`#[cfg(test)]` in `src/`): it depends on the crates it
//! supports, so inside their unit tests it would link a second copy of the crate under
//! test, whose types do not match the test's.
//!
//! **Two tiny sessions.** The client's CLI tests and the end-to-end tests ran different
//! tiny settings (10 vs 8 elites, 2 vs 3 training epochs, horizon 3 vs 2). Both are kept,
//! each for the suite that ran it, so every test runs exactly the sessions it ran before
//! (see [`session`]); the end-to-end demo test's settings as a value are parsed from
//! `session::TINY_E2E` rather than written out a third time.

// Test support: a failure here is the test's failure, so panicking with a message is right.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[cfg(feature = "models")]
pub mod dynamics;
#[cfg(feature = "models")]
pub mod ensemble;
#[cfg(feature = "registry")]
pub mod postgres;
pub mod process;
pub mod raw;
#[cfg(feature = "registry")]
pub mod registry;
#[cfg(feature = "registry")]
pub mod requests;
#[cfg(feature = "registry")]
pub mod s3;
pub mod session;
#[cfg(feature = "ur5")]
pub mod ur5;
