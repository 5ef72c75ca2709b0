//! Cross-crate tests of ntm. The tests live in `tests/`; this library is empty on purpose.
//!
//! # Layout
//! - `tests/workspace.rs`: the workspace's shape (crate dependency direction).
