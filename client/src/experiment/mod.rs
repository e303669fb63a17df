//! Experiments: many seeded sessions of one setting in parallel (`run`), one target's run
//! with its reports (`target`), results on disk and as plots (`report`), the paper's tables
//! (`tables`) and which sources to pull (`selection`).

pub mod report;
pub mod run;
pub mod selection;
pub mod tables;
pub mod target;
