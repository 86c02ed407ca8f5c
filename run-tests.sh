#!/usr/bin/env bash
# All tests: formatting, lints, unit tests, and the multi-process integration tests against
# the real release binaries (built once). This is the test command of README.md and CI.
set -euo pipefail
cd "$(dirname "$0")"
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets -- -D warnings
cargo build --release --workspace --bins
cargo test --release --workspace
