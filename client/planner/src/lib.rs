//! Sampling model-predictive control with trajectory sampling (PETS, Chua et al. 2018),
//! over any [`transam_models::Dynamics`]: CEM (the default), iCEM or MPPI
//! ([`Optimizer`]).
//!
//! [`CemPlanner::act`] optimises a sequence of `horizon` actions by the cross-entropy method
//! (or the optimiser configured) and returns the first one; the MBRL loop applies it, observes the next state, and calls
//! `act` again (receding horizon). The planner is a re-implementation of mbrl-lib's
//! `CEMOptimizer` + `TrajectoryOptimizer` (the reference PETS code, docs/reference.md
//! "Hyper-parameters"), with these
//! semantics, chosen to match it:
//!
//! - **Distribution.** A diagonal Gaussian over the `horizon × action_dim` sequence. The
//!   mean starts at the bounds' midpoint (after [`CemPlanner::reset`]) or at the previous
//!   step's plan shifted by one step, its last step filled with the midpoint (warm start).
//!   The variance starts at `(high − low)² / 16` on every `act`.
//! - **Sampling.** Each coordinate is `mean + σ·z` with `z` a standard normal truncated to
//!   `|z| < 2` by rejection (exact truncation; mbrl-lib's `truncated_normal_` takes the first
//!   of four draws inside ±2 and so is truncated except with probability ≈ 4·10⁻⁶). As in
//!   mbrl-lib and the original PETS code, σ² is first capped at
//!   `min(((mean − low)/2)², ((high − mean)/2)²)`, so that ±2σ stays inside the bounds; the
//!   sample is then clipped to `[low, high]` as well, which only guards against rounding.
//! - **Evaluation.** Each of the `samples` sequences is propagated by `particles` particles
//!   from the current state; for every horizon step the planner makes exactly ONE batched
//!   [`Dynamics::predict`] over all `samples × particles` rows (so a TRANS-AM model
//!   evaluates its K+1 ensembles in one pass) and one batched reward call. The return of a
//!   sequence is the sum of rewards over the horizon, averaged over its particles. A
//!   sequence with any non-finite predicted next state or reward (or a sum that overflows)
//!   ranks as −∞; mbrl-lib instead maps NaN returns to −1e-10, which can rank a diverged
//!   rollout above every finite negative return. If every sequence is non-finite the
//!   model is unusable and `act` fails with [`PlannerError::NoFiniteReturn`].
//! - **Trajectory sampling.** With an ensemble (`ensemble_size() > 1`), each row names the
//!   member that propagates it: [`Propagation::Ts1`] draws a member uniformly for every row
//!   at every horizon step; [`Propagation::TsInf`] draws one per row at the start of each CEM
//!   iteration and keeps it for the whole horizon. A single-member model gets an empty
//!   `members` slice.
//! - **Termination.** An [`Objective`] may say which predicted transitions end the
//!   episode and what ending there costs (mbrl-lib's `termination_fn`; for the drivers,
//!   `Environment::termination_batch`): a row that ends adds that charge to its return
//!   and nothing after it, and its state is frozen for the rest of the horizon. A row
//!   whose prediction is non-finite ends too, at −∞. A plain reward closure never ends a
//!   row.
//! - **Update.** The `elites` best sequences give the elite mean and (biased, population)
//!   variance; with momentum `alpha` the new parameters are
//!   `alpha · old + (1 − alpha) · elite` — mbrl-lib's `alpha` (default 0.1: the elites
//!   dominate).
//! - **Result.** After `iterations` updates the first action of the CEM mean is returned.
//!   This is mbrl-lib with `return_mean_elites=True` (what its PETS configuration and the
//!   timing anchor use): that flag returns the final momentum-blended mean, not the
//!   best single sample. The whole mean sequence is what the next `act` warm-starts from.
//!
//! **iCEM** ([`IcemConfig`]; Pinneri et al. 2020, as mbrl-lib's `ICEMOptimizer`) differs
//! from the CEM above in: samples `mean + σ·ε` with ε colored noise, power spectrum
//! 1/f^β over the horizon per action dimension (no variance cap, only clipping); the
//! population decays to `ceil(population / decay^i)` fresh sequences in iteration i;
//! a random `keep_elite_frac` of the last iteration's elites joins the next iteration's
//! population (in the first iteration of an `act`, the previous `act`'s elites shifted
//! by one step, their new last step drawn around the mean), and the last iteration
//! evaluates the mean itself; elites are `ceil(elite_ratio · population)`.
//!
//! **MPPI** ([`MppiConfig`], as mbrl-lib's `MPPIOptimizer`): no elites; each of
//! `iterations` refinements samples sequences whose step h is `beta · (mean_h + σ·z) +
//! (1 − beta) · step h−1` (step −1: the action the last `act` returned), z truncated
//! normal, σ = `sigma` capped towards the bounds, and sets the mean to the average of
//! the population weighted by `exp(gamma · (return − best return))`. Its warm start
//! repeats the last step instead of the midpoint.
//!
//! Every optimiser rolls its population out by the same batched path (so the
//! trajectory sampling, the termination and the non-finite rules above hold for all),
//! returns the first action of its final mean, and is deterministic given the seed.
//!
//! `act` allocates nothing once its buffers have grown on the first call (all scratch lives
//! in the planner); a counting-allocator test checks this for every optimiser.

mod config;
mod kernels;
mod objective;
mod planner;

pub use config::{CemConfig, IcemConfig, MppiConfig, Optimizer, PlannerError, Propagation};
pub use objective::{Objective, Terminating};
pub use planner::CemPlanner;
