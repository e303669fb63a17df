//! The TRANS-AM model registry.
