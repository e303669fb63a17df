//! Row-major matrix products on flat slices, and the scalar trait the networks are generic
//! over (f32 for models, f64 for gradient checks).
//!
//! The products go through nalgebra's strided views, which call `matrixmultiply`'s
//! runtime-dispatched (AVX2/FMA/AVX-512) kernels; strides express the transposes, so no
//! operand is ever copied. Training uses them; inference runs on weights packed once after
//! each training ([`crate::packed`], same bits), except products with a side ≤ 5.
//! `docs/performance.md` has the measurements behind both choices.

use nalgebra::{DMatrixView, DMatrixViewMut, RealField};

use crate::adam::StepConsts;
use crate::packed::{self, Kernel, PackedDense};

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
    /// [`crate::adam::update`] on the widest copy this CPU has (f32 has an AVX-512 one).
    fn adam_update(
        params: &mut [Self],
        grads: &[Self],
        m: &mut [Self],
        v: &mut [Self],
        k: &StepConsts<Self>,
    ) -> bool;
    /// Runs a packed dense layer on `kernel` ([`crate::packed`]; f32 has an AVX-512 copy).
    fn packed_forward(
        kernel: Kernel,
        layer: &PackedDense<Self>,
        x: &[Self],
        out: &mut [Self],
        relu: bool,
    );
}

impl Float for f32 {
    fn adam_update(
        params: &mut [f32],
        grads: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        k: &StepConsts<f32>,
    ) -> bool {
        packed::f32_adam_update(params, grads, m, v, k)
    }
    fn packed_forward(k: Kernel, l: &PackedDense<f32>, x: &[f32], out: &mut [f32], relu: bool) {
        packed::f32_forward(k, l, x, out, relu);
    }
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
    fn adam_update(
        params: &mut [f64],
        grads: &[f64],
        m: &mut [f64],
        v: &mut [f64],
        k: &StepConsts<f64>,
    ) -> bool {
        crate::adam::update(params, grads, m, v, k)
    }
    fn packed_forward(k: Kernel, l: &PackedDense<f64>, x: &[f64], out: &mut [f64], relu: bool) {
        packed::generic_forward(k, l, x, out, relu);
    }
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

/// nalgebra hands products with a side ≤ 5 to its own strided gemv fallback, which
/// mis-indexes strided views (it panics on them); such small products take a plain loop here.
#[inline]
pub(crate) fn is_small(m: usize, k: usize, n: usize) -> bool {
    m <= 5 || k <= 5 || n <= 5
}

/// `beta · x`, reading `x` only when `beta ≠ 0` (BLAS convention: `c` may hold garbage).
#[inline]
fn scaled<T: Float>(beta: T, x: T) -> T {
    if beta == T::zero() {
        T::zero()
    } else {
        beta * x
    }
}

/// `c (m×n) = a (m×k) · b (n×k)ᵀ + beta · c` — a dense layer's forward pass `X Wᵀ`.
pub fn gemm_nt<T: Float>(c: &mut [T], a: &[T], b: &[T], m: usize, k: usize, n: usize, beta: T) {
    gemm_strided(c, (a, k, 1), (b, 1, k), (m, k, n), beta);
}

/// `c (m×n) = a (k×m)ᵀ · b (k×n) + beta · c` — a weight gradient `dZᵀ X`.
pub fn gemm_tn<T: Float>(c: &mut [T], a: &[T], b: &[T], m: usize, k: usize, n: usize, beta: T) {
    gemm_strided(c, (a, 1, m), (b, n, 1), (m, k, n), beta);
}

/// `c (m×n) = a (m×k) · b (k×n) + beta · c` — an input gradient `dZ W`.
pub fn gemm_nn<T: Float>(c: &mut [T], a: &[T], b: &[T], m: usize, k: usize, n: usize, beta: T) {
    gemm_strided(c, (a, k, 1), (b, n, 1), (m, k, n), beta);
}

/// `c (m×n, row-major) = A (m×k) · B (k×n) + beta · c`, where A and B are read through
/// (row stride, column stride): element (i, p) of A is `a.0[i · a.1 + p · a.2]`. The three
/// layouts above are this with their strides.
fn gemm_strided<T: Float>(
    c: &mut [T],
    a: (&[T], usize, usize),
    b: (&[T], usize, usize),
    (m, k, n): (usize, usize, usize),
    beta: T,
) {
    let ((a, a_row, a_col), (b, b_row, b_col)) = (a, b);
    if is_small(m, k, n) {
        for i in 0..m {
            for j in 0..n {
                let dot = (0..k).fold(T::zero(), |s, p| {
                    s + a[i * a_row + p * a_col] * b[p * b_row + j * b_col]
                });
                c[i * n + j] = scaled(beta, c[i * n + j]) + dot;
            }
        }
        return;
    }
    let a = DMatrixView::from_slice_with_strides(&a[..m * k], m, k, a_row, a_col);
    let b = DMatrixView::from_slice_with_strides(&b[..k * n], k, n, b_row, b_col);
    let mut c = DMatrixViewMut::from_slice_with_strides_mut(&mut c[..m * n], m, n, n, 1);
    c.gemm(T::one(), &a, &b, beta);
}

/// Grows `v` to at least `len` entries (never shrinks, so steady-state calls don't allocate).
#[inline]
pub fn ensure_len<T: Copy + Default>(v: &mut Vec<T>, len: usize) {
    if v.len() < len {
        v.resize(len, T::default());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        // a: m×k, b: k×n, both row-major.
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn transpose(x: &[f64], r: usize, c: usize) -> Vec<f64> {
        let mut t = vec![0.0; r * c];
        for i in 0..r {
            for j in 0..c {
                t[j * r + i] = x[i * c + j];
            }
        }
        t
    }

    #[test]
    fn products_match_naive_for_all_transposes() {
        for (m, k, n) in [(7, 9, 8), (3, 9, 8), (7, 2, 8), (7, 9, 1)] {
            check_products(m, k, n);
        }
    }

    fn check_products(m: usize, k: usize, n: usize) {
        let a: Vec<f64> = (0..m * k).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..k * n).map(|i| (i as f64 * 0.11).cos()).collect();
        let want = naive(&a, &b, m, k, n);

        let mut c = vec![1.0; m * n];
        gemm_nn(&mut c, &a, &b, m, k, n, 0.0);
        for (x, y) in c.iter().zip(&want) {
            assert!((x - y).abs() < 1e-12);
        }

        let bt = transpose(&b, k, n); // n×k
        let mut c = vec![1.0; m * n];
        gemm_nt(&mut c, &a, &bt, m, k, n, 1.0);
        for (x, y) in c.iter().zip(&want) {
            assert!((x - (y + 1.0)).abs() < 1e-12);
        }

        let at = transpose(&a, m, k); // k×m
        let mut c = vec![0.0; m * n];
        gemm_tn(&mut c, &at, &b, m, k, n, 0.0);
        for (x, y) in c.iter().zip(&want) {
            assert!((x - y).abs() < 1e-12);
        }
    }
}
