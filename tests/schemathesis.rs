//! schemathesis against the server's own `openapi.json`: a bounded,
//! seeded run of `scripts/schemathesis.sh` over this build's `radlab`
//! binary (a fresh database with one simulated drive, an admin token). It
//! fails with schemathesis' report when any generated request gets a 5xx,
//! a status the document does not list, an undocumented content type or a
//! body that does not match its schema.
//!
//! Needs the Python of `scripts/requirements-test.txt` (`schemathesis`):
//! `RADLAB_TEST_PYTHON`, set by `scripts/test.sh`. Without that variable the
//! test runs with `python3` when it has schemathesis, and otherwise says
//! loudly that it skipped. `RADLAB_SCHEMATHESIS_EXAMPLES` and
//! `RADLAB_SCHEMATHESIS_SEED` change the run (see the script).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::common::paths;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("repository root")
}

fn python_with_schemathesis() -> Option<String> {
    if std::env::var_os("RADLAB_TEST_PYTHON").is_some() {
        // Set (scripts/test.sh, CI): the test must run; a missing package
        // fails in the script with its own message.
        return Some(paths::python());
    }
    let ok = Command::new("python3")
        .args(["-c", "import schemathesis"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return Some("python3".into());
    }
    paths::skipped(
        "tests/schemathesis.rs: RADLAB_TEST_PYTHON is unset and python3 has no \
         schemathesis. Run scripts/test.sh, or set RADLAB_TEST_PYTHON to a Python with \
         `pip install -r scripts/requirements-test.txt`.",
    );
    None
}

#[test]
fn schemathesis_finds_no_server_error_and_no_undocumented_answer() {
    let Some(python) = python_with_schemathesis() else {
        return;
    };
    let start = Instant::now();
    let out = Command::new("bash")
        .arg(repo().join("scripts/schemathesis.sh"))
        .env("RADLAB_BIN", env!("CARGO_BIN_EXE_radlab"))
        .env("RADLAB_TEST_PYTHON", &python)
        .output()
        .expect("run scripts/schemathesis.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "scripts/schemathesis.sh failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    // The run really tested the operations (not, say, an empty document).
    let tested = stdout
        .lines()
        .find_map(|l| l.trim().strip_prefix("Tested: "))
        .and_then(|n| n.trim().parse::<usize>().ok())
        .unwrap_or_else(|| panic!("no `Tested: N` in schemathesis' summary:\n{stdout}"));
    assert!(
        tested >= 60,
        "schemathesis tested {tested} operations:\n{stdout}"
    );
    eprintln!(
        "schemathesis: {tested} operations, {} s; {}",
        start.elapsed().as_secs(),
        stdout
            .lines()
            .find(|l| l.trim_start().starts_with(|c: char| c.is_ascii_digit())
                && l.contains(" generated"))
            .unwrap_or("")
            .trim()
    );
}
