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

/// `Float` for a primitive float: `fma` and `finite` are its inherent `mul_add` and
/// `is_finite` (the same code for f32 and f64), `lit` and `to_f64` the conversions given.
macro_rules! primitive_float {
    ($t:ty, lit: |$x:ident| $lit:expr, to_f64: |$v:ident| $wide:expr) => {
        impl Float for $t {
            #[inline(always)]
            fn fma(self, b: Self, c: Self) -> Self {
                self.mul_add(b, c)
            }
            #[inline]
            fn lit($x: f64) -> Self {
                $lit
            }
            #[inline]
            fn to_f64(self) -> f64 {
                let $v = self;
                $wide
            }
            #[inline]
            fn finite(self) -> bool {
                self.is_finite()
            }
        }
    };
}

primitive_float!(f32, lit: |x| x as f32, to_f64: |v| f64::from(v));
primitive_float!(f64, lit: |x| x, to_f64: |v| v);
