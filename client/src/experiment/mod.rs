//! Experiments: many seeded sessions of one setting in parallel (`run`), their results on
//! disk and as plots (`report`), and the paper's tables (`tables`).

pub mod report;
pub mod run;
pub mod tables;
