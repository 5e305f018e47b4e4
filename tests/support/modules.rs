//! Each crate's integration tests are one binary whose root (`tests/main.rs`)
//! declares every test file as a module; cargo no longer finds test files on
//! its own (`autotests = false`), so this check stops a new file from being
//! silently left out. Included with `#[path]` by each `tests/main.rs`.

use std::path::Path;

/// Panics naming every `*.rs` file directly in `dir` (relative to the
/// including crate's manifest folder; other than `main.rs`) that `main_rs`,
/// the text of the binary's root, does not declare as `mod <file>;`.
pub fn check_every_file_is_declared(dir: &str, main_rs: &str) {
    let dir = &Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let declared = |name: &str| main_rs.lines().any(|l| l.trim() == format!("mod {name};"));
    let mut missing: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "rs"))
        .filter_map(|p| p.file_stem().and_then(|s| s.to_str()).map(String::from))
        .filter(|stem| stem != "main" && !declared(stem))
        .collect();
    missing.sort();
    assert!(
        missing.is_empty(),
        "test files not declared in {}/main.rs (add `mod <file>;`): {missing:?}",
        dir.display()
    );
}
