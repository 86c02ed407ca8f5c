//! Reference generators: minimum-jerk (quintic) joint trajectories and constant-deceleration
//! stop ramps, both evaluated from sample time so that a skipped sample cannot shift them.

use ipc_types::{JointArray, MAX_JOINTS};

/// Reference position, velocity and acceleration of every joint.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct RefState {
    pub q: JointArray,
    pub qd: JointArray,
    pub qdd: JointArray,
}

/// Peak speed of a rest-to-rest minimum-jerk move of `distance` over `duration_s`.
pub(crate) fn min_jerk_peak_speed(distance: f64, duration_s: f64) -> f64 {
    1.875 * distance.abs() / duration_s
}

/// Seconds from `t0_ns` to `t_ns`, 0 before `t0_ns`.
fn elapsed_s(t0_ns: u64, t_ns: u64) -> f64 {
    t_ns.saturating_sub(t0_ns) as f64 * 1e-9
}

/// A fifth-order polynomial per joint from a start state (position, velocity, acceleration) to
/// a target at rest (zero velocity and acceleration). From rest it is the minimum-jerk profile
/// q0 + h (10 s^3 - 15 s^4 + 6 s^5), s = t / T.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Quintic {
    t0_ns: u64,
    duration_s: f64,
    dof: usize,
    target: JointArray,
    /// Coefficients in the normalised time s in 0..1 (position units).
    coeffs: [[f64; 6]; MAX_JOINTS],
}

impl Quintic {
    /// Starts at `t0_ns` in state `start` and reaches `target` at rest after `duration_s` (> 0).
    pub(crate) fn new(
        t0_ns: u64,
        start: &RefState,
        target: &JointArray,
        duration_s: f64,
        dof: usize,
    ) -> Self {
        let mut coeffs = [[0.0; 6]; MAX_JOINTS];
        let t = duration_s;
        for j in 0..dof.min(MAX_JOINTS) {
            let h = target[j] - start.q[j];
            let v = start.qd[j] * t;
            let a = start.qdd[j] * t * t;
            coeffs[j] = [
                start.q[j],
                v,
                0.5 * a,
                10.0 * h - 6.0 * v - 1.5 * a,
                -15.0 * h + 8.0 * v + 1.5 * a,
                6.0 * h - 3.0 * v - 0.5 * a,
            ];
        }
        Self {
            t0_ns,
            duration_s,
            dof,
            target: *target,
            coeffs,
        }
    }

    pub(crate) fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// True while the move is still under way at `t_ns`.
    pub(crate) fn active(&self, t_ns: u64) -> bool {
        elapsed_s(self.t0_ns, t_ns) < self.duration_s
    }

    /// The reference at `t_ns` (the start state before `t0_ns`, the target at rest after the end).
    pub(crate) fn eval(&self, t_ns: u64) -> RefState {
        let mut out = RefState::default();
        let elapsed = elapsed_s(self.t0_ns, t_ns);
        if elapsed >= self.duration_s {
            out.q[..self.dof].copy_from_slice(&self.target[..self.dof]);
            return out;
        }
        let s = elapsed / self.duration_s;
        let t = self.duration_s;
        for j in 0..self.dof {
            let [c0, c1, c2, c3, c4, c5] = self.coeffs[j];
            out.q[j] = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))));
            out.qd[j] = (c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))) / t;
            out.qdd[j] = (2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))) / (t * t);
        }
        out
    }

    /// Largest |velocity| of joint `j` over the move (sampled finely enough for a quintic).
    pub(crate) fn peak_speed(&self, j: usize) -> f64 {
        const SAMPLES: usize = 400;
        let [_, c1, c2, c3, c4, c5] = self.coeffs[j];
        (0..=SAMPLES)
            .map(|i| {
                let s = i as f64 / SAMPLES as f64;
                ((c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5))))
                    / self.duration_s)
                    .abs()
            })
            .fold(0.0, f64::max)
    }
}

/// Every joint decelerates from its start velocity at a constant rate to rest, then stays
/// there. With zero start velocity it is a fixed hold point.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StopRamp {
    t0_ns: u64,
    dof: usize,
    q0: JointArray,
    v0: JointArray,
    decel: JointArray,
}

impl StopRamp {
    /// Starts at `t0_ns` at position `q0` with velocity `v0`; `decel` (> 0) per joint.
    pub(crate) fn new(
        t0_ns: u64,
        q0: &JointArray,
        v0: &JointArray,
        decel: &JointArray,
        dof: usize,
    ) -> Self {
        Self {
            t0_ns,
            dof: dof.min(MAX_JOINTS),
            q0: *q0,
            v0: *v0,
            decel: *decel,
        }
    }

    /// The reference at `t_ns`.
    pub(crate) fn eval(&self, t_ns: u64) -> RefState {
        let mut out = RefState::default();
        let t = elapsed_s(self.t0_ns, t_ns);
        for j in 0..self.dof {
            let v0 = self.v0[j];
            let a = self.decel[j] * v0.signum();
            let t_stop = v0.abs() / self.decel[j];
            if v0 == 0.0 || t >= t_stop {
                out.q[j] = self.q0[j] + 0.5 * v0 * t_stop;
            } else {
                out.q[j] = self.q0[j] + v0 * t - 0.5 * a * t * t;
                out.qd[j] = v0 - a * t;
                out.qdd[j] = -a;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rest_at(q: &[f64]) -> RefState {
        let mut s = RefState::default();
        s.q[..q.len()].copy_from_slice(q);
        s
    }

    const T0: u64 = 5_000_000_000;

    fn at(t_s: f64) -> u64 {
        T0 + (t_s * 1e9).round() as u64
    }

    #[test]
    fn min_jerk_has_the_right_endpoints_and_rests_at_both_ends() {
        let start = rest_at(&[1.0, -0.5]);
        let target = [2.0, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let traj = Quintic::new(T0, &start, &target, 2.0, 2);
        let begin = traj.eval(T0);
        assert!((begin.q[0] - 1.0).abs() < 1e-12 && (begin.q[1] + 0.5).abs() < 1e-12);
        assert_eq!(&begin.qd[..2], &[0.0, 0.0]);
        assert_eq!(&begin.qdd[..2], &[0.0, 0.0]);
        // Just before the end the polynomial itself is at the target, at rest.
        let near_end = traj.eval(at(2.0 - 1e-6));
        for j in 0..2 {
            assert!((near_end.q[j] - target[j]).abs() < 1e-9);
            assert!(near_end.qd[j].abs() < 1e-5);
            assert!(near_end.qdd[j].abs() < 1e-3);
        }
        let after = traj.eval(at(3.0));
        assert_eq!(&after.q[..2], &target[..2]);
        assert!(!traj.active(at(2.0)) && traj.active(at(1.999)));
        // Before its start it stays at the start.
        assert_eq!(traj.eval(T0 - 1_000_000).q[0], 1.0);
    }

    #[test]
    fn min_jerk_peak_speed_is_1_875_distance_over_duration_at_mid_time() {
        let start = rest_at(&[60f64.to_radians()]);
        let mut target = [0.0; MAX_JOINTS];
        target[0] = 110f64.to_radians();
        let t = 2.5;
        let traj = Quintic::new(T0, &start, &target, t, 1);
        let expected = min_jerk_peak_speed(50f64.to_radians(), t);
        assert!((traj.eval(at(t / 2.0)).qd[0] - expected).abs() < 1e-9);
        assert!((traj.peak_speed(0) - expected).abs() < 1e-9);
        // Mid-point position is half way.
        assert!((traj.eval(at(t / 2.0)).q[0] - 85f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn quintic_continues_a_moving_start_smoothly() {
        let mut start = rest_at(&[0.0]);
        start.qd[0] = 0.5;
        start.qdd[0] = -0.2;
        let target = [0.3; MAX_JOINTS];
        let traj = Quintic::new(T0, &start, &target, 1.5, 1);
        let s = traj.eval(T0);
        assert!((s.qd[0] - 0.5).abs() < 1e-12 && (s.qdd[0] + 0.2).abs() < 1e-12);
        let e = traj.eval(at(1.5 - 1e-7));
        assert!((e.q[0] - 0.3).abs() < 1e-9 && e.qd[0].abs() < 1e-6);
    }

    #[test]
    fn velocity_is_the_derivative_of_position() {
        let mut start = rest_at(&[0.2]);
        start.qd[0] = -0.1;
        let traj = Quintic::new(T0, &start, &[1.0; MAX_JOINTS], 3.0, 1);
        for i in 1..30 {
            let t = i as f64 * 0.1;
            let h = 1e-4;
            let num = (traj.eval(at(t + h)).q[0] - traj.eval(at(t - h)).q[0]) / (2.0 * h);
            assert!((num - traj.eval(at(t)).qd[0]).abs() < 1e-5, "t {t}");
            let num_acc = (traj.eval(at(t + h)).qd[0] - traj.eval(at(t - h)).qd[0]) / (2.0 * h);
            assert!((num_acc - traj.eval(at(t)).qdd[0]).abs() < 1e-4, "t {t}");
        }
    }

    #[test]
    fn stop_ramp_decelerates_at_the_given_rate_and_holds() {
        let q0 = [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let v0 = [1.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let decel = [10.0; MAX_JOINTS];
        let ramp = StopRamp::new(T0, &q0, &v0, &decel, 2);
        let r = ramp.eval(at(0.05));
        assert!((r.qd[0] - 0.5).abs() < 1e-12 && (r.qdd[0] + 10.0).abs() < 1e-12);
        assert!((r.qd[1] - 0.0).abs() < 1e-12, "joint 1 stops after 50 ms");
        let end = ramp.eval(at(1.0));
        assert!(
            (end.q[0] - (1.0 + 0.05)).abs() < 1e-12,
            "stopping distance v^2 / 2a"
        );
        assert!((end.q[1] - (2.0 - 0.0125)).abs() < 1e-12);
        assert_eq!(&end.qd[..2], &[0.0, 0.0]);
        assert!(ramp.eval(at(0.099)).qd[0] > 0.0 && ramp.eval(at(0.1)).qd[0] == 0.0);
        let hold = StopRamp::new(T0, &q0, &[0.0; MAX_JOINTS], &decel, 2);
        assert_eq!(
            hold.eval(T0),
            RefState {
                q: q0,
                ..Default::default()
            }
        );
        assert_eq!(hold.eval(at(0.3)).q, q0);
    }
}
