//! The built-in soft-robot peg-in-hole simulator on Box2D (paper §IV-A, SPEC §4).
