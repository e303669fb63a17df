//! Errors of the learning core.

use thiserror::Error;

/// What went wrong in a model computation. Every variant names the quantities involved so
/// that a caller can tell the user which input to fix.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    /// Two things that must agree in size do not.
    #[error("dimension mismatch: {what} is {got} but {expected_from} needs {expected}")]
    DimMismatch {
        what: String,
        got: usize,
        expected_from: String,
        expected: usize,
    },
    /// A NaN or infinity where only finite numbers are allowed.
    #[error("non-finite value in {what} (at index {index})")]
    NonFinite { what: String, index: usize },
    /// A configuration value is out of its allowed range.
    #[error("invalid {field}: {reason}")]
    InvalidConfig { field: String, reason: String },
}

impl ModelError {
    /// Shorthand for [`ModelError::DimMismatch`].
    pub fn dim(
        what: impl Into<String>,
        got: usize,
        expected_from: impl Into<String>,
        expected: usize,
    ) -> Self {
        ModelError::DimMismatch {
            what: what.into(),
            got,
            expected_from: expected_from.into(),
            expected,
        }
    }

    /// [`ModelError::dim`] unless `got == expected`. `what` and `expected_from` become
    /// strings only on a mismatch: pass literals, not `format!`s, on a hot path.
    pub fn check_dim(
        what: impl Into<String>,
        got: usize,
        expected_from: impl Into<String>,
        expected: usize,
    ) -> Result<(), ModelError> {
        if got == expected {
            Ok(())
        } else {
            Err(ModelError::dim(what, got, expected_from, expected))
        }
    }

    /// The number of rows of a row-major buffer of `len` values in rows `width` wide
    /// (`width_name`: "state dim"); [`ModelError::dim`] when `len` is no whole number of
    /// rows or `width` is 0.
    pub fn whole_rows(
        what: &str,
        len: usize,
        width_name: &str,
        width: usize,
    ) -> Result<usize, ModelError> {
        if width == 0 || !len.is_multiple_of(width) {
            return Err(ModelError::dim(
                what,
                len,
                format!("a multiple of {width_name}"),
                width,
            ));
        }
        Ok(len / width)
    }

    /// [`ModelError::dim`] unless a row-major buffer of `len` values is `rows` rows
    /// `width` wide (`width_name`: "action dim", "output width"). Allocates only on a
    /// mismatch.
    pub fn check_rows(
        what: &str,
        len: usize,
        rows: usize,
        width_name: &str,
        width: usize,
    ) -> Result<(), ModelError> {
        let expected = rows * width;
        if len == expected {
            return Ok(());
        }
        let expected_from = format!("{rows} rows × {width_name} {width}");
        Err(ModelError::dim(what, len, expected_from, expected))
    }

    /// Returns an error naming the first non-finite entry of `values`, if any.
    pub fn check_finite(what: &str, values: &[f32]) -> Result<(), ModelError> {
        match first_non_finite(values) {
            Some(index) => Err(ModelError::NonFinite {
                what: what.to_string(),
                index,
            }),
            None => Ok(()),
        }
    }
}

/// The index of the first NaN or infinity in `values`. The common case — all finite — is
/// one pass without an early exit, which vectorises (the planner checks every batch it
/// predicts, ≈ 1 % of an act() as a scalar search); the position is searched only then.
pub fn first_non_finite(values: &[f32]) -> Option<usize> {
    if values.iter().fold(true, |all, v| all & v.is_finite()) {
        return None;
    }
    values.iter().position(|v| !v.is_finite())
}
