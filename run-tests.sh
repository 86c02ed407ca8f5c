#!/usr/bin/env bash
# All tests: formatting, lints, unit tests, and the multi-process integration tests against
# the real release binaries (built once). This is the test command of README.md and CI.
set -euo pipefail
cd "$(dirname "$0")"
started=$(date +%s)
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets -- -D warnings
cargo build --release --workspace --bins
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
cargo test --release --workspace --lib --bins --tests 2>&1 | tee "$log" || status=$?
# One closing line for the whole run, summed over every test binary.
echo "test run took $(( $(date +%s) - started )) s"
awk '/^test result:/ { for (i = 1; i < NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i } }
     END { printf "tests: %d passed, %d failed\n", p, f }' "$log"
exit "$status"
