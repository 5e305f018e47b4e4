//! The one place tests and benches find the repository's fixtures.
//!
//! The real Boreas files and the golden metric values live in `tests/data/`
//! (see `tests/data/README.md` for their sources and licence), so a fresh
//! clone runs its own test suite with nothing beside it. Include this file
//! with `#[path = "<relative>/tests/support/paths.rs"] mod paths;`.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// `tests/` of the repository: fixtures are under `fixtures().join("data/...")`.
/// Every crate sits one folder below the repository root, so the path is
/// the same from `core/`, `server/`, `store/` and `workers/`.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests")
}

/// A file below `tests/data/`, e.g. `data_file("real/ras6_polar_stationary.png")`.
pub fn data_file(rel: &str) -> PathBuf {
    let p = fixtures().join("data").join(rel);
    assert!(p.exists(), "test fixture {} is missing", p.display());
    p
}

/// The Python that has the test packages of `scripts/requirements-test.txt`
/// (`RADLAB_TEST_PYTHON`, set by `scripts/test.sh`), else `python3`.
pub fn python() -> String {
    std::env::var("RADLAB_TEST_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// Whether this is a CI run (`CI=true`): then a test whose dependency is
/// missing fails instead of skipping.
pub fn on_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true")
}

/// Says loudly that a test could not run here and why (the caller then
/// returns); under CI ([`on_ci`]) it fails the test instead.
pub fn skipped(reason: &str) {
    assert!(!on_ci(), "CI=true, so this test may not skip: {reason}");
    eprintln!("\n*** SKIPPED: {reason} ***\n");
}
