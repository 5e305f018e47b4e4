//! The integration tests of radlab-store, one test binary: every
//! `tests/*.rs` file is a module of it, so a test's name is
//! `<file>::<test>` (`cargo test -p radlab-store --test integration --
//! schema_backends::`). A new test file is declared here;
//! `every_test_file_is_a_module` fails until it is.
//!
//! Property-test failures are kept in `store/proptest-regressions/<file>.txt`
//! (proptest places them beside the folder holding this `main.rs`).

mod review;
mod schema;
mod schema_backends;

#[path = "../../tests/support/modules.rs"]
mod modules;

#[test]
fn every_test_file_is_a_module() {
    modules::check_every_file_is_declared("tests", include_str!("main.rs"));
}
