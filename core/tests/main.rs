//! The integration tests of radlab-core, one test binary (one link instead
//! of one per file): every `tests/*.rs` file is a module of it, so a test's
//! name is `<file>::<test>` (`cargo test -p radlab-core --test integration
//! -- real_data::`). A new test file is declared here; `every_test_file_is_a_module`
//! fails until it is.
//!
//! Property-test failures are kept in `core/proptest-regressions/<file>.txt`
//! (proptest places them beside the folder holding this `main.rs`).

#[path = "../../tests/support/paths.rs"]
mod paths;

mod annotate_interp;
mod doc_links;
mod doppler;
mod fuzz_corpus;
mod golden_metrics;
mod lidar_stages;
mod radar_tracking;
mod real_data;
mod review_queue;
mod sim_lidar;
mod sim_radar;
mod sim_smoke;
mod sim_weather;
mod sim_world;
mod trajectory_transfer;

#[path = "../../tests/support/modules.rs"]
mod modules;

#[test]
fn every_test_file_is_a_module() {
    modules::check_every_file_is_declared("tests", include_str!("main.rs"));
}
