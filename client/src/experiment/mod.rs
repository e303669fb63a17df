//! Experiments: many seeded sessions of one setting in parallel (`run`), one target's run
//! with its reports (`target`), results on disk and as plots (`report`), the paper's tables
//! (`tables`), which sources to pull (`selection`) and whether cells that publish what
//! they learned make later cells learn faster (`fleet`).

pub mod fleet;
pub mod report;
pub mod run;
pub mod selection;
pub mod tables;
pub mod target;
