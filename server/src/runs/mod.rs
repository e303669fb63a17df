//! Transfer runs: the reports cells send while and after learning a target instance.
//! Created with their sources (by digest, in θ_agg row order), appended episode by
//! episode, completed with θ_agg; a completed run is immutable.
//!
//! One concern a file: `validate` holds the rules of a run's fields, `selection` the
//! checks of a reported source selection, `store` the three writes (create, append an
//! episode, complete), `query` the reads (one run, the listing, the targets that have
//! runs), `transfer` how a model did as the source of runs (its page's transfer memory). The wire types live in `transam-registry-api` and are re-exported here.

mod query;
mod selection;
mod store;
mod transfer;
mod validate;

pub use query::{RunFilter, TargetRuns, get, list, targets};
pub use store::{append_episode, complete, create};
pub use transam_registry_api::runs::{
    CompleteRun, CreateRun, Episode, Instance, MAX_SELECTION_CANDIDATES, METHODS, RankedCandidate,
    RunPage, RunRecord, RunSelection, RunSource, SELECTION_METHODS, SUCCESS_HORIZONS,
    SelectionCandidate, SourceSelection, first_success, success_up_to,
};
pub use transfer::{MAX_USES, ScratchAtTarget, SourceUse, uses_of};
