//! The MBRL loop (paper §III-C) for any environment driver: random first episode(s), a
//! replay buffer, the target model retrained (warm start) after every episode, CEM-MPC at
//! every step, and a checkpoint after every episode so a killed session resumes to the
//! same result.
//!
//! Determinism: every random choice of episode `e` (initial state, random actions, planner
//! samples, training minibatches) is drawn from RNGs seeded by `(session seed, e)`, so the
//! state carried from one episode to the next is only the replay buffer, the records and
//! the model's parameters — exactly what a checkpoint stores.
//!
//! The modules: [`config`] (what determines a session), [`session`] (the loop),
//! [`objective`] (what the planner maximises), [`diagnostics`] (what each episode records
//! of the model it was planned with), [`records`] and [`checkpoint`].

mod checkpoint;
mod config;
mod diagnostics;
mod objective;
mod records;
mod session;
#[cfg(test)]
mod tests;

pub use checkpoint::fingerprint;
pub use config::{Method, SessionConfig};
pub(crate) use objective::EnvObjective;
pub use records::{EpisodeRecord, SessionResult, Timing};
pub use session::{derive_seed, run_session};
