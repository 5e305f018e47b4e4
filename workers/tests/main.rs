//! The integration tests of radlab-workers, one test binary: every
//! `tests/*.rs` file is a module of it, so a test's name is
//! `<file>::<test>` (`cargo test -p radlab-workers --test integration --
//! fuzz_corpus::`). A new test file is declared here;
//! `every_test_file_is_a_module` fails until it is.

mod fuzz_corpus;
mod module_graph;
mod pipeline;

#[path = "../../tests/support/modules.rs"]
mod modules;

#[test]
fn every_test_file_is_a_module() {
    modules::check_every_file_is_declared("tests", include_str!("main.rs"));
}
