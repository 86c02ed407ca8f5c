#!/usr/bin/env python3
"""Per-cycle breakdown of a running stack from a sched_switch/sched_wakeup trace (tracefs text),
for bench/trace/cycle-trace.sh.

usage: cycle_breakdown.py TRACE plant=PID io=PID estimator=PID controller=PID supervisor=PID
"""
import re
import statistics
import sys
from collections import defaultdict

line_re = re.compile(r"^\s*(.+?)-(\d+)\s+\[(\d+)\].*?\s(\d+\.\d+): (sched_\w+): (.*)$")
kv_re = re.compile(r"(\w+)=(\S+)")

trace = sys.argv[1]
pids = {}
for arg in sys.argv[2:]:
    k, v = arg.split("=")
    pids[int(v)] = k
names = ["plant", "io", "estimator", "controller", "supervisor"]

events = []  # (t_us, kind, stage, waker_stage)
for line in open(trace):
    m = line_re.match(line)
    if not m:
        continue
    cur_pid = int(m.group(2))
    t = float(m.group(4)) * 1e6
    ev = m.group(5)
    kv = dict(kv_re.findall(m.group(6)))
    if ev == "sched_wakeup" or ev == "sched_waking":
        if ev != "sched_wakeup":
            continue
        p = int(kv["pid"])
        if p in pids:
            events.append((t, "wake", pids[p], pids.get(cur_pid, "other")))
    elif ev == "sched_switch":
        prev = int(kv["prev_pid"])
        nxt = int(kv["next_pid"])
        if prev in pids:
            events.append((t, "off", pids[prev], kv.get("prev_state", "")))
        if nxt in pids:
            events.append((t, "on", pids[nxt], ""))
events.sort()

# Cycles start at the plant's wake-up by something that is not a stage (its timer).
cycles = []
cur = None
for e in events:
    t, kind, stage, extra = e
    if kind == "wake" and stage == "plant" and extra == "other":
        if cur is not None:
            cycles.append(cur)
        cur = []
    if cur is not None:
        cur.append(e)

wake_lat = defaultdict(list)  # stage -> wake-up to on-CPU, us
run_per_cycle = defaultdict(list)  # stage -> on-CPU time per cycle, us
wakes_per_cycle = defaultdict(list)
chain = []  # plant timer wake-up -> io's second off-CPU (after the command)
preempted = defaultdict(int)
for c in cycles:
    t0 = c[0][0]
    pending_wake = {}
    on_since = {}
    run = defaultdict(float)
    wakes = defaultdict(int)
    io_offs = []
    io_woken_by = []
    for t, kind, stage, extra in c:
        if kind == "wake":
            pending_wake[stage] = t
            wakes[stage] += 1
            if stage == "io":
                io_woken_by.append(extra)
        elif kind == "on":
            on_since[stage] = t
            if stage in pending_wake:
                wake_lat[stage].append(t - pending_wake.pop(stage))
        elif kind == "off":
            if stage in on_since:
                run[stage] += t - on_since.pop(stage)
            if extra.startswith("R"):
                preempted[stage] += 1
            if stage == "io":
                io_offs.append(t)
    for s in names:
        run_per_cycle[s].append(run[s])
        wakes_per_cycle[s].append(wakes[s])
    if "controller" in io_woken_by and len(io_offs) >= 2:
        chain.append(io_offs[-1] - t0)


def pct(v, q):
    if not v:
        return float("nan")
    v = sorted(v)
    return v[min(len(v) - 1, int(q * len(v)))]


print(f"cycles: {len(cycles)}")
print(f"{'stage':12} {'wakes/cycle':>11} {'on-CPU us/cycle p50':>20} {'wake->run us p50':>17} {'p99':>7} {'preempted':>9}")
for s in names:
    print(
        f"{s:12} {statistics.mean(wakes_per_cycle[s]) if wakes_per_cycle[s] else 0:11.2f} "
        f"{pct(run_per_cycle[s], 0.5):20.1f} {pct(wake_lat[s], 0.5):17.1f} {pct(wake_lat[s], 0.99):7.1f} {preempted[s]:9d}"
    )
print(f"plant timer wake-up -> io done with the command: p50 {pct(chain, 0.5):.1f} p99 {pct(chain, 0.99):.1f} us ({len(chain)} cycles)")

# The order of the stages' runs in a typical cycle: the most common sequence.
seqs = defaultdict(int)
for c in cycles:
    seq = []
    for t, kind, stage, extra in c:
        if kind == "on":
            seq.append(stage)
    seqs[" ".join(seq)] += 1
for seq, n in sorted(seqs.items(), key=lambda x: -x[1])[:4]:
    print(f"{n:6d} x  {seq}")
