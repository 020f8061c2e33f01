//! Manifest checks live in `tests/manifests.rs`; this crate has no code of its own.
