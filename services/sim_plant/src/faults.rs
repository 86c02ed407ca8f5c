//! Injected plant faults: validation of INJECT requests and the fixed table of faults that are
//! pending, active or expired.

use ipc_types::requests::SimRequest;
use ipc_types::{NO_JOINT, PlantFault, RejectReason};

/// Faults that can be injected at the same time.
pub(crate) const MAX_FAULTS: usize = 16;

/// What an injected fault applies to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Target {
    /// A joint index (encoder, potentiometer, amplifier, joint torque).
    Joint,
    /// An F/T sensor index.
    FtSensor,
    /// The whole plant (relay, watchdog line); the request's joint field is ignored.
    Global,
}

/// What a fault kind applies to and which magnitudes make sense for it.
fn target_and_range(kind: PlantFault) -> Option<(Target, f64, f64)> {
    use PlantFault as F;
    let any = f64::MAX;
    Some(match kind {
        F::None => return None,
        // Counts added once (rounded to whole counts).
        F::EncoderJump => (Target::Joint, -1.0e12, 1.0e12),
        // Counts per second.
        F::EncoderDrift => (Target::Joint, -1.0e9, 1.0e9),
        F::EncoderStuck | F::PotOpen | F::PotShort | F::AmpFault => (Target::Joint, -any, any),
        // rad/s (m/s).
        F::PotDrift => (Target::Joint, -100.0, 100.0),
        // Factor on the noise.
        F::SensorNoise => (Target::Joint, 0.0, 1000.0),
        // N.
        F::FtOffset => (Target::FtSensor, -1.0e5, 1.0e5),
        F::FtStuck => (Target::FtSensor, -any, any),
        // Fraction of the current limit; the amplifier cannot exceed its limit.
        F::AmpRunaway => (Target::Joint, -1.0, 1.0),
        // Nm (N).
        F::ExternalTorque => (Target::Joint, -1000.0, 1000.0),
        F::RelayWelded | F::WatchdogLineStuck => (Target::Global, -any, any),
    })
}

/// One injected fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct InjectedFault {
    pub kind: PlantFault,
    /// Joint or F/T sensor index, [`NO_JOINT`] for a fault of the whole plant.
    pub joint: u32,
    pub magnitude: f64,
    /// Plant time from which the fault is active.
    pub start_ns: u64,
    /// Plant time from which it is no longer active (None: until cleared).
    pub end_ns: Option<u64>,
    /// Injection order (for "the most recent fault").
    pub order: u64,
    /// Encoder reading frozen by an `encoder_stuck` fault, taken when it became active.
    pub frozen_counts: Option<i64>,
    /// F/T reading frozen by an `ft_stuck` fault, taken when it became active.
    pub frozen_ft: Option<[i32; 6]>,
}

impl InjectedFault {
    /// True if the fault acts at plant time `t_ns`.
    pub(crate) fn active_at(&self, t_ns: u64) -> bool {
        self.start_ns <= t_ns && self.end_ns.is_none_or(|end| t_ns < end)
    }

    /// Seconds since the fault became active (0 before).
    pub(crate) fn elapsed_s(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.start_ns) as f64 * 1.0e-9
    }

    /// True if this is an active fault of `kind` on `joint` at `t_ns`.
    pub(crate) fn is(&self, kind: PlantFault, joint: usize, t_ns: u64) -> bool {
        self.kind == kind && self.joint as usize == joint && self.active_at(t_ns)
    }
}

/// The faults injected into the plant, in a fixed table (no allocation).
#[derive(Debug, Clone)]
pub(crate) struct FaultTable {
    slots: [Option<InjectedFault>; MAX_FAULTS],
    next_order: u64,
}

impl FaultTable {
    pub(crate) fn new() -> Self {
        Self {
            slots: [None; MAX_FAULTS],
            next_order: 0,
        }
    }

    /// Checks an INJECT request and builds the fault; `now_ns` is the current plant time.
    pub(crate) fn build(
        req: &SimRequest,
        now_ns: u64,
        n_joints: usize,
        n_ft: usize,
    ) -> Result<InjectedFault, RejectReason> {
        let SimRequest {
            fault: kind_code,
            joint,
            magnitude,
            at_ns,
            duration_ns,
            ..
        } = *req;
        let kind = PlantFault::try_from(kind_code).map_err(|_| RejectReason::InvalidRequest)?;
        let (target, min, max) = target_and_range(kind).ok_or(RejectReason::InvalidRequest)?;
        if !magnitude.is_finite() {
            return Err(RejectReason::InvalidRequest);
        }
        if magnitude < min || magnitude > max {
            return Err(RejectReason::OutOfRange);
        }
        let joint = match target {
            Target::Joint if (joint as usize) < n_joints => joint,
            Target::FtSensor if (joint as usize) < n_ft => joint,
            Target::Global => NO_JOINT,
            _ => return Err(RejectReason::OutOfRange),
        };
        // A start in the past means "now": the fault cannot act before it was injected.
        let start_ns = if at_ns == 0 {
            now_ns
        } else {
            at_ns.max(now_ns)
        };
        let end_ns = (duration_ns > 0).then(|| start_ns.saturating_add(duration_ns));
        Ok(InjectedFault {
            kind,
            joint,
            magnitude,
            start_ns,
            end_ns,
            order: 0,
            frozen_counts: None,
            frozen_ft: None,
        })
    }

    /// Adds `fault`, reusing the slot of an expired one if needed. False if the table is full.
    pub(crate) fn insert(&mut self, mut fault: InjectedFault, now_ns: u64) -> bool {
        let expired = |f: &Option<InjectedFault>| match f {
            None => true,
            Some(f) => f.end_ns.is_some_and(|end| now_ns >= end),
        };
        let Some(slot) = self.slots.iter_mut().find(|s| expired(s)) else {
            return false;
        };
        fault.order = self.next_order;
        self.next_order += 1;
        *slot = Some(fault);
        true
    }

    /// Removes every fault.
    pub(crate) fn clear(&mut self) {
        self.slots = [None; MAX_FAULTS];
    }

    /// Every fault in the table (pending, active or expired).
    pub(crate) fn iter(&self) -> impl Iterator<Item = &InjectedFault> {
        self.slots.iter().flatten()
    }

    /// Every fault in the table, mutably.
    pub(crate) fn iter_mut(&mut self) -> impl Iterator<Item = &mut InjectedFault> {
        self.slots.iter_mut().flatten()
    }

    /// Faults active at `t_ns`.
    pub(crate) fn active(&self, t_ns: u64) -> impl Iterator<Item = &InjectedFault> {
        self.iter().filter(move |f| f.active_at(t_ns))
    }

    /// True if a fault of `kind` on `joint` is active at `t_ns`.
    pub(crate) fn has(&self, kind: PlantFault, joint: usize, t_ns: u64) -> bool {
        self.iter().any(|f| f.is(kind, joint, t_ns))
    }

    /// True if a plant-wide fault of `kind` is active at `t_ns`.
    pub(crate) fn has_global(&self, kind: PlantFault, t_ns: u64) -> bool {
        self.iter().any(|f| f.kind == kind && f.active_at(t_ns))
    }

    /// The active fault that started last (ties: injected last).
    pub(crate) fn most_recent(&self, t_ns: u64) -> Option<&InjectedFault> {
        self.active(t_ns).max_by_key(|f| (f.start_ns, f.order))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;
    use ipc_types::requests::sim_kind;

    fn request(fault: u32, joint: u32, magnitude: f64, at_ns: u64, duration_ns: u64) -> SimRequest {
        SimRequest {
            kind: sim_kind::INJECT,
            fault,
            joint,
            _reserved: 0,
            magnitude,
            at_ns,
            duration_ns,
        }
    }

    #[test]
    fn build_refuses_bad_requests() {
        let build = |kind: u32, joint: u32, m: f64| {
            FaultTable::build(&request(kind, joint, m, 0, 0), 100, 4, 2)
        };
        assert_eq!(build(0, 0, 1.0), Err(RejectReason::InvalidRequest));
        assert_eq!(build(99, 0, 1.0), Err(RejectReason::InvalidRequest));
        assert_eq!(
            build(PlantFault::EncoderJump.as_u32(), 4, 1.0),
            Err(RejectReason::OutOfRange)
        );
        assert_eq!(
            build(PlantFault::FtStuck.as_u32(), 2, 0.0),
            Err(RejectReason::OutOfRange)
        );
        assert_eq!(
            build(PlantFault::AmpRunaway.as_u32(), 0, 1.5),
            Err(RejectReason::OutOfRange)
        );
        assert_eq!(
            build(PlantFault::PotDrift.as_u32(), 0, f64::NAN),
            Err(RejectReason::InvalidRequest)
        );
        let welded = build(PlantFault::RelayWelded.as_u32(), 77, 0.0).unwrap();
        assert_eq!(welded.joint, NO_JOINT);
        assert_eq!(welded.start_ns, 100);
    }

    #[test]
    fn timing_and_slot_reuse() {
        let mut table = FaultTable::new();
        let f = FaultTable::build(
            &request(PlantFault::EncoderStuck.as_u32(), 1, 0.0, 50, 10),
            100,
            4,
            2,
        )
        .unwrap();
        assert_eq!((f.start_ns, f.end_ns), (100, Some(110)));
        assert!(f.active_at(100) && f.active_at(109) && !f.active_at(110) && !f.active_at(99));
        for _ in 0..MAX_FAULTS {
            assert!(table.insert(f, 100));
        }
        let g = FaultTable::build(
            &request(PlantFault::AmpFault.as_u32(), 0, 0.0, 0, 0),
            100,
            4,
            2,
        )
        .unwrap();
        assert!(!table.insert(g, 105), "full while the others are active");
        assert!(table.insert(g, 110), "an expired slot is reused");
        assert_eq!(
            table.most_recent(110).map(|f| f.kind),
            Some(PlantFault::AmpFault)
        );
    }
}
