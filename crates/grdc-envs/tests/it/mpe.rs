//! Integration tests: mpe.
