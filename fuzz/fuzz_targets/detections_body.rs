#![no_main]
// The harness is radlab_core::fuzzing::detections_body; radlab_fuzz::run adds the
// allocation bound.
libfuzzer_sys::fuzz_target!(|data: &[u8]| radlab_fuzz::run("detections_body", data));
