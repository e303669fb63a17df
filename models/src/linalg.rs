//! Row-major matrix products on flat slices, generic over [`Float`].
//!
//! The products go through nalgebra's strided views, which call `matrixmultiply`'s
//! runtime-dispatched (AVX2/FMA/AVX-512) kernels; strides express the transposes, so no
//! operand is ever copied. Training uses them; inference runs on weights packed once after
//! each training (the `packed` module, same bits), except products with a side ≤ 5.
//! `docs/performance.md` has the measurements behind both choices.

use nalgebra::{DMatrixView, DMatrixViewMut};

use crate::float::Float;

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
