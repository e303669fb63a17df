//! The scalar trait the networks are generic over (f32 for models, f64 for gradient
//! checks). It imports nothing from this crate: the per-type compiled kernels are selected
//! by the smaller traits built on it, `adam::AdamStep` and `packed::PackedForward`, so the
//! modules with kernels depend on this one and never the other way round.

use nalgebra::RealField;

/// A floating-point scalar the networks compute in.
pub trait Float: RealField + Copy + Default + std::fmt::Debug + Send + Sync + 'static {
    /// Converts a literal or statistic into this type.
    fn lit(x: f64) -> Self;
    /// Widens to f64 (for file output and checks).
    fn to_f64(self) -> f64;
    /// `true` unless NaN or ±∞.
    fn finite(self) -> bool;
    /// `self · b + c` rounded once (a fused multiply-add, in hardware where the caller's
    /// target has it, else in software: the same bits either way).
    fn fma(self, b: Self, c: Self) -> Self;
}

impl Float for f32 {
    #[inline(always)]
    fn fma(self, b: Self, c: Self) -> Self {
        self.mul_add(b, c)
    }
    #[inline]
    fn lit(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline]
    fn finite(self) -> bool {
        self.is_finite()
    }
}

impl Float for f64 {
    #[inline(always)]
    fn fma(self, b: Self, c: Self) -> Self {
        self.mul_add(b, c)
    }
    #[inline]
    fn lit(x: f64) -> Self {
        x
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn finite(self) -> bool {
        self.is_finite()
    }
}
