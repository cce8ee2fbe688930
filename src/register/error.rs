//! The one error type of the registration module.

use thiserror::Error;

/// Why a registration step refused its input; each variant names the field and the limit.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RegisterError {
    #[error("{field}: {got} {what}, at least {needed} needed")]
    TooFew {
        field: &'static str,
        what: &'static str,
        got: usize,
        needed: usize,
    },
    #[error("{field}: {got} entries, expected {expected} (one per {per})")]
    LengthMismatch {
        field: &'static str,
        got: usize,
        expected: usize,
        per: &'static str,
    },
    #[error("{field}: {detail}")]
    Mismatch { field: &'static str, detail: String },
    #[error("{field}: {value} out of range, must be {limit}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        limit: &'static str,
    },
}

/// Fails unless `got >= needed`.
pub(super) fn at_least(
    field: &'static str,
    what: &'static str,
    got: usize,
    needed: usize,
) -> Result<(), RegisterError> {
    if got < needed {
        return Err(RegisterError::TooFew {
            field,
            what,
            got,
            needed,
        });
    }
    Ok(())
}

/// Fails unless `got == expected`.
pub(super) fn same_len(
    field: &'static str,
    got: usize,
    expected: usize,
    per: &'static str,
) -> Result<(), RegisterError> {
    if got != expected {
        return Err(RegisterError::LengthMismatch {
            field,
            got,
            expected,
            per,
        });
    }
    Ok(())
}

/// Fails unless `value` is finite and strictly positive.
pub(super) fn positive(field: &'static str, value: f64) -> Result<(), RegisterError> {
    if !(value.is_finite() && value > 0.0) {
        return Err(RegisterError::OutOfRange {
            field,
            value,
            limit: "finite and > 0",
        });
    }
    Ok(())
}
