//! The numbers of the session report: duration, range of motion, peak speed, tracking error and
//! current chatter per joint, the latched faults, what each stream lost, and the loop latency,
//! all computed from the recorded samples (SI units here; the page converts for people).

use ipc_types::{
    Command, ControlMode, Estimate, FaultCode, Header, MAX_JOINTS, NO_JOINT, SafetyStatus,
    command_flag_bits, truth_bits,
};

use super::{SessionData, Timed};

/// Everything the summary table, the fault table and the stream table show.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Joints of the robot as the samples say (0 without any sample).
    pub n_joints: usize,
    /// First and last cycle time in the recording (ns of the stack's time base), if any sample.
    pub span_ns: Option<(u64, u64)>,
    /// Cycle period: from the plant's clock, else the typical step of io's raw samples.
    pub period_ns: Option<u64>,
    /// io's raw samples, one per cycle that io ran.
    pub cycles: usize,
    /// Per joint.
    pub joints: Vec<JointSummary>,
    /// Every fault the supervisor latched, in order.
    pub faults: Vec<FaultRecord>,
    /// Intervals (cycle time, ns) during which the supervisor commanded the relay closed.
    pub relay_closed_spans: Vec<(u64, u64)>,
    /// Per recorded stream.
    pub streams: Vec<StreamSummary>,
    /// Samples the recorder received but could not write (its last status), if it published one.
    pub recorder_dropped: Option<u64>,
    /// Commands that missed io's output deadline / that io rejected during the recording.
    pub commands_missed: Option<u64>,
    pub commands_rejected: Option<u64>,
    /// Whether the stack ran in lockstep (from the session metadata, else the plant's ground
    /// truth).
    pub lockstep: Option<bool>,
    pub latency: Latency,
}

/// Range of motion and speed reached by one joint, from the estimator's referenced estimate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointSummary {
    /// Lowest and highest position, rad (m for a prismatic joint); `None` before referencing.
    pub position_range: Option<(f64, f64)>,
    /// Highest |velocity|, rad/s (m/s), and the cycle time at which it occurred.
    pub peak_speed: Option<(f64, u64)>,
    /// Highest |measured motor current|, A, from io's raw samples.
    pub peak_current_a: Option<f64>,
    /// Rms of reference minus estimated position while a trajectory was active, rad (m), over
    /// commands whose estimate of the same cycle is in the file; `None` without any.
    pub tracking_rms: Option<f64>,
    /// Rms of the change of the commanded current from one cycle to the next, A, over pairs
    /// of consecutive commands (same controller instance, consecutive sequence numbers) that
    /// both drive the motors (not passive): the vibration the patient feels and the motors heat
    /// from. `None` without any pair.
    pub current_chatter_a_rms: Option<f64>,
}

impl JointSummary {
    /// Range of motion reached: highest minus lowest position.
    pub fn range_of_motion(&self) -> Option<f64> {
        self.position_range.map(|(lo, hi)| hi - lo)
    }
}

/// One fault latch as the supervisor's status reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultRecord {
    /// Cycle time at which the fault was latched.
    pub t_ns: u64,
    /// [`FaultCode`] as recorded.
    pub code: u32,
    /// Joint index or [`NO_JOINT`].
    pub joint: u32,
    /// The measured value that tripped it (unit depends on the fault).
    pub value: f64,
}

impl FaultRecord {
    /// The decoded code, `None` for a value this version does not know.
    pub fn fault_code(&self) -> Option<FaultCode> {
        FaultCode::try_from(self.code).ok()
    }
    /// The stable name, or "unknown code N".
    pub fn name(&self) -> String {
        self.fault_code().map_or_else(
            || format!("unknown code {}", self.code),
            |c| c.name().into(),
        )
    }
    /// [`FaultCode::description`], or a sentence saying the code is unknown.
    pub fn description(&self) -> String {
        self.fault_code().map_or_else(
            || "a fault code this version of exoctl does not know".into(),
            |c| c.description().into(),
        )
    }
    /// The joint index, if the fault concerns one.
    pub fn joint_index(&self) -> Option<usize> {
        (self.joint != NO_JOINT).then_some(self.joint as usize)
    }
}

/// What one stream delivered and lost.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct StreamSummary {
    /// Recording topic name, e.g. "/exo/raw".
    pub topic: String,
    /// Samples of this stream in the file.
    pub in_file: u64,
    /// Samples missing between two consecutive ones of the same publisher instance, judged by
    /// their header sequence numbers.
    pub seq_gaps: u64,
    /// Samples whose sequence number did not advance within their instance (replayed or
    /// reordered).
    pub out_of_order: u64,
    /// Distinct publisher instances: more than one on a single-publisher topic means the
    /// publisher restarted.
    pub instances: u64,
    /// The recorder's own counts of samples received, sequence gaps and samples it could not
    /// write, if it reported them.
    pub recorder_received: Option<u64>,
    pub recorder_gaps: Option<u64>,
    pub recorder_dropped: Option<u64>,
}

/// Loop latency per cycle, from recorder times (see [`loop_latency`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Latency {
    /// Per cycle with both samples: the amplifier output's log time minus the raw sample's, µs.
    pub raw_to_output_us: Vec<f64>,
    /// Per cycle (real-time runs only, where cycle times are CLOCK_MONOTONIC like the
    /// recorder's log times): the amplifier output's log time minus the cycle instant, µs.
    /// Empty where the two clocks differ (lockstep: cycle time is plant time).
    pub cycle_to_output_us: Vec<f64>,
    /// Cycles with a raw sample but no amplifier output of the same cycle time in the file.
    pub without_output: usize,
}

/// The `q`-quantile (0..=1) of `values`, nearest rank.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = ((q.clamp(0.0, 1.0) * sorted.len() as f64).ceil() as usize).max(1);
    sorted.get(rank - 1).copied()
}

/// Counts a stream's sequence gaps, replays and publisher instances from its headers. Each
/// instance is judged on its own, so interleaved publishers (the event topic has one per
/// server) and restarts are not gaps.
pub fn tally<'a>(topic: &str, headers: impl IntoIterator<Item = &'a Header>) -> StreamSummary {
    let mut s = StreamSummary {
        topic: topic.to_string(),
        ..StreamSummary::default()
    };
    // (instance, newest seq): a handful of instances at most.
    let mut newest: Vec<(u64, u64)> = Vec::new();
    for h in headers {
        s.in_file += 1;
        match newest
            .iter_mut()
            .find(|(instance, _)| *instance == h.instance)
        {
            None => newest.push((h.instance, h.seq)),
            Some((_, last)) if h.seq <= *last => s.out_of_order += 1,
            Some((_, last)) => {
                s.seq_gaps += h.seq - *last - 1;
                *last = h.seq;
            }
        }
    }
    s.instances = newest.len() as u64;
    s
}

fn headers<T>(v: &[Timed<T>], header: impl Fn(&T) -> &Header) -> impl Iterator<Item = &Header> {
    v.iter().map(move |t| header(&t.sample))
}

/// Per cycle time present in both io's raw stream and io's amplifier output stream:
/// - the amplifier output's recorder log time minus the raw sample's: how long io's sample
///   took to become an amplifier output (estimator, controller, io's wait and output step),
///   on the recorder's clock. Both stamps come from the same subscriber process, so its own
///   wake-up delay largely cancels; a difference below zero (a batch received out of order)
///   counts as 0.
/// - if `same_clock` (cycle times are the recorder's CLOCK_MONOTONIC: real-time runs), the
///   amplifier output's log time minus the cycle instant: an upper bound of the time from the
///   cycle instant to io's output, the recorder's receive delay included.
pub fn loop_latency(data: &SessionData, same_clock: bool) -> Latency {
    let mut latency = Latency::default();
    // Both streams are in cycle order within one io instance; match by cycle time with a merge.
    let mut amp = data.amp.iter().peekable();
    for raw in &data.raw {
        let t = raw.sample.header.t_ns;
        while amp.peek().is_some_and(|a| a.sample.header.t_ns < t) {
            amp.next();
        }
        match amp.peek() {
            Some(a) if a.sample.header.t_ns == t => {
                let dt = a.log_time_ns.saturating_sub(raw.log_time_ns);
                latency.raw_to_output_us.push(dt as f64 * 1e-3);
                if same_clock {
                    let dt = a.log_time_ns.saturating_sub(t);
                    latency.cycle_to_output_us.push(dt as f64 * 1e-3);
                }
                amp.next();
            }
            _ => latency.without_output += 1,
        }
    }
    // A clock mismatch (a recording from a setup whose cycle time is not CLOCK_MONOTONIC)
    // shows as absurd values: then the second measure says nothing.
    if quantile(&latency.cycle_to_output_us, 0.5).is_some_and(|m| m > 1e6) {
        latency.cycle_to_output_us.clear();
    }
    latency
}

/// Intervals during which consecutive statuses said the relay was commanded closed.
pub fn relay_closed_spans(status: &[Timed<SafetyStatus>], end_ns: u64) -> Vec<(u64, u64)> {
    let mut spans = Vec::new();
    let mut open_at: Option<u64> = None;
    for s in status {
        let t = s.sample.header.t_ns;
        match (open_at, s.sample.relay_closed == 1) {
            (None, true) => open_at = Some(t),
            (Some(start), false) => {
                spans.push((start, t));
                open_at = None;
            }
            _ => {}
        }
    }
    if let Some(start) = open_at {
        let last = status.last().map_or(start, |s| s.sample.header.t_ns);
        spans.push((start, end_ns.max(last)));
    }
    spans
}

/// Every fault latch in the status stream: a nonzero fault that differs from the previous
/// status's fault, or the same code latched again at a new time.
pub fn faults(status: &[Timed<SafetyStatus>]) -> Vec<FaultRecord> {
    let mut out: Vec<FaultRecord> = Vec::new();
    let mut previous: Option<(u32, u64)> = None;
    for s in status {
        let st = &s.sample;
        let key = (st.fault, st.fault_t_ns);
        if st.fault != 0 && previous != Some(key) {
            out.push(FaultRecord {
                t_ns: if st.fault_t_ns != 0 {
                    st.fault_t_ns
                } else {
                    st.header.t_ns
                },
                code: st.fault,
                joint: st.fault_joint,
                value: st.fault_value,
            });
        }
        previous = Some(key);
    }
    out
}

/// Joints the samples describe (at most [`MAX_JOINTS`]).
pub fn joint_count(data: &SessionData) -> usize {
    let from_raw = data.raw.iter().map(|r| r.sample.n_joints);
    let from_est = data.estimate.iter().map(|e| e.sample.n_joints);
    let from_cmd = data.command.iter().map(|c| c.sample.n_joints);
    from_raw
        .chain(from_est)
        .chain(from_cmd)
        .max()
        .map_or(0, |n| (n as usize).min(MAX_JOINTS))
}

/// First and last cycle time over the streams of the control loop (the recorder's own status is
/// left out: its stamp is the newest sample it had written, not a cycle of its own).
pub fn span_ns(data: &SessionData) -> Option<(u64, u64)> {
    let mut lo = u64::MAX;
    let mut hi = 0;
    let mut any = false;
    let mut see = |first: Option<u64>, last: Option<u64>| {
        if let (Some(a), Some(b)) = (first, last) {
            lo = lo.min(a);
            hi = hi.max(b);
            any = true;
        }
    };
    macro_rules! stream {
        ($v:expr) => {
            see(
                $v.first().map(|s| s.sample.header.t_ns),
                $v.last().map(|s| s.sample.header.t_ns),
            )
        };
    }
    stream!(data.hw_sensors);
    stream!(data.amp);
    stream!(data.safety_out);
    stream!(data.raw);
    stream!(data.estimate);
    stream!(data.command);
    stream!(data.status);
    stream!(data.clock);
    stream!(data.truth);
    any.then_some((lo, hi.max(lo)))
}

/// The cycle period: the plant's clock says it; otherwise the median step of io's raw samples.
pub fn period_ns(data: &SessionData) -> Option<u64> {
    if let Some(p) = data
        .clock
        .iter()
        .map(|c| c.sample.period_ns)
        .find(|&p| p > 0)
    {
        return Some(p);
    }
    let mut steps: Vec<u64> = data
        .raw
        .windows(2)
        .map(|w| {
            w[1].sample
                .header
                .t_ns
                .saturating_sub(w[0].sample.header.t_ns)
        })
        .filter(|&d| d > 0)
        .collect();
    if steps.is_empty() {
        return None;
    }
    steps.sort_unstable();
    Some(steps[steps.len() / 2])
}

/// Fills in [`JointSummary::tracking_rms`] and [`JointSummary::current_chatter_a_rms`] from
/// the command stream (and, for tracking, the estimate of the same cycle time; both streams
/// are in cycle order, so they are matched with a merge).
pub fn tracking_and_chatter(
    commands: &[Timed<Command>],
    estimates: &[Timed<Estimate>],
    joints: &mut [JointSummary],
) {
    let n = joints.len().min(MAX_JOINTS);
    let mut tracking = ([0.0f64; MAX_JOINTS], 0u64);
    let mut chatter = ([0.0f64; MAX_JOINTS], 0u64);
    let driving = |c: &Command| c.mode != ControlMode::Passive.as_u32();
    let mut est = estimates.iter().peekable();
    let mut previous: Option<&Command> = None;
    for c in commands.iter().map(|c| &c.sample) {
        if let Some(p) = previous
            && p.header.instance == c.header.instance
            && p.header.seq.wrapping_add(1) == c.header.seq
            && driving(p)
            && driving(c)
        {
            chatter.1 += 1;
            for j in 0..n {
                chatter.0[j] += (c.current_a[j] - p.current_a[j]).powi(2);
            }
        }
        previous = Some(c);
        if c.flags & command_flag_bits::TRAJECTORY_ACTIVE == 0 {
            continue;
        }
        let t = c.header.t_ns;
        while est.peek().is_some_and(|e| e.sample.header.t_ns < t) {
            est.next();
        }
        if let Some(e) = est.peek().filter(|e| e.sample.header.t_ns == t) {
            tracking.1 += 1;
            for j in 0..n {
                tracking.0[j] += (c.q_ref[j] - e.sample.q[j]).powi(2);
            }
        }
    }
    let rms = |(sum, count): &([f64; MAX_JOINTS], u64), j: usize| {
        (*count > 0)
            .then(|| (sum[j] / *count as f64).sqrt())
            .filter(|v| v.is_finite())
    };
    for (j, js) in joints.iter_mut().enumerate().take(n) {
        js.tracking_rms = rms(&tracking, j);
        js.current_chatter_a_rms = rms(&chatter, j);
    }
}

/// Computes the whole summary.
pub fn summarize(data: &SessionData) -> Summary {
    let n = joint_count(data);
    let span = span_ns(data);
    let mut joints = vec![JointSummary::default(); n];
    for e in data.estimate.iter().filter(|e| e.sample.referenced == 1) {
        let est = &e.sample;
        for (j, js) in joints
            .iter_mut()
            .enumerate()
            .take((est.n_joints as usize).min(n))
        {
            let (q, qd) = (est.q[j], est.qd[j]);
            if q.is_finite() {
                js.position_range = Some(match js.position_range {
                    None => (q, q),
                    Some((lo, hi)) => (lo.min(q), hi.max(q)),
                });
            }
            if qd.is_finite() && js.peak_speed.is_none_or(|(peak, _)| qd.abs() > peak) {
                js.peak_speed = Some((qd.abs(), est.header.t_ns));
            }
        }
    }
    for r in &data.raw {
        for (j, js) in joints
            .iter_mut()
            .enumerate()
            .take((r.sample.n_joints as usize).min(n))
        {
            let i = r.sample.current_measured_a[j].abs();
            if i.is_finite() && js.peak_current_a.is_none_or(|p| i > p) {
                js.peak_current_a = Some(i);
            }
        }
    }

    tracking_and_chatter(&data.command, &data.estimate, &mut joints);

    let mut streams = vec![
        tally("/exo/hw/sensors", headers(&data.hw_sensors, |s| &s.header)),
        tally("/exo/hw/amp", headers(&data.amp, |s| &s.header)),
        tally(
            "/exo/hw/safety_out",
            headers(&data.safety_out, |s| &s.header),
        ),
        tally("/exo/raw", headers(&data.raw, |s| &s.header)),
        tally("/exo/estimate", headers(&data.estimate, |s| &s.header)),
        tally("/exo/command", headers(&data.command, |s| &s.header)),
        tally("/exo/safety", headers(&data.status, |s| &s.header)),
        tally("/exo/sim/clock", headers(&data.clock, |s| &s.header)),
        tally("/exo/sim/truth", headers(&data.truth, |s| &s.header)),
        tally(
            "/exo/recorder/status",
            headers(&data.recorder, |s| &s.header),
        ),
    ];
    for other in &data.other_streams {
        streams.push(tally(&other.topic, &other.headers));
    }
    for count in &data.recorder_counts {
        match streams.iter_mut().find(|s| s.topic == count.topic) {
            Some(s) => {
                s.recorder_received = Some(count.received);
                s.recorder_gaps = Some(count.gaps);
                s.recorder_dropped = Some(count.dropped);
            }
            None => streams.push(StreamSummary {
                topic: count.topic.clone(),
                recorder_received: Some(count.received),
                recorder_gaps: Some(count.gaps),
                recorder_dropped: Some(count.dropped),
                ..StreamSummary::default()
            }),
        }
    }
    // A stream that is neither in the file nor counted by the recorder was not part of this
    // session (e.g. the plant's topics on real hardware).
    streams.retain(|s| s.in_file > 0 || s.recorder_received.is_some());

    // The session metadata (the deployment's configuration) first; else the plant's flag.
    let lockstep = data.lockstep.or_else(|| {
        data.truth
            .first()
            .map(|t| t.sample.flags & truth_bits::LOCKSTEP != 0)
    });
    let counter_delta = |f: fn(&ipc_types::RawSensors) -> u64| -> Option<u64> {
        let first = data.raw.first()?;
        let last = data.raw.last()?;
        // Counters restart with io; across a restart, count from the restarted value.
        let same = first.sample.header.instance == last.sample.header.instance;
        Some(if same {
            f(&last.sample).saturating_sub(f(&first.sample))
        } else {
            f(&last.sample)
        })
    };

    Summary {
        n_joints: n,
        span_ns: span,
        period_ns: period_ns(data),
        cycles: data.raw.len(),
        joints,
        faults: faults(&data.status),
        relay_closed_spans: relay_closed_spans(&data.status, span.map_or(0, |s| s.1)),
        streams,
        recorder_dropped: data.recorder.last().map(|r| r.sample.dropped),
        commands_missed: counter_delta(|r| r.commands_missed),
        commands_rejected: counter_delta(|r| r.commands_rejected),
        lockstep,
        latency: loop_latency(data, lockstep == Some(false)),
    }
}

impl Summary {
    /// Seconds from the first to the last cycle time.
    pub fn duration_s(&self) -> f64 {
        self.span_ns.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9)
    }
    /// Seconds during which the relay was commanded closed.
    pub fn relay_closed_s(&self) -> f64 {
        self.relay_closed_spans
            .iter()
            .map(|(a, b)| b.saturating_sub(*a) as f64 * 1e-9)
            .sum()
    }
    /// Samples lost over all streams, by sequence gaps in the file.
    pub fn total_seq_gaps(&self) -> u64 {
        self.streams.iter().map(|s| s.seq_gaps).sum()
    }
}
