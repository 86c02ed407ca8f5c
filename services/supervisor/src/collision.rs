//! The supervisor's estimate of the external joint torque (fault catalogue row 28): a
//! generalised-momentum observer on the robot-plus-patient model, fed with the measured motor
//! currents and the supervisor's own encoder positions.
//!
//! # The observer
//!
//! The plant obeys `M q'' + C q' + G = tau_m + tau_spring - tau_friction + tau_ext`. With the
//! generalised momentum `p = M q'` and `M' = C + C^T` this is `p' = tau_m + tau_spring -
//! tau_friction - G + C^T q' + tau_ext`, which needs no acceleration. The observer
//!
//! ```text
//! r = K (p - p0 - integral(u + r) dt),   u = tau_m + tau_spring - tau_friction - G + (M' - C) q'
//! ```
//!
//! follows `r' = K (tau_ext - r)`: the external torque seen through a first-order lag of time
//! constant 1/K. `M' q'` is taken from the change of `M` between two samples.
//!
//! # Why it is robust to the usual model errors
//!
//! - The velocity comes from a first-order low-pass on the encoder difference (cut-off
//!   [`VELOCITY_CUTOFF_HZ`]); the driving term `u` goes through the very same low-pass, so the
//!   lag of the velocity does not turn accelerations into a phantom torque (without it the
//!   residual would read about `K / w_c` = 60 % of every inertial torque).
//! - Friction is modelled with the robot file's breakaway and viscous terms, smoothed like the
//!   controller's compensation. Stiction at rest cannot be known: the limits add the joint's
//!   breakaway torque (see `SupervisorConfig::collision_soft_nm`).
//! - A joint at its mechanical end stop receives the stop's reaction, which is an external
//!   torque as far as the model knows: the check skips joints within a margin of a stop.
//! - Before power is on, the unpowered arm rests on its stops or in someone's hands; the
//!   residual reflects the last few time constants, so it is judged only once the relay has
//!   been closed for [`SETTLE_TIME_CONSTANTS`] time constants.

// The observer's loops index several per-joint arrays and the mass matrix by joint; the index
// reads better than nested zips.
#![allow(clippy::needless_range_loop)]

use ipc_types::MAX_JOINTS;
use robot_model::{JointVector, MassMatrix, Robot};

/// Cut-off of the velocity (and matching driving-term) low-pass, Hz. 50 Hz: encoder
/// quantisation (one count per cycle is 0.06 rad/s on ARMin III) is cut about fourfold while the
/// lag (3.2 ms) stays well inside the 20 ms budget.
pub(crate) const VELOCITY_CUTOFF_HZ: f64 = 50.0;
/// Speed at which the modelled Coulomb friction reaches tanh(1) of its breakaway value, rad/s:
/// as the controller's compensation (`controller.friction_smoothing_rad_s`).
const FRICTION_SMOOTHING_RAD_S: f64 = 0.05;
/// Time constants after a (re)start or power-on before the residual is judged: the initial
/// error has decayed to e^-5 < 1 % by then.
pub(crate) const SETTLE_TIME_CONSTANTS: f64 = 5.0;
/// A gap between samples longer than this restarts the observer, ns (the integration would be
/// meaningless across it).
const RESET_GAP_NS: u64 = 20_000_000;

/// Observer state between samples.
#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    t_ns: u64,
    /// Relative encoder position of the last sample (for the velocity difference).
    enc: JointVector,
    /// Filtered velocity.
    v: JointVector,
    /// Mass matrix at the last sample.
    m: MassMatrix,
    /// Filtered driving term.
    u: JointVector,
    integral: JointVector,
    p0: JointVector,
    /// Sample time at which this run of the observer started.
    started_ns: u64,
}

/// One run of the observer on one raw stream: its state and last residual. The default is a
/// forgotten run (the next sample starts a new one).
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct ObserverRun {
    state: Option<State>,
    residual: JointVector,
}

impl ObserverRun {
    /// The estimated external torque per joint, Nm (N), after the last update.
    pub(crate) fn residual(&self) -> &JointVector {
        &self.residual
    }

    /// True once the current run has lasted `settle_ns` at time `t_ns`.
    pub(crate) fn settled(&self, t_ns: u64, settle_ns: u64) -> bool {
        self.state
            .is_some_and(|s| t_ns.saturating_sub(s.started_ns) >= settle_ns)
    }
}

/// The momentum observer of one supervisor: its parameters from the model (its state between
/// samples is an [`ObserverRun`], owned by the raw stream it runs on).
#[derive(Debug, Clone)]
pub(crate) struct CollisionObserver {
    n: usize,
    /// Observer gain K, 1/s.
    gain: f64,
    torque_per_amp: JointVector,
}

impl CollisionObserver {
    /// An observer for `model` (the robot with the patient) with time constant `time_constant_s`.
    pub(crate) fn new(model: &Robot, time_constant_s: f64) -> Self {
        let n = model.dof().min(MAX_JOINTS);
        let mut torque_per_amp = [0.0; MAX_JOINTS];
        for (t, joint) in torque_per_amp.iter_mut().zip(model.joints.iter()) {
            *t = joint.actuator.torque_per_amp();
        }
        Self {
            n,
            gain: 1.0 / time_constant_s.max(1e-4),
            torque_per_amp,
        }
    }

    /// The driving term u (see the module documentation) at position `q`, velocity `v` with
    /// motor current `current`; `mdot_v` = M' v.
    fn drive(
        &self,
        model: &Robot,
        q: &JointVector,
        v: &JointVector,
        mdot_v: &JointVector,
        current: &[f64],
    ) -> JointVector {
        let g = model.gravity_torque(q);
        let s = model.spring_torque(q);
        let f = model.friction_torque(v, FRICTION_SMOOTHING_RAD_S);
        let c = model.coriolis_torque(q, v);
        let mut u = [0.0; MAX_JOINTS];
        for j in 0..self.n {
            let tau_m = current[j] * self.torque_per_amp[j];
            u[j] = tau_m + s[j] - g[j] - f[j] + mdot_v[j] - c[j];
        }
        u
    }

    /// One sample at `t_ns`: absolute joint position `q` (rad, m), relative encoder position
    /// `enc` (the velocity is differentiated from it) and measured motor current `current` (A),
    /// all finite, for the observer run `run`. Returns the residual.
    pub(crate) fn update(
        &self,
        run: &mut ObserverRun,
        model: &Robot,
        t_ns: u64,
        q: &JointVector,
        enc: &JointVector,
        current: &[f64],
    ) -> JointVector {
        let n = self.n;
        let restart = match &run.state {
            None => true,
            Some(s) => t_ns <= s.t_ns || t_ns - s.t_ns > RESET_GAP_NS,
        };
        if restart {
            let zero = [0.0; MAX_JOINTS];
            let u = self.drive(model, q, &zero, &zero, current);
            run.state = Some(State {
                t_ns,
                enc: *enc,
                v: zero,
                m: model.mass_matrix(q),
                u,
                integral: zero,
                p0: zero,
                started_ns: t_ns,
            });
            run.residual = zero;
            return run.residual;
        }
        let Some(mut s) = run.state else {
            return run.residual;
        };
        let dt = (t_ns - s.t_ns) as f64 * 1e-9;
        let alpha = 1.0 - (-2.0 * core::f64::consts::PI * VELOCITY_CUTOFF_HZ * dt).exp();
        for j in 0..n {
            let raw = (enc[j] - s.enc[j]) / dt;
            s.v[j] += alpha * (raw - s.v[j]);
        }
        let m = model.mass_matrix(q);
        let mut p = [0.0; MAX_JOINTS];
        let mut mdot_v = [0.0; MAX_JOINTS];
        for i in 0..n {
            for k in 0..n {
                p[i] += m[(i, k)] * s.v[k];
                mdot_v[i] += (m[(i, k)] - s.m[(i, k)]) / dt * s.v[k];
            }
        }
        let u = self.drive(model, q, &s.v, &mdot_v, current);
        let mut residual = [0.0; MAX_JOINTS];
        for j in 0..n {
            s.u[j] += alpha * (u[j] - s.u[j]);
            s.integral[j] += (s.u[j] + run.residual[j]) * dt;
            residual[j] = self.gain * (p[j] - s.p0[j] - s.integral[j]);
        }
        if residual.iter().take(n).all(|r| r.is_finite()) {
            s.t_ns = t_ns;
            s.enc = *enc;
            s.m = m;
            run.state = Some(s);
            run.residual = residual;
        } else {
            *run = ObserverRun::default();
        }
        run.residual
    }
}
