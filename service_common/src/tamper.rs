//! Message-fault injection in a service's shell (test benches only): applies the active
//! [`TamperRequest`] to each outgoing sample — corrupt a value, freeze, silence, replay,
//! reorder, age, drop — so that the consumers' validation is exercised against the real
//! binaries. The service's core never sees it; it is opened only where the deployment sets
//! `sim.fault_injection`.

use ipc_topics::StackService;
use std::cell::RefCell;

use anyhow::Result;
use cycle::TxPort;
use iceoryx2::node::Node;
use ipc_topics::requests::RequestService;
use ipc_types::tamper::{TamperRequest, TamperResponse, tamper_kind, tamper_stream};
use ipc_types::{
    AmpOutputs, Command, Estimate, Header, MAX_JOINTS, RawSensors, RejectReason, SafetyOutputs,
    SafetyStatus,
};

use crate::Server;

/// A sample the tamper can change: its header and one value per joint.
pub trait Tamperable: Copy {
    fn header_mut(&mut self) -> &mut Header;
    /// Replaces the joint's value (the one a consumer acts on) by `value`.
    fn set_value(&mut self, joint: usize, value: f64);
    /// Adds `delta` to the joint's value.
    fn add_value(&mut self, joint: usize, delta: f64);
}

impl Tamperable for RawSensors {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn set_value(&mut self, joint: usize, value: f64) {
        self.q_pot[joint] = value;
        self.q_encoder_rel[joint] = value;
    }
    fn add_value(&mut self, joint: usize, delta: f64) {
        self.q_encoder_rel[joint] += delta;
    }
}

impl Tamperable for Estimate {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn set_value(&mut self, joint: usize, value: f64) {
        self.q[joint] = value;
    }
    fn add_value(&mut self, joint: usize, delta: f64) {
        self.q[joint] += delta;
    }
}

impl Tamperable for Command {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn set_value(&mut self, joint: usize, value: f64) {
        self.current_a[joint] = value;
    }
    fn add_value(&mut self, joint: usize, delta: f64) {
        self.current_a[joint] += delta;
    }
}

impl Tamperable for AmpOutputs {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn set_value(&mut self, joint: usize, value: f64) {
        self.current_a[joint] = value;
    }
    fn add_value(&mut self, joint: usize, delta: f64) {
        self.current_a[joint] += delta;
    }
}

impl Tamperable for SafetyStatus {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    /// The state code: a consumer must not read an unknown code as "enabled".
    fn set_value(&mut self, _joint: usize, value: f64) {
        self.state = if value.is_finite() && value >= 0.0 && value < f64::from(u32::MAX) {
            value as u32
        } else {
            u32::MAX
        };
        self.fault_value = value;
    }
    fn add_value(&mut self, _joint: usize, delta: f64) {
        self.fault_value += delta;
    }
}

impl Tamperable for SafetyOutputs {
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    /// The relay command: anything but 0 or 1 must not close the relay.
    fn set_value(&mut self, _joint: usize, value: f64) {
        self.relay_close = if value.is_finite() && value >= 0.0 && value < f64::from(u32::MAX) {
            value as u32
        } else {
            u32::MAX
        };
    }
    fn add_value(&mut self, _joint: usize, _delta: f64) {}
}

/// What to publish in place of one outgoing sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TamperOutput<P> {
    /// Publish this (possibly changed) sample.
    One(P),
    /// Publish both, in this order (reordering).
    Two(P, P),
    /// Publish nothing.
    Nothing,
}

impl<P> TamperOutput<P> {
    /// Sends what is to be published, in order, with `send`.
    pub fn send_each(self, mut send: impl FnMut(&P) -> Result<()>) -> Result<()> {
        match self {
            TamperOutput::One(s) => send(&s),
            TamperOutput::Two(a, b) => {
                send(&a)?;
                send(&b)
            }
            TamperOutput::Nothing => Ok(()),
        }
    }
}

/// The active message fault of one stream and the samples it needs to remember.
#[derive(Debug, Clone, Copy)]
pub struct StreamTamper<P> {
    active: Option<TamperRequest>,
    /// Samples affected so far.
    affected: u32,
    /// Samples seen since the fault started (SKIP_EVERY).
    seen: u32,
    previous: Option<P>,
    held: Option<P>,
    frozen: Option<P>,
}

impl<P> Default for StreamTamper<P> {
    fn default() -> Self {
        Self {
            active: None,
            affected: 0,
            seen: 0,
            previous: None,
            held: None,
            frozen: None,
        }
    }
}

impl<P: Tamperable> StreamTamper<P> {
    /// Replaces the active fault (CLEAR removes it).
    pub fn set(&mut self, request: TamperRequest) {
        *self = Self {
            active: (request.kind != tamper_kind::CLEAR).then_some(request),
            previous: self.previous,
            ..Self::default()
        };
    }

    /// True while a HANG is due at cycle time `t_ns`.
    pub fn hangs_at(&self, t_ns: u64) -> bool {
        self.active
            .is_some_and(|r| r.kind == tamper_kind::HANG && t_ns >= r.at_ns)
    }

    /// True while PULSE_FAST is active at `t_ns`.
    pub fn pulses_fast_at(&self, t_ns: u64) -> bool {
        self.active
            .is_some_and(|r| r.kind == tamper_kind::PULSE_FAST && t_ns >= r.at_ns)
    }

    /// Applies the active fault to the outgoing `sample`.
    pub fn apply(&mut self, sample: P) -> TamperOutput<P> {
        let mut sample = sample;
        let previous = self.previous.replace(sample);
        let Some(r) = self.active else {
            return TamperOutput::One(sample);
        };
        let t = sample.header_mut().t_ns;
        if t < r.at_ns {
            return TamperOutput::One(sample);
        }
        if r.count != 0 && self.affected >= r.count && r.kind != tamper_kind::SKIP_EVERY {
            // Done; a sample held back for reordering still goes out.
            return match self.held.take() {
                Some(h) => TamperOutput::Two(sample, h),
                None => TamperOutput::One(sample),
            };
        }
        let joint = (r.joint as usize).min(MAX_JOINTS - 1);
        self.seen += 1;
        let out = match r.kind {
            tamper_kind::NAN => {
                sample.set_value(joint, f64::NAN);
                TamperOutput::One(sample)
            }
            tamper_kind::INF => {
                sample.set_value(joint, f64::INFINITY);
                TamperOutput::One(sample)
            }
            tamper_kind::HUGE => {
                sample.set_value(joint, r.magnitude);
                TamperOutput::One(sample)
            }
            tamper_kind::OFFSET => {
                sample.add_value(joint, r.magnitude);
                TamperOutput::One(sample)
            }
            tamper_kind::FREEZE => TamperOutput::One(*self.frozen.get_or_insert(sample)),
            tamper_kind::SILENCE | tamper_kind::HANG => TamperOutput::Nothing,
            tamper_kind::REPLAY => TamperOutput::One(previous.unwrap_or(sample)),
            tamper_kind::REORDER => match self.held.take() {
                Some(h) => TamperOutput::Two(sample, h),
                None => {
                    self.held = Some(sample);
                    TamperOutput::Nothing
                }
            },
            tamper_kind::STALE => {
                let age_ns = (r.magnitude.max(0.0) * 1e9) as u64;
                let h = sample.header_mut();
                h.t_ns = h.t_ns.saturating_sub(age_ns);
                TamperOutput::One(sample)
            }
            tamper_kind::SKIP => TamperOutput::Nothing,
            tamper_kind::SKIP_EVERY => {
                if r.count > 0 && self.seen.is_multiple_of(r.count) {
                    TamperOutput::Nothing
                } else {
                    return TamperOutput::One(sample);
                }
            }
            // PULSE_FAST changes the watchdog level in the supervisor's shell; others pass.
            _ => TamperOutput::One(sample),
        };
        self.affected += 1;
        out
    }
}

/// Validates a request for a service with `streams` outputs (1 or 2) and `n_joints` joints.
pub fn check_request(
    request: &TamperRequest,
    streams: u32,
    n_joints: usize,
) -> Result<(), RejectReason> {
    if tamper_kind::name(request.kind).is_none() {
        return Err(RejectReason::InvalidRequest);
    }
    if request.stream >= streams {
        return Err(RejectReason::OutOfRange);
    }
    if request.kind != tamper_kind::CLEAR && request.joint as usize >= n_joints {
        return Err(RejectReason::OutOfRange);
    }
    if request.kind == tamper_kind::SKIP_EVERY && request.count < 2 {
        return Err(RejectReason::OutOfRange);
    }
    if request.kind == tamper_kind::PULSE_FAST && request.stream != tamper_stream::SECONDARY {
        return Err(RejectReason::InvalidRequest);
    }
    if !request.magnitude.is_finite() {
        return Err(RejectReason::InvalidRequest);
    }
    Ok(())
}

/// The tamper port of one service: a request server (only with `sim.fault_injection`) and the
/// faults of its one or two output streams. Shared by reference between the process's shell
/// (which serves the requests) and the tampered output ports of its cycle ([`Tamper::primary`],
/// [`Tamper::secondary`]): the streams sit in cells, each borrowed only for one sample.
#[derive(Debug)]
pub struct Tamper<S: RequestService<Request = TamperRequest, Response = TamperResponse>, A, B> {
    server: Option<Server<S>>,
    n_joints: usize,
    streams: u32,
    primary: RefCell<StreamTamper<A>>,
    secondary: RefCell<StreamTamper<B>>,
}

impl<S, A, B> Tamper<S, A, B>
where
    S: RequestService<Request = TamperRequest, Response = TamperResponse>,
    A: Tamperable,
    B: Tamperable,
{
    /// Opens the request server if `enabled`; otherwise the tamper does nothing, ever.
    pub fn open(
        node: &Node<StackService>,
        enabled: bool,
        n_joints: usize,
        streams: u32,
    ) -> Result<Self> {
        let server = if enabled {
            Some(Server::<S>::open(node)?)
        } else {
            None
        };
        Ok(Self {
            server,
            n_joints,
            streams,
            primary: RefCell::default(),
            secondary: RefCell::default(),
        })
    }

    /// Serves pending requests (cheap when there are none). Returns the accepted ones for the
    /// log.
    pub fn serve(&self) -> Result<Option<TamperRequest>> {
        let Some(server) = &self.server else {
            return Ok(None);
        };
        let mut accepted = None;
        let (n_joints, streams) = (self.n_joints, self.streams);
        server.serve(|req| match check_request(req, streams, n_joints) {
            Ok(()) => {
                if req.stream == tamper_stream::SECONDARY {
                    self.secondary.borrow_mut().set(*req);
                } else {
                    self.primary.borrow_mut().set(*req);
                }
                accepted = Some(*req);
                TamperResponse {
                    accepted: 1,
                    reason: 0,
                }
            }
            Err(reason) => TamperResponse {
                accepted: 0,
                reason: reason.as_u32(),
            },
        })?;
        Ok(accepted)
    }

    /// True if either stream's HANG is due at `t_ns`.
    pub fn hangs_at(&self, t_ns: u64) -> bool {
        self.primary.borrow().hangs_at(t_ns) || self.secondary.borrow().hangs_at(t_ns)
    }

    /// True while the secondary stream's PULSE_FAST is active at `t_ns`.
    pub fn secondary_pulses_fast_at(&self, t_ns: u64) -> bool {
        self.secondary.borrow().pulses_fast_at(t_ns)
    }

    /// What the secondary stream's faults make of `sample` (for an output that is not a port:
    /// io's amplifier writes).
    pub fn apply_secondary(&self, sample: B) -> TamperOutput<B> {
        self.secondary.borrow_mut().apply(sample)
    }

    /// `port` with the primary stream's faults applied to every sample sent.
    pub fn primary<'a>(&'a self, port: &'a dyn TxPort<A>) -> TamperedTx<'a, A> {
        TamperedTx {
            port,
            stream: &self.primary,
        }
    }

    /// `port` with the secondary stream's faults applied to every sample sent.
    pub fn secondary<'a>(&'a self, port: &'a dyn TxPort<B>) -> TamperedTx<'a, B> {
        TamperedTx {
            port,
            stream: &self.secondary,
        }
    }
}

/// An output port with one stream's injected faults: what the tamper makes of each sample
/// (changed, dropped, repeated, reordered) is what `port` sends.
pub struct TamperedTx<'a, P> {
    port: &'a dyn TxPort<P>,
    stream: &'a RefCell<StreamTamper<P>>,
}

impl<P> std::fmt::Debug for TamperedTx<'_, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TamperedTx").finish_non_exhaustive()
    }
}

impl<P: Tamperable> TxPort<P> for TamperedTx<'_, P> {
    fn send(&self, sample: &P) -> Result<()> {
        let tampered = self.stream.borrow_mut().apply(*sample);
        tampered.send_each(|s| self.port.send(s))
    }
}

/// One line for the log: what a tamper request does.
pub fn describe(request: &TamperRequest) -> String {
    let kind = tamper_kind::name(request.kind).unwrap_or("unknown");
    let stream = if request.stream == tamper_stream::SECONDARY {
        "secondary"
    } else {
        "primary"
    };
    format!(
        "fault injection: {kind} on the {stream} stream, joint {}, count {}, magnitude {}, from t = {} ns",
        request.joint, request.count, request.magnitude, request.at_ns
    )
}

/// Busy-waits (a process stuck in a loop) until termination is requested: the process stays
/// alive and keeps its ports but completes no cycle.
pub fn hang() {
    while !crate::termination_requested() {
        std::hint::spin_loop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(seq: u64, t_ns: u64) -> Command {
        let mut c = Command::zeroed();
        c.header.seq = seq;
        c.header.t_ns = t_ns;
        c.current_a[1] = 0.5;
        c
    }

    fn request(kind: u32, count: u32, at_ns: u64) -> TamperRequest {
        TamperRequest {
            kind,
            stream: 0,
            joint: 1,
            count,
            magnitude: 2.0,
            at_ns,
        }
    }

    fn sent(t: &mut StreamTamper<Command>, seq: u64) -> Vec<u64> {
        match t.apply(command(seq, seq * 1000)) {
            TamperOutput::One(c) => vec![c.header.seq],
            TamperOutput::Two(a, b) => vec![a.header.seq, b.header.seq],
            TamperOutput::Nothing => vec![],
        }
    }

    #[test]
    fn a_nan_fault_starts_at_its_time_and_lasts_count_samples() {
        let mut t = StreamTamper::default();
        t.set(request(tamper_kind::NAN, 2, 3000));
        let values: Vec<f64> = (1..=6)
            .map(|s| match t.apply(command(s, s * 1000)) {
                TamperOutput::One(c) => c.current_a[1],
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(values[..2], [0.5, 0.5]);
        assert!(values[2].is_nan() && values[3].is_nan());
        assert_eq!(values[4..], [0.5, 0.5]);
    }

    #[test]
    fn freeze_repeats_the_first_affected_sample_and_silence_sends_nothing() {
        let mut t = StreamTamper::default();
        t.set(request(tamper_kind::FREEZE, 0, 2000));
        let out: Vec<Vec<u64>> = (1..=4).map(|s| sent(&mut t, s)).collect();
        assert_eq!(out, vec![vec![1], vec![2], vec![2], vec![2]]);
        t.set(request(tamper_kind::SILENCE, 0, 0));
        assert!(sent(&mut t, 5).is_empty());
        t.set(request(tamper_kind::CLEAR, 0, 0));
        assert_eq!(sent(&mut t, 6), vec![6]);
    }

    #[test]
    fn replay_sends_the_previous_sample_and_reorder_swaps_pairs() {
        let mut t = StreamTamper::default();
        assert_eq!(sent(&mut t, 1), vec![1]);
        t.set(request(tamper_kind::REPLAY, 1, 0));
        assert_eq!(sent(&mut t, 2), vec![1]);
        assert_eq!(sent(&mut t, 3), vec![3]);
        t.set(request(tamper_kind::REORDER, 2, 0));
        assert!(sent(&mut t, 4).is_empty());
        assert_eq!(sent(&mut t, 5), vec![5, 4]);
        assert_eq!(sent(&mut t, 6), vec![6]);
    }

    #[test]
    fn skip_drops_in_a_row_and_skip_every_drops_one_in_n() {
        let mut t = StreamTamper::default();
        t.set(request(tamper_kind::SKIP, 3, 0));
        let out: Vec<usize> = (1..=5).map(|s| sent(&mut t, s).len()).collect();
        assert_eq!(out, vec![0, 0, 0, 1, 1]);
        t.set(request(tamper_kind::SKIP_EVERY, 4, 0));
        let dropped = (1..=40).filter(|s| sent(&mut t, *s).is_empty()).count();
        assert_eq!(dropped, 10);
    }

    #[test]
    fn stale_ages_the_timestamp_and_requests_are_checked() {
        let mut t = StreamTamper::default();
        let mut r = request(tamper_kind::STALE, 1, 0);
        r.magnitude = 1e-6;
        t.set(r);
        match t.apply(command(5, 5000)) {
            TamperOutput::One(c) => assert_eq!(c.header.t_ns, 4000),
            other => panic!("{other:?}"),
        }
        assert_eq!(check_request(&r, 1, 4), Ok(()));
        r.joint = 4;
        assert_eq!(check_request(&r, 1, 4), Err(RejectReason::OutOfRange));
        r.joint = 0;
        r.magnitude = f64::NAN;
        assert_eq!(check_request(&r, 1, 4), Err(RejectReason::InvalidRequest));
        r.magnitude = 0.0;
        r.kind = 99;
        assert_eq!(check_request(&r, 1, 4), Err(RejectReason::InvalidRequest));
    }
}
