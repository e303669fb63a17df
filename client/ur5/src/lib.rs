//! The UR5 bridge environment driver (paper §V, SPEC §6).
