//! `exoctl probe`: measures how late this machine wakes io's real-time thread, in a process of
//! its own with io's real-time settings, before a stack runs, and sets the figures beside what a
//! run then saw.
//!
//! The services used to run the probe themselves at start-up, all at once, on the one CPU the
//! stages share while the others lock and fault in their memory: it measured the stack's start
//! (wake-ups up to 152 ms late on a quiet machine) and not the machine. `exoctl up --realtime`
//! and `exoctl demo --realtime` run `exoctl probe --json` as a child before they start the
//! stack; on the control PC the operator runs `exoctl probe` with the stack stopped.

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use exo_config::LoadedConfig;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use service_common::wakeup_probe::{ProbeVerdict, WakeupProbe};

/// The stage whose real-time settings the probe takes: io holds the cycle's deadline (and the
/// CPU idle latency request), so its wake-ups are the ones the staleness budget is about.
pub const PROBED_AS: &str = "io";

/// What one probe process measured, as it prints it (`exoctl probe --json`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MachineProbe {
    pub wakeups: u32,
    pub duration_ns: u64,
    pub p50_late_ns: u64,
    pub p99_late_ns: u64,
    pub max_late_ns: u64,
    pub over_budget: u32,
    pub budget_ns: u64,
    /// The real-time settings it ran with (io's, as far as this machine permits them).
    pub realtime: String,
    /// True if every setting io asks for was in effect.
    pub realtime_complete: bool,
}

impl MachineProbe {
    pub fn new(p: &WakeupProbe, realtime: String, realtime_complete: bool) -> Self {
        Self {
            wakeups: p.wakeups,
            duration_ns: p.duration_ns,
            p50_late_ns: p.p50_late_ns,
            p99_late_ns: p.p99_late_ns,
            max_late_ns: p.max_late_ns,
            over_budget: p.over_budget,
            budget_ns: p.budget_ns,
            realtime,
            realtime_complete,
        }
    }

    pub fn figures(&self) -> WakeupProbe {
        WakeupProbe {
            wakeups: self.wakeups,
            duration_ns: self.duration_ns,
            p50_late_ns: self.p50_late_ns,
            p99_late_ns: self.p99_late_ns,
            max_late_ns: self.max_late_ns,
            over_budget: self.over_budget,
            budget_ns: self.budget_ns,
        }
    }

    /// One line for the operator: the figures, and the settings they were measured under.
    pub fn describe(&self) -> String {
        let settings = if self.realtime_complete {
            format!("io's real-time settings: {}", self.realtime)
        } else {
            format!(
                "io's real-time settings only in part, so a deployment with all of them may wake \
                 earlier: {}",
                self.realtime
            )
        };
        format!(
            "wake-up probe before the stack ({settings}): {}",
            self.figures().describe()
        )
    }

    /// The figures as JSON in milliseconds (`wake_up_probe` of the demo's summary).
    pub fn to_json(&self) -> Value {
        let mut v = crate::status::probe_json(&self.figures());
        v["realtime"] = json!(self.realtime);
        v["realtime_complete"] = json!(self.realtime_complete);
        v
    }
}

/// `exoctl probe`: applies io's real-time settings to this process, measures for
/// `realtime.probe_ms` and prints the result (one JSON object with `json`). Refused while a
/// stack of the deployment runs (the probe would take io's CPU at io's priority) and where the
/// configuration gives it nothing to measure.
pub fn run(config_path: &Path, loaded: &LoadedConfig, as_json: bool) -> Result<i32> {
    let config = &loaded.config;
    if !config.timing().is_real_time() {
        bail!(
            "{}: the stack runs in simulated time (lockstep), where no cycle waits for the wall \
             clock: the probe measures under the settings of a real-time deployment (a hardware \
             `io.backend`, or `sim.mode = \"realtime\"`; `exoctl up --sim --realtime` and \
             `exoctl demo --realtime` probe by themselves)",
            config_path.display()
        );
    }
    if config.realtime.probe_ms == 0 {
        bail!(
            "{}: key `realtime.probe_ms` has value 0, which turns the probe off: give it the \
             length of the measurement, 1 to 10000 ms",
            config_path.display()
        );
    }
    crate::ensure_no_stack_running(loaded)
        .context("the probe would run at io's priority on io's CPU beside the stack")?;
    let report = service_common::realtime::apply(PROBED_AS, config);
    let period_ns = config.cycle.period_ns();
    let budget_ns = config.supervisor.max_stale_cycles * period_ns;
    let figures = service_common::wakeup_probe::measure(
        Duration::from_millis(config.realtime.probe_ms),
        period_ns,
        budget_ns,
    );
    let probe = MachineProbe::new(&figures, report.to_string(), report.complete());
    if as_json {
        exoctl::outln!("{}", serde_json::to_string(&probe)?);
    } else {
        exoctl::outln!("{}", probe.describe());
    }
    Ok(0)
}

/// Runs `exoctl probe --json` on `config` (the stack's effective configuration) in a child
/// process and reads its result, waiting at most the probe's length and ten seconds more (then
/// the child is killed). exoctl itself keeps its own scheduling.
pub fn measure_in_child(config: &Path, probe_ms: u64) -> Result<MachineProbe> {
    let exe = std::env::current_exe().context("finding exoctl's own executable")?;
    let mut child = Command::new(&exe)
        .arg("--config")
        .arg(config)
        .args(["probe", "--json"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {} probe", exe.display()))?;
    let limit = Duration::from_millis(probe_ms) + Duration::from_secs(10);
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().context("waiting for the probe")? {
            break status;
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            bail!("the wake-up probe did not finish in {limit:?}; it was ended");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // The output is one short line and the error a few: neither fills a pipe, so reading
    // after the exit cannot block the child.
    let (mut out, mut err) = (String::new(), String::new());
    if let Some(mut o) = child.stdout.take() {
        o.read_to_string(&mut out).context("reading the probe")?;
    }
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    if !status.success() {
        bail!("the wake-up probe failed ({status}): {}", err.trim());
    }
    parse(&out)
}

/// The result line of `exoctl probe --json`.
pub fn parse(out: &str) -> Result<MachineProbe> {
    serde_json::from_str(out.trim()).with_context(|| {
        format!(
            "the wake-up probe's output is not its JSON: {:?}",
            out.trim()
        )
    })
}

/// The worst lateness a run showed, beside the probe's: the run's figure is the larger of the
/// plant's latest wake-up and the longest gap in the cycle (`StallWatch`).
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeAndRun {
    pub probe_max_late_ns: u64,
    pub run_worst_late_ns: u64,
    /// Where the run's worst lateness showed.
    pub run_worst_in: Option<&'static str>,
    pub budget_ns: u64,
    /// `as_probed`, `worse_than_probed` or `better_than_probed`, by the verdicts against the
    /// budget (not by the bare figures: a run of minutes sees more than a probe of seconds).
    pub agreement: &'static str,
    pub text: String,
}

/// Sets the probe beside the run's worst lateness.
pub fn compare(
    probe: &WakeupProbe,
    run_worst_late_ns: u64,
    run_worst_in: Option<&'static str>,
) -> ProbeAndRun {
    let budget_ns = probe.budget_ns;
    let before = probe.verdict();
    let during = ProbeVerdict::of(run_worst_late_ns, budget_ns);
    let ms = |ns: u64| ns as f64 * 1e-6;
    let (agreement, judgement) = match during.cmp(&before) {
        std::cmp::Ordering::Equal => ("as_probed", "as the probe foretold"),
        std::cmp::Ordering::Greater => (
            "worse_than_probed",
            "worse than the probe foretold: the machine was busier during the run (the stack's \
             own load, or other work) than before it",
        ),
        std::cmp::Ordering::Less => (
            "better_than_probed",
            "better than the probe foretold: the probe met a passing stall",
        ),
    };
    let place = run_worst_in.map_or(String::new(), |w| format!(" (in {w})"));
    ProbeAndRun {
        probe_max_late_ns: probe.max_late_ns,
        run_worst_late_ns,
        run_worst_in,
        budget_ns,
        agreement,
        text: format!(
            "the probe saw wake-ups up to {:.2} ms late, the run up to {:.2} ms{place}, against \
             a staleness budget of {:.1} ms: {judgement}",
            ms(probe.max_late_ns),
            ms(run_worst_late_ns),
            ms(budget_ns)
        ),
    }
}

impl ProbeAndRun {
    pub fn to_json(&self) -> Value {
        let ms = |ns: u64| ns as f64 * 1e-6;
        json!({
            "probe_max_late_ms": ms(self.probe_max_late_ns),
            "run_worst_late_ms": ms(self.run_worst_late_ns),
            "run_worst_in": self.run_worst_in,
            "stale_budget_ms": ms(self.budget_ns),
            "agreement": self.agreement,
            "text": self.text,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn probe(max_late_ns: u64) -> WakeupProbe {
        WakeupProbe::from_lateness(&mut [20_000, 30_000, max_late_ns], 2_000_000_000, 3 * MS)
    }

    #[test]
    fn a_run_as_quiet_as_the_probe_agrees_with_it() {
        let c = compare(&probe(100_000), 400_000, Some("the plant's own wake-up"));
        assert_eq!(c.agreement, "as_probed");
        assert_eq!(c.run_worst_late_ns, 400_000);
        assert!(
            c.text.starts_with(
                "the probe saw wake-ups up to 0.10 ms late, the run up to 0.40 ms (in the \
                 plant's own wake-up), against a staleness budget of 3.0 ms: as the probe"
            ),
            "{}",
            c.text
        );
    }

    #[test]
    fn a_run_that_stalled_past_the_budget_after_a_quiet_probe_is_worse_than_probed() {
        let c = compare(
            &probe(100_000),
            5 * MS,
            Some("io's output to the amplifiers"),
        );
        assert_eq!(c.agreement, "worse_than_probed");
        assert!(c.text.contains("busier during the run"), "{}", c.text);
        let v = c.to_json();
        assert_eq!(v["run_worst_late_ms"], 5.0);
        assert_eq!(v["stale_budget_ms"], 3.0);
        assert_eq!(v["agreement"], "worse_than_probed");
    }

    #[test]
    fn a_probe_that_met_a_stall_the_run_did_not_is_better_than_probed() {
        let c = compare(&probe(152 * MS), 200_000, None);
        assert_eq!(c.agreement, "better_than_probed");
        assert!(!c.text.contains("(in "), "{}", c.text);
    }

    #[test]
    fn the_probe_travels_from_the_child_as_json() {
        let p = MachineProbe::new(&probe(2 * MS), "SCHED_FIFO priority 90".into(), true);
        let line = serde_json::to_string(&p).expect("json");
        assert_eq!(parse(&format!("{line}\n")).expect("parsed"), p);
        assert!(parse("exoctl: something else").is_err());
        let v = p.to_json();
        assert_eq!(v["max_late_ms"], 2.0);
        assert_eq!(v["verdict"], "close_to_budget");
        assert_eq!(v["realtime_complete"], true);
        assert!(p.describe().contains("io's real-time settings: SCHED_FIFO"));
    }
}
