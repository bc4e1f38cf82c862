//! Integration tests: smac.
