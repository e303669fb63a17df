//! CEM model-predictive control with trajectory sampling (PETS, Chua et al. 2018), over
//! any [`transam_models::Dynamics`].
