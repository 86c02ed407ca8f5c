#!/usr/bin/env bash
# Boots the units under a real systemd and checks what `systemd-analyze verify` cannot: that
# the stack starts in order with its hardening (shared memory works), that a killed service is
# restarted alone, that a stopped (hung) one is caught by the systemd watchdog, that a bad
# configuration exits 78 and is not restarted, and that `exoctl status` shows the real-time
# settings, and that a controller started by hand in a stopped one's place is foreign: the unit
# waits for its slot and takes it back once the intruder is gone. The container is the host's own /usr with a volatile root (systemd-nspawn
# --volatile=yes), with the tree of `install.sh --root` bound in; nothing on the machine changes.
#
#   sudo deploy/nspawn-check.sh [--bin-dir DIR]      (needs systemd-nspawn: systemd-container)
#
# Not part of CI (it boots a container for about a minute); run it after changing a unit.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
bin_dir="$repo/target/release"
[ "${1:-}" = --bin-dir ] && bin_dir=$2
command -v systemd-nspawn >/dev/null || { echo "nspawn-check: systemd-nspawn missing (apt-get install systemd-container)" >&2; exit 2; }
work=$(mktemp -d /tmp/exo-nspawn-XXXXXX)
trap 'rm -rf "$work"' EXIT
"$repo/deploy/install.sh" --root "$work/inst" --bin-dir "$bin_dir" --sim > "$work/install.log"
mkdir -p "$work/system" "$work/sysusers" "$work/results"
cp -a "$work/inst/etc/systemd/system/." "$work/system/"
cp "$work/inst/usr/lib/sysusers.d/exo.conf" "$work/sysusers/"
cat > "$work/system/exo-check.service" <<'EOF'
[Unit]
Description=exo deployment check
After=exo.target
[Service]
Type=oneshot
ExecStart=/results/check.sh
StandardOutput=file:/results/check.log
StandardError=inherit
EOF
ln -s /etc/systemd/system/exo-check.service "$work/system/multi-user.target.wants/exo-check.service"
cat > "$work/results/check.sh" <<'EOF'
#!/bin/bash
ok() { echo "ok   $*"; }
fail() { echo "FAIL $*"; }
prop() { systemctl show -p "$2" --value "$1"; }
# Polls a condition (bounded waits, generous for a loaded machine: these are no timing checks).
within() { local i; for i in $(seq 1 120); do eval "$1" && return 0; sleep 0.25; done; return 1; }
services="exo-sim-plant exo-supervisor exo-io exo-estimator exo-controller exo-recorder"
all_active() { for u in $services; do [ "$(prop $u.service ActiveState)" = active ] || return 1; done; }
within all_active || true
for u in $services; do
    [ "$(prop $u.service ActiveState)" = active ] && ok "$u active" || fail "$u $(prop $u.service ActiveState)"
    echo "     $(prop $u.service StatusText)"
done
journalctl -u exo-recorder.service | grep -q 'sealing segments with recording key .* from /run/credentials/' \
    && ok "recorder seals with the key from its credential" || fail "recorder: no recording key from the credential"
st=$(setpriv --reuid=exo --regid=exo --clear-groups /opt/exo/bin/exoctl status 2>&1)
echo "$st" | sed 's/^/     /'
[ "$(echo "$st" | grep -c 'real-time: SCHED_FIFO')" -ge 5 ] && ok "exoctl status shows real-time settings" || fail "exoctl status"
as_exo() { setpriv --reuid=exo --regid=exo --clear-groups "$@"; }
status_json() { as_exo /opt/exo/bin/exoctl status --json 2>/dev/null; }
# Every publisher of the control path attested in its unit (ProtectProc, PrivateUsers and all).
within 'status_json | grep -q "\"state\": \"ready\""' && ! status_json | grep -q '"foreign": true' \
    && ok "stack ready, every publisher attested as its unit's" || fail "not ready: $(status_json | grep -E '"(state|name|why)"' | tr -d '\n')"
# Another local user: no segment or file of the stack is open to it, and exoctl as that user
# reaches nothing (iceoryx2 0.10 creates its files 0600 for the user exo). The one exception is
# iceoryx2's by design: its node counter (`*.global_mgmt`, 0666, shared by every user of a
# machine; see SECURITY.md).
open_files=$(find /dev/shm /run/exo -xdev \( -type f -o -type s \) -name '*exo_*' ! -name '*.global_mgmt' \( ! -user exo -o -perm /077 \) 2>/dev/null | head -5)
[ -z "$open_files" ] && [ -n "$(find /dev/shm /run/exo -xdev -name '*exo_*' -user exo 2>/dev/null | head -1)" ] \
    && ok "every shared-memory segment and iceoryx2 file is the user exo's alone" || fail "open to others: $open_files"
useradd --system --user-group --no-create-home other-user 2>/dev/null
as_other() { setpriv --reuid=other-user --regid=other-user --clear-groups "$@"; }
other_status=$(as_other /opt/exo/bin/exoctl status --json 2>&1); other_rc=$?
other_enable=$(as_other /opt/exo/bin/exoctl enable 2>&1); enable_rc=$?
# Only a refusal by the kernel counts: the commands ran as that user and failed on access.
[ "$(as_other id -un)" = other-user ] && [ "$other_rc" != 0 ] && [ "$enable_rc" != 0 ] \
    && echo "$other_status$other_enable" | grep -qi "permission\|denied\|EACCES\|access" \
    && status_json | grep -q '"state": "ready"' \
    && ok "another local user reaches no port: status $other_rc, enable $enable_rc" \
    || fail "another local user: status $other_rc ($(echo "$other_status" | tail -1)), enable $enable_rc ($(echo "$other_enable" | tail -1))"
# A process of the user exo outside the units: the units' user namespaces hide a service's
# executable and environment from it (and ptrace with them).
io_pid=$(prop exo-io.service MainPID)
! as_exo cat /proc/$io_pid/environ > /dev/null 2>&1 && ! as_exo readlink /proc/$io_pid/exe > /dev/null 2>&1 \
    && ok "a process of exo outside the units cannot read a service's environment or executable" \
    || fail "a service's environment or executable is readable by exo outside its unit"
# The recording key: root's file; the recorder's credential is readable by the user exo (a
# limit SECURITY.md records), by no other user; nor are the recordings.
! as_exo cat /etc/exo/recording-key > /dev/null 2>&1 && as_exo cat /run/credentials/exo-recorder.service/recording-key > /dev/null 2>&1 \
    && ! as_other cat /run/credentials/exo-recorder.service/recording-key > /dev/null 2>&1 \
    && ! as_other ls /var/lib/exo/recordings > /dev/null 2>&1 \
    && ok "recording key: not exo's file, exo reads the recorder's credential, another user reads neither it nor the recordings" \
    || fail "recording key or recordings: access differs from SECURITY.md"
echo "     another user: $(echo "$other_status" | tail -1 | cut -c1-200) / $(echo "$other_enable" | tail -1 | cut -c1-200)"
# A controller started by hand (the real binary, user exo, outside its unit) in the slot of a
# stopped one: the unit waits for the slot instead of failing, the supervisor latches
# foreign_publisher, and the unit's controller takes over once the hand-started one is gone.
systemctl stop exo-controller.service
# setpriv execs the controller: $! is its pid (a shell function would put a subshell between).
setpriv --reuid=exo --regid=exo --clear-groups /opt/exo/bin/controller --config /etc/exo/exo.toml \
    > /results/hand-started.log 2>&1 &
hand=$!
within 'status_json | grep -q "\"pid\": $hand,"' && ok "hand-started controller holds the command slot" || fail "hand-started controller: $(tail -3 /results/hand-started.log)"
systemctl start --no-block exo-controller.service
within 'prop exo-controller.service StatusText | grep -q "held by a foreign process"' \
    && ok "controller unit waits: $(prop exo-controller.service StatusText | cut -c1-160)" || fail "controller unit: $(prop exo-controller.service ActiveState) $(prop exo-controller.service StatusText)"
within 'status_json | grep -q "\"name\": \"foreign_publisher\""' && ok "supervisor latched foreign_publisher" || fail "no foreign_publisher fault"
kill "$hand"; wait "$hand" 2>/dev/null
within '[ "$(prop exo-controller.service ActiveState)" = active ] && ! status_json | grep -q "\"foreign\": true"' \
    && [ "$(prop exo-controller.service NRestarts)" = 0 ] \
    && ok "controller unit took its slot once the hand-started one was gone, without a restart" \
    || fail "controller unit after the hand-started one: $(prop exo-controller.service ActiveState) restarts $(prop exo-controller.service NRestarts)"
io=$(prop exo-io.service MainPID); c=$(prop exo-controller.service MainPID)
kill -9 "$c"
within '[ "$(prop exo-controller.service NRestarts)" -ge 1 ] && [ "$(prop exo-controller.service ActiveState)" = active ]' \
    && ok "killed controller restarted" || fail "controller not restarted"
[ "$(prop exo-io.service MainPID)" = "$io" ] && ok "io untouched by the controller's restart" || fail "io restarted"
e=$(prop exo-estimator.service MainPID); kill -STOP "$e"
within '[ "$(prop exo-estimator.service NRestarts)" -ge 1 ] && [ "$(prop exo-estimator.service ActiveState)" = active ]' \
    && [ "$(prop exo-estimator.service MainPID)" != "$e" ] \
    && ok "stopped estimator caught by the watchdog and restarted" || fail "watchdog: $(prop exo-estimator.service Result)"
mkdir -p /run/exo-bad && sed 's/rate_hz = 1000/rate_hz = 50000/' /etc/exo/exo.toml > /run/exo-bad/exo.toml
cp -r /etc/exo/robots /run/exo-bad/ && chmod -R a+rX /run/exo-bad
mkdir -p /run/systemd/system/exo-controller.service.d
printf '[Service]\nExecStart=\nExecStart=/opt/exo/bin/controller --config /run/exo-bad/exo.toml\n' \
    > /run/systemd/system/exo-controller.service.d/bad.conf
systemctl daemon-reload; systemctl reset-failed exo-controller.service
n0=$(prop exo-controller.service NRestarts); systemctl restart exo-controller.service
within '[ "$(prop exo-controller.service ActiveState)" = failed ]'; sleep 1
[ "$(prop exo-controller.service ExecMainStatus)" = 78 ] && [ "$(prop exo-controller.service ActiveState)" = failed ] \
    && [ "$(prop exo-controller.service NRestarts)" = "$n0" ] && ok "bad configuration: exit 78, not restarted" \
    || fail "bad configuration: $(prop exo-controller.service ExecMainStatus) $(prop exo-controller.service ActiveState)"
echo "     $(prop exo-controller.service StatusText)"
journalctl --no-pager -u 'exo-*' -o short-monotonic > /results/journal.log
systemctl stop exo.target
# Stop jobs of the services run beside the target's; give each its TimeoutStopSec to finish.
for u in $services; do within '[ "$(prop $u.service ActiveState)" != active ]' || fail "$u still active after stop"; done
ok "exo.target stopped"
systemctl poweroff
EOF
chmod +x "$work/results/check.sh"
timeout 180 systemd-nspawn --quiet --register=no --keep-unit -D / --volatile=yes -b \
    --bind-ro="$work/inst/opt/exo:/opt/exo" --bind-ro="$work/inst/etc/exo:/etc/exo" \
    --bind-ro="$work/system:/etc/systemd/system" --bind-ro="$work/sysusers:/etc/sysusers.d" \
    --bind="$work/results:/results" systemd.firstboot=off > "$work/boot.log" 2>&1 || true
if [ ! -s "$work/results/check.log" ]; then
    echo "nspawn-check: the container did not run the check; its console:" >&2
    tail -40 "$work/boot.log" >&2
    exit 1
fi
cat "$work/results/check.log"
grep -q '^FAIL' "$work/results/check.log" && { echo "nspawn-check: FAILED (journal below)"; tail -60 "$work/results/journal.log"; exit 1; }
grep -q '^ok   exo.target stopped' "$work/results/check.log" || { echo "nspawn-check: incomplete"; exit 1; }
echo "nspawn-check: all checks passed"
