//! The operator of every benchmark run, the same in all variants: hold the dead-man, enable
//! once Ready, reset a latched fault, and move the arm through exoctl demo's reach for as long
//! as the run lasts. Pure: it takes the plant time and the state, and returns requests.

use ipc_types::requests::{
    ControllerRequest, ControllerResponse, OperatorRequest, controller_kind, operator_kind,
};
use ipc_types::{ControlMode, MAX_JOINTS, SafetyState};

/// The reach of `exoctl demo`, degrees, first four joints (ARMin III: elevation, plane of
/// elevation, internal rotation, elbow); further joints stay at 0.
pub const POSTURES_DEG: [[f64; 4]; 6] = [
    [60.0, 0.0, 0.0, 20.0],
    [110.0, 0.0, 0.0, 20.0],
    [110.0, 60.0, 0.0, 20.0],
    [110.0, 60.0, 0.0, 90.0],
    [110.0, 0.0, 0.0, 20.0],
    [60.0, 0.0, 0.0, 20.0],
];
/// Rest at each posture before the next move, ns of plant time.
pub const REST_NS: u64 = 200_000_000;
/// Least plant time between two operator requests of one kind.
pub const REQUEST_INTERVAL_NS: u64 = 100_000_000;

/// Enable when Ready, reset when a fault is latched.
#[derive(Debug, Default)]
pub struct SafetyOperator {
    last_request_t: Option<u64>,
}

impl SafetyOperator {
    /// The request to send now, if any.
    pub fn request(&mut self, state: Option<SafetyState>, t_ns: u64) -> Option<OperatorRequest> {
        let kind = match state {
            Some(SafetyState::Ready) => operator_kind::ENABLE,
            Some(SafetyState::Fault) => operator_kind::RESET,
            _ => return None,
        };
        if self
            .last_request_t
            .is_some_and(|last| t_ns < last.saturating_add(REQUEST_INTERVAL_NS) && t_ns >= last)
        {
            return None;
        }
        self.last_request_t = Some(t_ns);
        Some(OperatorRequest { kind, _reserved: 0 })
    }
}

/// The moves of the exercise.
#[derive(Debug)]
pub struct Exercise {
    dof: usize,
    next_posture: usize,
    next_move_t: Option<u64>,
    /// Plant time span of the move in progress.
    current: Option<(u64, u64)>,
}

impl Exercise {
    pub fn new(dof: usize) -> Exercise {
        Exercise {
            dof: dof.min(MAX_JOINTS),
            next_posture: 0,
            next_move_t: None,
            current: None,
        }
    }

    /// The move to request now, if one is due. `enabled`: the robot may move.
    pub fn request(&mut self, enabled: bool, t_ns: u64) -> Option<ControllerRequest> {
        if !enabled {
            // A fresh enable starts moving at once; nothing resumes an old move.
            self.next_move_t = None;
            self.current = None;
            return None;
        }
        if self.next_move_t.is_some_and(|next| t_ns < next) {
            return None;
        }
        let posture = POSTURES_DEG[self.next_posture % POSTURES_DEG.len()];
        let mut request = ControllerRequest {
            kind: controller_kind::MOVE_TO,
            mode: ControlMode::Trajectory.as_u32(),
            n_joints: self.dof as u32,
            ..Default::default()
        };
        for (j, deg) in posture.iter().enumerate().take(self.dof) {
            request.target[j] = deg.to_radians();
        }
        // Until answered, ask again no sooner than the request interval.
        self.next_move_t = Some(t_ns + REQUEST_INTERVAL_NS);
        Some(request)
    }

    /// The controller's answer to the request made at `t_ns`.
    pub fn answered(&mut self, t_ns: u64, response: &ControllerResponse) {
        if response.accepted != 1 {
            return;
        }
        let duration_ns = (response.duration_s.max(0.0) * 1e9) as u64;
        self.next_posture += 1;
        self.current = Some((t_ns, t_ns + duration_ns));
        self.next_move_t = Some(t_ns + duration_ns + REST_NS);
    }

    /// True well inside a move (0.2 s after its start, 0.1 s before its end).
    pub fn in_motion(&self, t_ns: u64) -> bool {
        self.current
            .is_some_and(|(start, end)| t_ns >= start + 200_000_000 && t_ns + 100_000_000 <= end)
    }

    /// Moves accepted so far.
    pub fn moves(&self) -> usize {
        self.next_posture
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_operator_enables_when_ready_and_resets_a_fault_but_not_every_cycle() {
        let mut op = SafetyOperator::default();
        assert_eq!(op.request(Some(SafetyState::Off), 0), None);
        let first = op.request(Some(SafetyState::Ready), 1_000_000);
        assert_eq!(first.map(|r| r.kind), Some(operator_kind::ENABLE));
        assert_eq!(op.request(Some(SafetyState::Ready), 2_000_000), None);
        let reset = op.request(Some(SafetyState::Fault), 1_000_000 + REQUEST_INTERVAL_NS);
        assert_eq!(reset.map(|r| r.kind), Some(operator_kind::RESET));
        assert_eq!(
            op.request(Some(SafetyState::Enabled), 5 * REQUEST_INTERVAL_NS),
            None
        );
    }

    #[test]
    fn the_exercise_walks_the_reach_and_rests_between_moves() {
        let mut ex = Exercise::new(4);
        assert!(ex.request(false, 0).is_none());
        let first = ex.request(true, 0).expect("a move at once");
        assert_eq!(first.kind, controller_kind::MOVE_TO);
        assert!((first.target[0] - 60f64.to_radians()).abs() < 1e-12);
        assert!(
            ex.request(true, 1).is_none(),
            "asked twice before an answer"
        );
        ex.answered(
            0,
            &ControllerResponse {
                accepted: 1,
                duration_s: 1.0,
                ..Default::default()
            },
        );
        assert!(ex.in_motion(500_000_000));
        assert!(!ex.in_motion(950_000_000));
        assert!(ex.request(true, 1_100_000_000).is_none(), "no rest");
        let second = ex
            .request(true, 1_000_000_000 + REST_NS)
            .expect("next move");
        assert!((second.target[0] - 110f64.to_radians()).abs() < 1e-12);
        assert_eq!(ex.moves(), 1);
        // Disabled: the next enable starts over at once, not after a stale schedule.
        assert!(ex.request(false, 2_000_000_000).is_none());
        assert!(ex.request(true, 2_000_000_001).is_some());
    }
}
