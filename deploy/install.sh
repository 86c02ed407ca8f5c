#!/usr/bin/env bash
# Installs the exo stack on the robot's control PC (or, with --root, into a folder: testable
# without touching the machine): the release binaries, the configuration, the robot files, the
# systemd units, and the one unprivileged user every service runs as. Prints every step. It
# starts nothing; see deploy/README.md for what comes next.
#
#   deploy/install.sh [--root DIR] [--bin-dir DIR] [--sim]
#
#   --root DIR     install under DIR instead of / (no daemon-reload, nothing outside DIR)
#   --bin-dir DIR  take the release binaries from DIR instead of building them
#   --sim          make the simulated plant part of exo.target (test benches, HIL); without a
#                  hardware backend in io this is what makes the stack move anything
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
root=/
bin_dir=
sim=0
while [ $# -gt 0 ]; do
    case "$1" in
        --root) root=${2:?--root needs a folder}; shift 2 ;;
        --bin-dir) bin_dir=${2:?--bin-dir needs a folder}; shift 2 ;;
        --sim) sim=1; shift ;;
        -h|--help) sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "install.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
mkdir -p "$root"
root=$(cd "$root" && pwd)
# Paths below are written as on the machine; $dest prefixes them with the root.
dest() { if [ "$root" = / ]; then echo "$1"; else echo "$root$1"; fi; }
say() { echo "install: $*"; }

services=(supervisor io estimator controller sim_plant recorder)
binaries=("${services[@]}" exoctl)

if [ -z "$bin_dir" ]; then
    say "building the release binaries (cargo build --release --workspace --bins)"
    (cd "$repo" && cargo build --release --workspace --bins)
    bin_dir="$repo/target/release"
fi
for b in "${binaries[@]}"; do
    [ -x "$bin_dir/$b" ] || { echo "install.sh: $bin_dir/$b missing (build first or pass --bin-dir)" >&2; exit 1; }
done

install_file() { # mode source destination-on-the-machine
    install -D -m "$1" "$2" "$(dest "$3")"
    say "$3 ($1) <- ${2#"$repo"/}"
}

for b in "${binaries[@]}"; do
    install_file 0755 "$bin_dir/$b" "/opt/exo/bin/$b"
done
mkdir -p "$(dest /usr/local/bin)"
ln -sfn /opt/exo/bin/exoctl "$(dest /usr/local/bin/exoctl)"
say "/usr/local/bin/exoctl -> /opt/exo/bin/exoctl"

# The configuration: never overwrite one the lab engineer may have edited.
config=/etc/exo/exo.toml
if [ -e "$(dest $config)" ] && ! cmp -s "$repo/deploy/etc/exo/exo.toml" "$(dest $config)"; then
    install_file 0644 "$repo/deploy/etc/exo/exo.toml" "$config.new"
    say "kept the existing $config (it differs from the shipped one: compare with $config.new)"
else
    install_file 0644 "$repo/deploy/etc/exo/exo.toml" "$config"
fi
for robot in "$repo"/robots/*.toml; do
    install_file 0644 "$robot" "/etc/exo/robots/$(basename "$robot")"
done

# The recording key: created once, never replaced (recordings sealed with it are verified with
# it: `exoctl verify DIR --key /etc/exo/recording-key`). Root's alone: the recorder gets it as
# a systemd credential, the exo user who owns the recordings cannot read it.
key=/etc/exo/recording-key
if [ -e "$(dest $key)" ]; then
    say "kept the existing recording key $key"
else
    (umask 077 && head -c 32 /dev/urandom > "$(dest $key)")
    chmod 0400 "$(dest $key)"
    say "$key (0400): a new random recording key (keep a copy where the recordings' auditor can use it)"
fi

for unit in "$repo"/deploy/systemd/*; do
    install_file 0644 "$unit" "/etc/systemd/system/$(basename "$unit")"
done
install_file 0644 "$repo/deploy/udev/60-exo-cpu-latency.rules" /etc/udev/rules.d/60-exo-cpu-latency.rules
install_file 0644 "$repo/deploy/README.md" /opt/exo/share/doc/deploy/README.md
install_file 0644 "$repo/deploy/sysusers.d/exo.conf" /usr/lib/sysusers.d/exo.conf

enable() { # unit wanted-by
    mkdir -p "$(dest "/etc/systemd/system/$2.wants")"
    ln -sfn "/etc/systemd/system/$1" "$(dest "/etc/systemd/system/$2.wants/$1")"
    say "enabled $1 (/etc/systemd/system/$2.wants/$1)"
}
enable exo.target multi-user.target
if [ "$sim" = 1 ]; then
    enable exo-sim-plant.service exo.target
fi

# The user: systemd-sysusers from the file just installed (at boot it runs again by itself).
command -v systemd-sysusers >/dev/null || { echo "install.sh: systemd-sysusers missing (package systemd)" >&2; exit 1; }
mkdir -p "$(dest /etc)"
if [ "$root" = / ]; then
    systemd-sysusers /usr/lib/sysusers.d/exo.conf
else
    systemd-sysusers --root="$root" "$(dest /usr/lib/sysusers.d/exo.conf)"
fi
say "user exo: $(grep '^exo:' "$(dest /etc/passwd)")"

# Every service validates the configuration at start; check it now, with the installed files.
if ! check=$("$(dest /opt/exo/bin/supervisor)" --check-config --config "$(dest $config)" 2>&1); then
    echo "$check" >&2
    echo "install.sh: the installed configuration $config is invalid (fix it, then run this again)" >&2
    exit 78
fi
say "${check#* supervisor: }"

if [ "$root" = / ] && [ -d /run/systemd/system ]; then
    systemctl daemon-reload
    say "systemctl daemon-reload"
fi
# The udev rule takes effect at the next boot, or now where udev runs.
if [ "$root" = / ] && command -v udevadm >/dev/null && [ -e /sys/class/misc/cpu_dma_latency ]; then
    if udevadm control --reload && udevadm trigger --action=add /sys/class/misc/cpu_dma_latency; then
        say "udev: /dev/cpu_dma_latency is now the exo group's ($(stat -c %G /dev/cpu_dma_latency))"
    else
        say "udev did not apply the rule now; it will at the next boot"
    fi
fi
say "done. Start the stack with: systemctl start exo.target; watch it with: journalctl -f -u 'exo-*'"
say "operate it as the exo user: sudo -u exo exoctl status"
