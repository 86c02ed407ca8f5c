//! The whole benchmark: the phases in order, the variants interleaved, and the report (one
//! JSON object, or a table for people).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Result;
use serde_json::{Value, json};

use crate::floor::{self, Histogram};
use crate::hops::SEGMENTS;
use crate::observer::Window;
use crate::procfs;
use crate::reaction;
use crate::stats::{Percentiles, percentiles};
use crate::variant::{VariantRun, round};
use crate::{lockstep, real, recorder, sockets, threads};

/// Everything the benchmark can be told.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The deployment configuration every run derives from.
    pub config: PathBuf,
    /// The release binaries of the stack.
    pub bin_dir: PathBuf,
    /// This binary (started again for the socket variant's stages).
    pub exe: PathBuf,
    /// Seconds of latency measurement per variant.
    pub duration_s: f64,
    /// Seconds of the per-hop breakdown per variant (the observer tapping the chain).
    pub hops_duration_s: f64,
    /// Seconds per interleaved chunk.
    pub chunk_s: f64,
    /// Cycle rate of the latency runs.
    pub rate_hz: u64,
    /// Rates tried for the maximum rate, and seconds at each.
    pub rates: Vec<u64>,
    pub rate_duration_s: f64,
    /// Miss rate below which a rate counts as sustained.
    pub max_miss_rate: f64,
    pub reaction_repeats: usize,
    pub reaction_services: Vec<String>,
    pub lockstep_duration_s: f64,
    pub recorder_rates: Vec<u64>,
    pub recorder_duration_s: f64,
    /// Seconds a run waits for the operator's enable before it measures anyway.
    pub enable_timeout_s: f64,
    /// Phases left out: latency, floor, hops, rates, reaction, lockstep, recorder.
    pub skip: Vec<String>,
    /// The latency variants to run (default: all three).
    pub variants: Vec<String>,
    /// The command line, for the report.
    pub command: String,
}

impl Settings {
    fn skips(&self, phase: &str) -> bool {
        self.skip.iter().any(|s| s == phase)
    }
}

/// The latency variants, in interleaving order.
pub const VARIANTS: [&str; 3] = ["iceoryx2", "threads", "uds"];

fn window(rate_hz: u64, seconds: f64, enable_timeout_s: f64, taps: bool) -> Window {
    Window {
        period_ns: 1_000_000_000 / rate_hz.max(1),
        duration_ns: (seconds * 1e9) as u64,
        enable_timeout_ns: (enable_timeout_s * 1e9) as u64,
        taps,
    }
}

/// Runs the chosen variants for `total_s` each at the latency rate, interleaved in chunks of
/// `s.chunk_s` (A, B, C, A, B, C, ...); `after_round` runs after each round's variants (the
/// floor's chunk).
fn interleaved(
    s: &Settings,
    phase: &str,
    total_s: f64,
    taps: bool,
    errors: &mut Vec<String>,
    mut after_round: impl FnMut(usize, usize, f64, &mut Vec<String>),
) -> BTreeMap<&'static str, VariantRun> {
    let mut runs: BTreeMap<&'static str, VariantRun> = BTreeMap::new();
    let rounds = (total_s / s.chunk_s).ceil().max(1.0) as usize;
    for round_index in 0..rounds {
        let seconds = (total_s - s.chunk_s * round_index as f64).min(s.chunk_s);
        if seconds <= 0.0 {
            break;
        }
        let w = window(s.rate_hz, seconds, s.enable_timeout_s, taps);
        for variant in VARIANTS
            .iter()
            .filter(|v| s.variants.iter().any(|x| x == *v))
        {
            let variant = *variant;
            log(format!(
                "{phase} round {}/{rounds}: {variant}, {seconds} s",
                round_index + 1
            ));
            match run_variant(s, variant, s.rate_hz, w) {
                Ok(r) => runs.entry(variant).or_default().merge(r),
                Err(e) => errors.push(format!("{phase} {variant}: {e:#}")),
            }
        }
        after_round(round_index, rounds, seconds, errors);
    }
    runs
}

/// The per-hop breakdown of one variant's tapped runs.
fn hops_json(run: &VariantRun) -> Value {
    let hops = &run.record.hops;
    let segments: Vec<Value> = SEGMENTS
        .iter()
        .enumerate()
        .map(|(k, (key, what))| {
            let p = hops.segments_ns.get(k).and_then(|ns| percentiles(ns));
            let mut v = p_json(&p);
            if let Value::Object(m) = &mut v {
                m.insert("segment".into(), json!(key));
                m.insert("what".into(), json!(what));
            }
            v
        })
        .collect();
    // The cycles' latencies are the sums of their segments; their mean, the sum of the means.
    let sums: Vec<u32> = (0..hops.joined as usize)
        .map(|i| {
            hops.segments_ns
                .iter()
                .map(|ns| ns.get(i).copied().unwrap_or(0))
                .fold(0u32, u32::saturating_add)
        })
        .collect();
    json!({
        "cycles": run.record.expected,
        "joined": hops.joined,
        "unjoined": hops.unjoined,
        "unordered": hops.unordered,
        "latency_us": p_json(&percentiles(&sums)),
        "segments": segments,
    })
}

fn run_variant(s: &Settings, variant: &str, rate_hz: u64, w: Window) -> Result<VariantRun> {
    match variant {
        "iceoryx2" => real::run(&s.config, &s.bin_dir, rate_hz, w, &real::services()),
        "threads" => threads::run(&s.config, rate_hz, w),
        _ => sockets::run(&s.config, &s.exe, rate_hz, w),
    }
}

fn p_json(p: &Option<Percentiles>) -> Value {
    match p {
        Some(p) => json!({
            "p50": round(p.p50, 1), "p99": round(p.p99, 1), "p999": round(p.p999, 1),
            "max": round(p.max, 1), "mean": round(p.mean, 1), "n": p.n,
        }),
        None => Value::Null,
    }
}

fn ratio(a: f64, b: f64) -> Value {
    if b > 0.0 && a.is_finite() && b.is_finite() {
        json!(round(a / b, 2))
    } else {
        Value::Null
    }
}

fn ratios(a: &Option<Percentiles>, b: &Option<Percentiles>) -> Value {
    match (a, b) {
        (Some(a), Some(b)) => json!({
            "p50": ratio(a.p50, b.p50), "p99": ratio(a.p99, b.p99),
            "p999": ratio(a.p999, b.p999), "max": ratio(a.max, b.max),
        }),
        _ => Value::Null,
    }
}

fn log(message: impl std::fmt::Display) {
    eprintln!("exobench: {message}");
}

/// Runs every phase not skipped and returns the report.
pub fn run(s: &Settings) -> Value {
    let machine = procfs::machine();
    let ticks_at_start = procfs::cpu_ticks();
    let mut errors: Vec<String> = Vec::new();
    let cyclictest = floor::cyclictest();
    let plant_priority = crate::deployment::new(&s.config, "probe", false, &[])
        .map(|d| d.loaded.config.realtime.sim_plant_priority)
        .unwrap_or(90);

    // 1 and 6: latency of the three variants and the machine's floor, interleaved.
    let mut runs: BTreeMap<&str, VariantRun> = BTreeMap::new();
    let mut floor_hist: Option<Histogram> = None;
    if !s.skips("latency") {
        runs = interleaved(
            s,
            "latency",
            s.duration_s,
            false,
            &mut errors,
            |round_index, rounds, seconds, errors| {
                if let Some(bin) = cyclictest.as_ref().filter(|_| !s.skips("floor")) {
                    log(format!(
                        "floor round {}/{rounds}: cyclictest",
                        round_index + 1
                    ));
                    match floor::run(bin, s.rate_hz, seconds.ceil() as u64, plant_priority) {
                        Ok(h) => floor_hist.get_or_insert_with(Histogram::default).merge(&h),
                        Err(e) => errors.push(format!("floor: {e:#}")),
                    }
                }
            },
        );
    }
    // 7: where the time goes: the variants again, the observer tapping every sample of the
    // chain, each cycle cut into its segments (in runs of their own: the taps are not free).
    let mut hops = serde_json::Map::new();
    if !s.skips("hops") {
        let tapped = interleaved(
            s,
            "hops",
            s.hops_duration_s,
            true,
            &mut errors,
            |_, _, _, _| {},
        );
        for v in VARIANTS {
            hops.insert(v.into(), tapped.get(v).map_or(Value::Null, hops_json));
        }
    }
    let pcts: BTreeMap<&str, Option<Percentiles>> = VARIANTS
        .iter()
        .map(|v| {
            (
                *v,
                runs.get(v)
                    .and_then(|r| percentiles(&r.record.latencies_ns)),
            )
        })
        .collect();
    let mut latency = serde_json::Map::new();
    let mut cpu_variants = serde_json::Map::new();
    let mut realtime = serde_json::Map::new();
    for v in VARIANTS {
        let Some(r) = runs.get(v) else {
            latency.insert(v.into(), Value::Null);
            continue;
        };
        let mut entry = p_json(&pcts[v]);
        if let Value::Object(m) = &mut entry {
            m.insert("misses".into(), json!(r.record.misses()));
            m.insert("late".into(), json!(r.record.late));
            m.insert("missing".into(), json!(r.record.missing()));
            m.insert("cycles".into(), json!(r.record.expected));
            m.insert("faults".into(), json!(r.faults));
            m.insert("enabled".into(), json!(r.record.enabled));
            m.insert("chunks".into(), json!(r.chunks));
        }
        latency.insert(v.into(), entry);
        cpu_variants.insert(v.into(), json!(r.cpu_us_per_cycle()));
        realtime.insert(v.into(), json!(r.realtime));
    }
    // Where the stack is slower than an alternative, the report says so.
    let mut slower = Vec::new();
    for (variant, label) in [("threads", "threads (b)"), ("uds", "sockets (c)")] {
        if let (Some(a), Some(b)) = (&pcts["iceoryx2"], &pcts[variant]) {
            for (name, x, y) in [
                ("p50", a.p50, b.p50),
                ("p99", a.p99, b.p99),
                ("p99.9", a.p999, b.p999),
                ("max", a.max, b.max),
            ] {
                if x > y {
                    slower.push(format!(
                        "the iceoryx2 stack is slower than {label} at {name}: {x:.1} us against \
                         {y:.1} us ({:.2}x)",
                        x / y
                    ));
                }
            }
        }
    }
    let ratios_json = json!({
        "iceoryx2_vs_threads": ratios(&pcts["iceoryx2"], &pcts["threads"]),
        "iceoryx2_vs_uds": ratios(&pcts["iceoryx2"], &pcts["uds"]),
    });
    let cpu_real = runs
        .get("iceoryx2")
        .map_or(Value::Null, |r| json!(r.cpu_us_per_cycle()));
    let floor_json = floor_hist.as_ref().map_or(Value::Null, |h| {
        let mut v = p_json(&h.percentiles());
        if let Value::Object(m) = &mut v
            && let Some(late) = h.late_fraction(s.rate_hz)
        {
            m.insert("late_fraction".into(), json!(late));
        }
        v
    });
    let floor_note = match (&cyclictest, s.skips("floor") || s.skips("latency")) {
        (_, true) => "skipped",
        (None, _) => "cyclictest not installed (Debian package rt-tests)",
        (Some(_), _) => {
            "cyclictest -m -p <plant priority> -i <period> -t 1, interleaved with the variants"
        }
    };

    // 2: maximum rate of the real stack, by the absolute miss rate and against the bare timer
    // at the same deadline, run right after each rate (the fair criterion).
    let mut rate_rows = Vec::new();
    let mut max_rate: Option<u64> = None;
    let mut max_rate_fair: Option<u64> = None;
    if !s.skips("rates") {
        let mut all_lower_passed = true;
        let mut all_lower_passed_fair = true;
        for rate in &s.rates {
            log(format!(
                "maximum rate: iceoryx2 at {rate} Hz, {} s",
                s.rate_duration_s
            ));
            let w = window(*rate, s.rate_duration_s, s.enable_timeout_s, false);
            match real::run(&s.config, &s.bin_dir, *rate, w, &real::services()) {
                Ok(r) => {
                    let rec = &r.record;
                    let miss_rate = if rec.expected > 0 {
                        rec.misses() as f64 / rec.expected as f64
                    } else {
                        1.0
                    };
                    let passed = rec.expected > 0 && miss_rate < s.max_miss_rate;
                    all_lower_passed &= passed;
                    if all_lower_passed {
                        max_rate = Some(*rate);
                    }
                    let timer_late = cyclictest
                        .as_ref()
                        .filter(|_| !s.skips("floor"))
                        .and_then(|bin| {
                            log(format!("maximum rate: cyclictest at {rate} Hz"));
                            floor::run(bin, *rate, s.rate_duration_s.ceil() as u64, plant_priority)
                                .map_err(|e| errors.push(format!("floor at {rate} Hz: {e:#}")))
                                .ok()
                        })
                        .and_then(|h| h.late_fraction(*rate));
                    let passed_fair = rec.expected > 0
                        && timer_late.is_some_and(|l| floor::sustained_against_floor(miss_rate, l));
                    all_lower_passed_fair &= passed_fair;
                    if all_lower_passed_fair {
                        max_rate_fair = Some(*rate);
                    }
                    let p = percentiles(&rec.latencies_ns);
                    rate_rows.push(json!({
                        "rate_hz": rate, "cycles": rec.expected, "misses": rec.misses(),
                        "miss_rate": miss_rate, "sustained": passed, "enabled": rec.enabled,
                        "timer_late_fraction": timer_late, "sustained_against_timer": passed_fair,
                        "faults": r.faults, "latency_us": p_json(&p),
                        "cpu_us_per_cycle": r.cpu_us_per_cycle(),
                    }));
                }
                Err(e) => {
                    all_lower_passed = false;
                    all_lower_passed_fair = false;
                    errors.push(format!("rate {rate} Hz: {e:#}"));
                }
            }
        }
    }

    // 3: fault reaction in real time.
    let mut reaction_json = serde_json::Map::new();
    if !s.skips("reaction") {
        for service in &s.reaction_services {
            log(format!(
                "reaction: SIGKILL {service} x{}",
                s.reaction_repeats
            ));
            match reaction::series(&s.config, &s.bin_dir, service, s.reaction_repeats) {
                Ok(series) => {
                    let ns: Vec<u32> = series
                        .reaction_ms
                        .iter()
                        .map(|ms| (ms * 1e6).clamp(0.0, u32::MAX as f64) as u32)
                        .collect();
                    let p = percentiles(&ns);
                    reaction_json.insert(
                        service.clone(),
                        json!({
                            "p50": p.map(|p| round(p.p50 / 1000.0, 2)),
                            "max": p.map(|p| round(p.max / 1000.0, 2)),
                            "n": series.reaction_ms.len(),
                            "failures": series.failures,
                        }),
                    );
                }
                Err(e) => errors.push(format!("reaction {service}: {e:#}")),
            }
        }
    }

    // 4: lockstep speed.
    let lockstep_rtf = if s.skips("lockstep") {
        Value::Null
    } else {
        log(format!("lockstep: {} s", s.lockstep_duration_s));
        match lockstep::rtf(&s.config, &s.bin_dir, s.lockstep_duration_s, 0.0) {
            Ok(rtf) => json!(round(rtf, 2)),
            Err(e) => {
                errors.push(format!("lockstep: {e:#}"));
                Value::Null
            }
        }
    };
    // Paced lockstep at factor 1 (the demo's default): the factor achieved over the same span.
    let paced_rtf = if s.skips("lockstep") {
        Value::Null
    } else {
        log(format!("paced lockstep: {} s", s.lockstep_duration_s));
        match lockstep::rtf(&s.config, &s.bin_dir, s.lockstep_duration_s, 1.0) {
            Ok(rtf) => json!(round(rtf, 4)),
            Err(e) => {
                errors.push(format!("paced lockstep: {e:#}"));
                Value::Null
            }
        }
    };

    // 5 (last part): the recorder.
    let (recorder_json, recorder_note) = if s.skips("recorder") {
        (Value::Null, "skipped".to_string())
    } else {
        log("recorder");
        match recorder::measure(
            &s.config,
            &s.bin_dir,
            &s.recorder_rates,
            s.recorder_duration_s,
        ) {
            Ok(v) => (
                v,
                "recorder CPU from /proc over the run; drops from its heartbeat".into(),
            ),
            Err(e) => (Value::Null, format!("{e:#}")),
        }
    };

    let (busy_percent, steal_percent) = ticks_at_start.shares(&procfs::cpu_ticks());
    json!({
        "latency_us": Value::Object(latency),
        "ratios": ratios_json,
        "iceoryx2_slower": slower,
        "hops": Value::Object(hops),
        "max_rate_hz": max_rate,
        "max_rate_hz_against_timer": max_rate_fair,
        "fair_miss_factor": floor::FAIR_MISS_FACTOR,
        "rates": rate_rows,
        "reaction_ms": Value::Object(reaction_json),
        "lockstep_rtf": lockstep_rtf,
        "paced_rtf": paced_rtf,
        "cpu_us_per_cycle": cpu_real,
        "cpu_us_per_cycle_variants": Value::Object(cpu_variants),
        "recorder": recorder_json,
        "recorder_note": recorder_note,
        "floor_us": floor_json,
        "floor_note": floor_note,
        "realtime": Value::Object(realtime),
        "duration_s": s.duration_s,
        "hops_duration_s": s.hops_duration_s,
        "settings": {
            "rate_hz": s.rate_hz, "chunk_s": s.chunk_s, "rates": s.rates,
            "rate_duration_s": s.rate_duration_s, "max_miss_rate": s.max_miss_rate,
            "reaction_repeats": s.reaction_repeats, "lockstep_duration_s": s.lockstep_duration_s,
            "recorder_rates": s.recorder_rates, "recorder_duration_s": s.recorder_duration_s,
        },
        "machine": machine,
        "machine_cpu_during_run": {
            "busy_percent": round(busy_percent, 1),
            "steal_percent": round(steal_percent, 1),
        },
        "loadavg_at_end": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim(),
        "command": s.command,
        "errors": errors,
    })
}

fn num(v: &Value) -> String {
    match v {
        Value::Number(n) => n.to_string(),
        Value::Null => "-".into(),
        other => other.to_string(),
    }
}

/// The report as a table for people.
pub fn human(report: &Value) -> String {
    let mut out = String::new();
    let m = &report["machine"];
    out += &format!(
        "machine: {} cores, {}, {}; load at start {}; CPU busy {}% (steal {}%) during the run\n\n",
        num(&m["cores"]),
        m["kernel"].as_str().unwrap_or("?"),
        m["cpu_model"].as_str().unwrap_or("?"),
        m["loadavg_at_start"].as_str().unwrap_or("?"),
        num(&report["machine_cpu_during_run"]["busy_percent"]),
        num(&report["machine_cpu_during_run"]["steal_percent"])
    );
    out += "sensor-to-actuator latency, us   p50     p99   p99.9     max  misses  cycles faults\n";
    for v in VARIANTS {
        let l = &report["latency_us"][v];
        out += &format!(
            "  {v:<30} {:>6} {:>7} {:>7} {:>7} {:>7} {:>7} {:>6}\n",
            num(&l["p50"]),
            num(&l["p99"]),
            num(&l["p999"]),
            num(&l["max"]),
            num(&l["misses"]),
            num(&l["cycles"]),
            num(&l["faults"])
        );
    }
    let f = &report["floor_us"];
    out += &format!(
        "  {:<30} {:>6} {:>7} {:>7} {:>7}   ({})\n",
        "floor (cyclictest wake-up)",
        num(&f["p50"]),
        num(&f["p99"]),
        num(&f["p999"]),
        num(&f["max"]),
        report["floor_note"].as_str().unwrap_or("")
    );
    if !f["late_fraction"].is_null() {
        out += &format!(
            "  {:<30} {:.3} % of bare wake-ups later than io's deadline\n",
            "",
            f["late_fraction"].as_f64().unwrap_or(0.0) * 100.0
        );
    }
    for (name, key) in [
        ("iceoryx2 / threads", "iceoryx2_vs_threads"),
        ("iceoryx2 / uds", "iceoryx2_vs_uds"),
    ] {
        let r = &report["ratios"][key];
        out += &format!(
            "  {name:<30} {:>6} {:>7} {:>7} {:>7}\n",
            num(&r["p50"]),
            num(&r["p99"]),
            num(&r["p999"]),
            num(&r["max"])
        );
    }
    if let Some(lines) = report["iceoryx2_slower"].as_array() {
        for line in lines {
            out += &format!("  note: {}\n", line.as_str().unwrap_or(""));
        }
    }
    out += &hops_table(report);
    out += &format!(
        "\nmaximum rate (miss rate < {}): {} Hz; against the bare timer (miss rate <= {} x its \
         late fraction at the same deadline): {} Hz\n",
        num(&report["settings"]["max_miss_rate"]),
        num(&report["max_rate_hz"]),
        num(&report["fair_miss_factor"]),
        num(&report["max_rate_hz_against_timer"])
    );
    if let Some(rows) = report["rates"].as_array() {
        for r in rows {
            out += &format!(
                "  {:>5} Hz: {} misses in {} cycles (timer late {}), p50 {} us, p99 {} us, \
                 max {} us\n",
                num(&r["rate_hz"]),
                num(&r["misses"]),
                num(&r["cycles"]),
                num(&r["timer_late_fraction"]),
                num(&r["latency_us"]["p50"]),
                num(&r["latency_us"]["p99"]),
                num(&r["latency_us"]["max"])
            );
        }
    }
    out += "\nreaction to SIGKILL in motion, ms (kill to first unpowered plant cycle)\n";
    if let Some(map) = report["reaction_ms"].as_object() {
        for (service, r) in map {
            out += &format!(
                "  {service:<12} p50 {:>6}  max {:>6}  n {}\n",
                num(&r["p50"]),
                num(&r["max"]),
                num(&r["n"])
            );
        }
    }
    out += &format!(
        "\nlockstep: {} simulated s per wall s as fast as possible, {} paced at factor 1\n",
        num(&report["lockstep_rtf"]),
        num(&report["paced_rtf"])
    );
    out += "\nCPU per cycle, us (from /proc over the latency windows)\n";
    if let Some(map) = report["cpu_us_per_cycle_variants"].as_object() {
        for (variant, per) in map {
            out += &format!("  {variant:<10} {per}\n");
        }
    }
    out += &format!(
        "\nrecorder: {} ({})\n",
        report["recorder"],
        report["recorder_note"].as_str().unwrap_or("")
    );
    if let Some(errors) = report["errors"].as_array()
        && !errors.is_empty()
    {
        out += "\nerrors:\n";
        for e in errors {
            out += &format!("  {}\n", e.as_str().unwrap_or(""));
        }
    }
    out
}

/// The per-hop breakdown as a table: a row per segment, mean, p50 and p99 per variant.
fn hops_table(report: &Value) -> String {
    let hops = &report["hops"];
    if hops
        .as_object()
        .is_none_or(|m| m.values().all(Value::is_null))
    {
        return String::new();
    }
    let mut out =
        String::from("\nwhere the time goes (tapped runs), us: mean / p50 / p99 per segment\n");
    out += &format!("  {:<16}", "segment");
    for v in VARIANTS {
        out += &format!(" {v:>24}");
    }
    out += "\n";
    let cell = |x: &Value| {
        format!(
            "{} / {} / {}",
            num(&x["mean"]),
            num(&x["p50"]),
            num(&x["p99"])
        )
    };
    for (k, (key, _)) in SEGMENTS.iter().enumerate() {
        out += &format!("  {key:<16}");
        for v in VARIANTS {
            out += &format!(" {:>24}", cell(&hops[v]["segments"][k]));
        }
        out += "\n";
    }
    out += &format!("  {:<16}", "latency (sum)");
    for v in VARIANTS {
        out += &format!(" {:>24}", cell(&hops[v]["latency_us"]));
    }
    out += "\n";
    out += &format!("  {:<16}", "cycles joined");
    for v in VARIANTS {
        out += &format!(
            " {:>24}",
            format!("{} of {}", num(&hops[v]["joined"]), num(&hops[v]["cycles"]))
        );
    }
    out += "\n";
    out
}
