//! The end-to-end tests of radlab, one test binary of `radlab-server` (one
//! link of the whole tree instead of one per file): every `tests/*.rs` file
//! is a module of it, so a test's name is `<file>::<test>` (`cargo test -p
//! radlab-server --test e2e -- exports::`). The helpers of `common/` and
//! `support/` are declared here once. A new test file is declared here;
//! `every_test_file_is_a_module` fails until it is.

mod common;
// The WebDriver helpers of the two browser test files.
#[path = "support/browser.rs"]
mod browser_support;

mod api;
mod api_contract;
mod auth;
mod browser;
mod browser_editor;
mod cli;
mod detections;
mod doppler;
mod encoding;
mod evaluation;
mod export_mcap;
mod exports;
mod faults;
mod hardening;
mod ingest;
mod mcap;
mod pyboreas;
mod python_client;
mod queue;
mod review;
mod review_queue;
mod scale_out;
mod schemathesis;
mod stage_configs;

#[path = "support/modules.rs"]
mod modules;

#[test]
fn every_test_file_is_a_module() {
    modules::check_every_file_is_declared("../tests", include_str!("main.rs"));
}
