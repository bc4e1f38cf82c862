//! Placeholder.
#![warn(missing_docs)]
