//! Repeatability evaluation.

mod repeatability;

pub use repeatability::relative_repeatability;
