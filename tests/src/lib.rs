//! Helpers for the two-process integration tests.
