#!/usr/bin/env bash
# All tests: formatting, lints, unit tests, and the multi-process integration tests against
# the real release binaries (built once). This is the test command of README.md and CI.
set -euo pipefail
cd "$(dirname "$0")"
started=$(date +%s)
# System tools the tests use (Debian packages), installed where missing: systemd-analyze and
# systemd-sysusers (systemd) and systemd-nspawn (systemd-container) for tests/tests/deploy.rs,
# libfaketime (faketime) for the fault campaign's CLOCK_REALTIME row. A missing tool fails
# those tests instead of skipping them.
missing=()
command -v systemd-analyze >/dev/null && command -v systemd-sysusers >/dev/null || missing+=(systemd)
command -v systemd-nspawn >/dev/null || missing+=(systemd-container)
[ -e /usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1 ] || missing+=(faketime)
if [ ${#missing[@]} -gt 0 ]; then
    echo "installing ${missing[*]}"
    apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets -- -D warnings
cargo build --release --workspace --bins
# The independent MCAP readers the recording tests check every file with (PyPI `mcap` with CRC
# validation, `mcap-ros2-support`), in a virtual environment set up once.
if ! target/pyenv/bin/python -c 'import mcap, mcap_ros2' 2>/dev/null; then
    python3 -m venv target/pyenv
    target/pyenv/bin/pip install -q mcap mcap-ros2-support
fi
export EXO_PYTHON="$PWD/target/pyenv/bin/python"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
cargo test --release --no-fail-fast --workspace --lib --bins --tests 2>&1 | tee "$log" || status=$?
# One closing line for the whole run, summed over every test binary.
echo "test run took $(( $(date +%s) - started )) s"
awk '/^test result:/ { for (i = 1; i < NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i } }
     END { printf "tests: %d passed, %d failed\n", p, f }' "$log"
exit "$status"
