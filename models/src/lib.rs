//! The TRANS-AM learning core (paper §III): batched dynamics models, MLP ensembles,
//! the aggregated target model, the safetensors model format (sources and aggregates), and
//! loading an aggregate with its parents.
//!
//! Pure computation: no network, no async, no simulator.

pub mod adam;
pub mod data;
pub mod dynamics;
pub mod ensemble;
pub mod error;
pub mod float;
pub mod format;
pub mod linalg;
pub mod lineage;
pub mod mlp;
pub mod packed;
pub mod params;
pub mod transam;

pub use dynamics::Dynamics;
pub use error::ModelError;
