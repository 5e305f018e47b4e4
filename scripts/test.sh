#!/usr/bin/env bash
# Runs every test of radlab. Installs the system test dependencies it needs
# (Debian's chromium and chromium-driver, for the browser test, and mold, the
# linker) when missing. Prints the wall time of each phase (`phase NAME: N s`).
set -euo pipefail
cd "$(dirname "$0")/.."

install_start=$SECONDS
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
if ! command -v mold >/dev/null 2>&1; then
  echo "installing mold (Debian package) as the linker" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mold >/dev/null
fi
# The same flags as .ci/run, so the test build reuses what clippy built.
export RUSTFLAGS="${RUSTFLAGS:--C link-arg=-fuse-ld=mold}"

if ! command -v chromedriver >/dev/null 2>&1 || ! command -v chromium >/dev/null 2>&1; then
  echo "installing chromium and chromium-driver (Debian packages) for the browser test" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium chromium-driver >/dev/null
fi

# Python readers of the exports (pyboreas, pycocotools, mcap, ...) and the
# Python client's tests run in a virtualenv of their own; RADLAB_TEST_PYTHON
# tells the Rust tests where it is.
if [ ! -x .venv-test/bin/python ]; then
  python3 -m venv .venv-test
fi
.venv-test/bin/python -m pip install --quiet --disable-pip-version-check -r scripts/requirements-test.txt
export RADLAB_TEST_PYTHON="$PWD/.venv-test/bin/python"
echo "phase installs: $((SECONDS - install_start)) s"

# The real Boreas files and golden metric values the tests use are in
# tests/data/ (see tests/data/README.md): nothing outside the repository is read.

# Benchmarks are plain release harnesses: compile-check them here, run them
# with `cargo bench` (see docs/benchmarks.md).
# (.ci/run has just run clippy over --all-targets, benches included, and
# says so with RADLAB_BENCHES_CHECKED=1.)
if [ "${RADLAB_BENCHES_CHECKED:-0}" != 1 ]; then
  cargo check --workspace --benches --quiet
fi

# PostgreSQL (the second backend): the schema comparison, the scale-out
# tests and the Postgres pass below make a fresh database per test on the
# server RADLAB_TEST_PG names (default the local one, trust auth).
: "${RADLAB_TEST_PG:=postgres://postgres@127.0.0.1:5432/postgres}"
export RADLAB_TEST_PG
if ! pg_isready -q -h 127.0.0.1 -p 5432 2>/dev/null; then
  echo "starting the local PostgreSQL cluster" >&2
  pg_ctlcluster 15 main start || true
fi

status=0
if [ $# -eq 0 ]; then
  # Build every test binary first, so the build and the run are timed apart.
  start=$SECONDS
  cargo test --workspace --no-run --quiet || status=$?
  echo "phase test build: $((SECONDS - start)) s"
fi
start=$SECONDS
cargo test --workspace --no-fail-fast "$@" || status=$?
echo "phase SQLite tests: $((SECONDS - start)) s"

# The store, queue and end-to-end API tests again, every one of them on
# its own new Postgres database (tests/common: RADLAB_TEST_DB=postgres).
# The end-to-end tests are one binary (tests/main.rs); a test's name starts
# with its file's module, so these filters pick the files of this pass
# (libtest runs a test that matches any of them once).
if [ $# -eq 0 ]; then
  start=$SECONDS
  RADLAB_TEST_DB=postgres cargo test --workspace --no-fail-fast --test e2e -- \
    api:: api_contract:: auth:: queue:: review:: review_queue:: exports:: \
    ingest:: detections:: evaluation:: stage_configs:: python_client:: || status=$?
  echo "phase Postgres pass: $((SECONDS - start)) s"
fi
exit $status
