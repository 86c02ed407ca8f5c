#!/bin/bash
# Where a real-time cycle's time goes, from the kernel's scheduler trace: brings up a variant of
# the cycle in real time, placed as the configuration says — the real stack (`exoctl up --sim
# --realtime`, enabled), or exobench's threaded or socket variant of the same step functions (a
# latency run of exobench) — traces sched_switch/sched_wakeup for 2 s and then hrtimer starts
# and TSC-deadline writes (MSR 0x6e0: in a VM each is an exit to the hypervisor) for 1 s, and
# prints per stage its time on the CPU per cycle, its wait from being woken to running, the
# order in which the stages run and the chain from the plant's timer to io's output. Needs root
# (tracefs) and an idle machine.
#
# usage: bench/trace/cycle-trace.sh [BIN_DIR] [CONFIG] [VARIANT]   (from the repository root;
#        defaults target/release, deploy/exo.toml and iceoryx2; VARIANT is iceoryx2, threads or
#        uds, as exobench names them)
set -euo pipefail
BIN=${1:-target/release}
CONFIG=${2:-deploy/exo.toml}
HERE=$(cd "$(dirname "$0")" && pwd)
OUT=$(mktemp -d /tmp/exo-cycle-trace-XXXXXX)
T=/sys/kernel/tracing
[ -d $T/events ] || mount -t tracefs nodev $T
VARIANT=${3:-iceoryx2}
X="$BIN/exoctl --config $CONFIG"
case $VARIANT in
iceoryx2)
  timeout 60 $X up --sim --realtime > "$OUT/up.log" 2>&1 &
  UP=$!
  trap 'kill -INT $UP 2>/dev/null || true; wait $UP 2>/dev/null || true' EXIT
  sleep 9
  $X reset > /dev/null 2>&1 || true
  sleep 1.5
  $X deadman press > /dev/null
  sleep 0.3
  $X enable
  sleep 1
  ;;
threads | uds)
  # One latency round of 20 s; exobench's operator enables the cycle and keeps the arm moving.
  timeout 120 "$BIN/exobench" --config "$CONFIG" --bin-dir "$BIN" --variants "$VARIANT" \
    --skip floor,rates,reaction,recorder,lockstep --duration 20 --chunk 20 \
    > "$OUT/bench.json" 2> "$OUT/bench.log" &
  UP=$!
  trap 'wait $UP 2>/dev/null || true' EXIT
  for _ in $(seq 100); do grep -q "latency round" "$OUT/bench.log" && break; sleep 0.2; done
  sleep 8
  ;;
*) echo "unknown variant $VARIANT (iceoryx2, threads or uds)" >&2; exit 2 ;;
esac
# The pid (or, for the threaded variant, the thread id) of each stage.
stage_pid() {
  case $VARIANT in
  iceoryx2) pgrep -n -x "$1" ;;
  threads)
    for task in /proc/$(pgrep -n -x exobench)/task/*; do
      if [ "$(cat "$task/comm")" = "$1" ]; then basename "$task"; break; fi
    done
    ;;
  uds) pgrep -n -f -- "uds-stage --role $1 " ;;
  esac
}
trace() {
  echo 0 > $T/tracing_on; echo > $T/trace; echo 20000 > $T/buffer_size_kb
  for e in "$@"; do echo 1 > $T/events/$e/enable; done
  echo 1 > $T/tracing_on; sleep "$SECONDS_TRACED"; echo 0 > $T/tracing_on
  for e in "$@"; do echo 0 > $T/events/$e/enable; done
}
SECONDS_TRACED=2 trace sched/sched_switch sched/sched_wakeup
cp $T/trace "$OUT/sched.trace"
SECONDS_TRACED=1 trace timer/hrtimer_start msr/write_msr
cp $T/trace "$OUT/timers.trace"
ARGS=""
for s in sim_plant io estimator controller supervisor; do
  pid=$(stage_pid $s)
  key=$s; [ $s = sim_plant ] && key=plant
  ARGS="$ARGS $key=$pid"
  starts=$(grep -E -- "-$pid +\[" "$OUT/timers.trace" | grep -c hrtimer_start || true)
  msr=$(grep -E -- "-$pid +\[" "$OUT/timers.trace" | grep write_msr | grep -c ' 6e0' || true)
  echo "$s: $starts hrtimer starts and $msr TSC-deadline writes in 1 s"
done
python3 "$HERE/cycle_breakdown.py" "$OUT/sched.trace" $ARGS
echo "traces in $OUT"
