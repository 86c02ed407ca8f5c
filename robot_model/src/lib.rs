//! Generic robot description loaded from a file: kinematics, dynamics, ARMin III spring compensation and patient fit.
//!
//! A robot is a TOML file (`robots/armin3.toml`, `robots/armin3_lower_arm.toml`); a new robot is a
//! new file, not new code. [`Robot::load`] parses it (unknown keys refused), converts it to SI
//! and validates every value, first against its plausible range ([`PLAUSIBLE_RANGES`]: what
//! hardware of this class can have), then against the others; errors name the file, the dotted
//! key (`joints[2].actuator.current_limit_a`), the value and what is allowed ([`RobotLoadError`]).
//! Kinematics use glam ([`glam::DAffine3`]), dynamics nalgebra; every function of [`Robot`]
//! except loading and [`Robot::with_patient`] works on fixed-size arrays and never allocates, so it
//! may run on the cycle path.
//!
//! # Joint order and chain order
//!
//! Joints are listed in the file in the robot's *joint order*, which is the index into every
//! [`JointVector`], every sample and the command line. For ARMin III this is the paper's axis
//! order: 0 arm elevation (axis 1, M1), 1 plane of elevation (axis 2, M2), 2 internal/external
//! rotation (axis 3, M3), 3 elbow (axis 4, M4). The kinematic chain runs in a different order,
//! [`Robot::chain_order`], listing joint indices from the base outwards: ARMin III rotates M2,
//! then M1, M3, M4 (the ARMin III paper (Nef, Guidali, Riener 2009), Fig. 8), so `chain_order == [1, 0, 2, 3]`. Entries of a
//! [`JointVector`] at index >= [`Robot::dof`] are 0; a [`MassMatrix`] is the identity there.
//!
//! # Units and signs
//!
//! Inside the crate everything is SI: rad, rad/s, m, kg, N, Nm, A, s. In the file, angles are in
//! degrees where a human writes them and the key says so (`rom_deg = [46, 140]`,
//! `max_speed_deg_s`, `alpha_deg`); other keys name their unit (`_m`, `_kg`, `_a`, `_nm`).
//! A prismatic joint uses the metre form of the same keys (`rom_m`, `noise_std_m`, `static_n`).
//!
//! All joint torques use the motor's sign convention; the arm obeys
//! `M(q) qdd + C(q, qd) qd + G(q) = tau_motor + tau_spring(q) - tau_friction(qd) + tau_external`:
//! - [`Robot::gravity_torque`] `G(q)` is the torque the motors must supply to hold still;
//! - [`Robot::spring_torque`] is what the passive spring supplies (holding direction positive,
//!   so it cancels `G` where the compensation is exact);
//! - [`Robot::friction_torque`] is what the motors must supply to overcome friction (eq. (16)).
//!
//! # Frames and DH conventions
//!
//! Each joint has Denavit-Hartenberg parameters in the file's convention ([`DhConvention`]);
//! a link frame belongs to the joint that moves it ([`Robot::link_frames`], indexed by joint).
//! Standard DH puts link i's frame at its distal end (z = the next joint's axis), modified DH
//! on its own joint axis. Link centres of mass, inertia tensors, F/T sensors, the end point and the
//! humerus head are given in these link frames. DH frame 0 is placed in the base frame by the
//! optional `[base]` pose. Newton-Euler works with both conventions and both joint kinds.
//!
//! ARMin III's base frame has its origin on the plane-of-elevation axis at the height of the
//! arm-elevation axis, x forward, y to the patient's left, z up (right-arm setup). Joint angles
//! mean what the paper's range of motion means: theta1 = 0 arm hanging down, 90 deg horizontal;
//! theta2 = 0 frontal plane, positive forwards about the vertical; theta3 positive = internal
//! rotation about the humerus (0 = forearm forward with the arm down and the elbow at 90 deg);
//! theta4 = 0 elbow extended, positive = flexion.
//!
//! # ARMin III numbers (the ARMin III paper (Nef, Guidali, Riener 2009))
//!
//! - The robot file is written for the reference subject (h = 170 cm): shoulder offset d = 36 mm
//!   (P1) and upper arm length lu = 30 cm (P2), lu measured from the arm-elevation axis a1 to the
//!   elbow axis as in eq. (17); the humerus head sits d distal of a1 on the humerus axis and
//!   travels on eq. (12)'s circle. lu enters the model through the DH offset of axis 3 and the
//!   link masses' positions, not as a parameter of the gravity computation.
//! - Gravity on M1 at theta1 = 90 deg, elbow extended: the model gives 26.78 Nm, which is eq. (17)
//!   evaluated with the file's masses and levers (Table 5, r_cg1 from note g with d = 36 mm). The
//!   paper's 27.88 Nm is eq. (17) with Table 5's r_cg1 = 0.6 (lu - d) - 0.02 m taken at d = 0
//!   (27.876 Nm); the model is 3.9 % below it.
//! - Spring (eq. (18)-(20), section 3.3): 10185 N/m, |DC| = 101 mm, |CF| = 56 mm, cable offset
//!   x0 = 65 mm give 937.0 N at theta1 = 0 and balance 27.88 Nm sin(theta1) at 77.08 deg.
//! - Patient fit (eq. (14)-(15)): `d = 36 mm h / 170 cm`, `phi = asin(d / q3)`, q3 = 22.8 cm
//!   ([`Robot::patient_fit`]). Table 4's d column follows eq. (14); its phi column does not follow
//!   eq. (15): it matches `asin(d_h (h / 170 cm) / q3)` (h / h_ref applied twice) to 0.01 deg and
//!   `asin(d / q3) h / 170 cm` to 0.05 deg. The crate implements eq. (15), the geometry
//!   `d = q3 sin(phi)`.
//! - The torque constant printed as "0.052 mNm/A" is taken as 0.052 Nm/A (Maxon RE 35).
//!
//! # Assumptions
//!
//! Values the papers leave out are chosen in the robot files and marked `# assumption:` there
//! (inertia tensors, rotor inertias, potentiometer and current-monitor scaling, F/T sensors, end
//! stops, viscous friction, the lower arm module's drives). Assumptions made in code:
//! - the patient's segments (Winter/Dempster: upper arm 2.8 %, forearm 1.6 %, hand 0.6 % of body
//!   mass, lengths 0.186 h, 0.146 h, 0.108 h) are rigid bodies on the links that carry them; their
//!   moment about the segment axis is 0.15 of the transverse one ([`Robot::with_patient`]). The
//!   robot's passive settings (d, lu, lower arm length) stay at the file's values;
//! - rotor inertia enters only as `rotor_inertia * ratio^2` on the mass matrix diagonal (rotor
//!   gyroscopic coupling neglected);
//! - the spring cable cannot push: below |DF| = x0 the spring force is zero;
//! - if the mass matrix of a (degenerate) robot is not positive definite,
//!   [`Robot::forward_dynamics`] returns zero acceleration instead of NaN. Non-finite joint
//!   values in give non-finite torques out: callers check their inputs.

mod description;
mod dynamics;
mod kinematics;
mod patient;
mod plausible;
mod rng;
#[cfg(test)]
mod tests;
mod unpowered;

use std::path::{Path, PathBuf};

use glam::{DAffine3, DVec3};

pub use patient::{Patient, PatientFit, SegmentData};
pub use plausible::{
    DERIVED_RANGES, PLAUSIBLE_RANGES, PlausibleRange, RangeApplies, plausible_range,
};
pub use rng::SplitMix64;
pub use unpowered::{UnpoweredTorques, unpowered_torques};

/// Joints in the largest robot supported (equals `ipc_types::MAX_JOINTS`).
pub const MAX_JOINTS: usize = 8;
/// Per-joint values in the robot file's joint order; entries at index >= `dof()` are 0.
pub type JointVector = [f64; MAX_JOINTS];
/// Joint-space mass matrix; identity outside the `dof x dof` block.
pub type MassMatrix = nalgebra::SMatrix<f64, MAX_JOINTS, MAX_JOINTS>;

/// How a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the joint axis; position in rad.
    Revolute,
    /// Translation along the joint axis; position in m.
    Prismatic,
}

/// Which Denavit-Hartenberg convention the robot file uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DhConvention {
    /// Standard: `Rz(theta) Tz(d) Tx(a) Rx(alpha)`; joint i turns about z of frame i-1; link i's
    /// frame sits at its distal end.
    Standard,
    /// Modified (Craig): `Rx(alpha) Tx(a) Rz(theta) Tz(d)`; joint i turns about z of frame i;
    /// link i's frame sits on its own joint axis.
    Modified,
}

/// Denavit-Hartenberg parameters of one joint, SI (m, rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dh {
    /// Link length a, m.
    pub a: f64,
    /// Link twist alpha, rad.
    pub alpha: f64,
    /// Link offset d, m (for a prismatic joint: added to the joint position).
    pub d: f64,
    /// Joint angle offset, rad (for a revolute joint: added to the joint position; for a
    /// prismatic joint: the fixed angle).
    pub theta_offset: f64,
}

/// Range of motion, end stops and speeds of a joint (rad, rad/s or m, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower end of the measured range of motion.
    pub rom_min: f64,
    /// Upper end of the measured range of motion.
    pub rom_max: f64,
    /// Lower mechanical end stop (at or a little below `rom_min`).
    pub stop_min: f64,
    /// Upper mechanical end stop (at or a little above `rom_max`).
    pub stop_max: f64,
    /// Largest speed the robot reaches, rad/s or m/s.
    pub max_speed: f64,
    /// Speed needed for therapy, rad/s or m/s (never above `max_speed`).
    pub therapy_speed: f64,
    /// Position of the supported rest posture, rad or m (inside the range of motion): where a
    /// session ends, lowered under control before the relay opens, so that the unpowered arm
    /// does not fall.
    pub rest: f64,
    /// How far from `rest` the joint still counts as in the rest posture, rad or m.
    pub rest_tolerance: f64,
}

impl JointLimits {
    /// Position `q` lies within the rest tolerance of the rest posture.
    pub fn in_rest_posture(&self, q: f64) -> bool {
        (q - self.rest).abs() <= self.rest_tolerance
    }

    /// In the rest posture and still: slower than the rest tolerance per second (not passing
    /// by). What the controller asks before going passive with power on.
    pub fn at_rest(&self, q: f64, qd: f64) -> bool {
        self.in_rest_posture(q) && qd.abs() <= self.rest_tolerance
    }
}

/// Motor, gear train and amplifier limit of a joint.
#[derive(Debug, Clone, PartialEq)]
pub struct Actuator {
    /// Reduction of each gear stage from the motor outwards (motor turns per output turn).
    pub gear_stages: Vec<f64>,
    /// Prismatic joints only: joint travel per output revolution of the gear train, m.
    pub lead_m_per_rev: Option<f64>,
    /// Motor torque constant, Nm/A.
    pub torque_constant_nm_per_a: f64,
    /// Amplifier current limit, A.
    pub current_limit_a: f64,
    /// Rotor (plus gear input) inertia on the motor shaft, kg m^2.
    pub rotor_inertia_kgm2: f64,
    /// Fraction of the motor torque that reaches the joint (0..=1).
    pub efficiency: f64,
    /// Motor terminal resistance (winding plus brushes), ohm: sets the dynamic braking torque of
    /// shorted windings.
    pub winding_resistance_ohm: f64,
    /// What holds the joint when motor power is off, besides friction and a spring.
    pub unpowered_hold: UnpoweredHold,
}

/// How a joint is held while the power relay is open, besides its friction and any spring: what
/// decides whether a stop that removes power lets the patient's arm fall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UnpoweredHold {
    /// Nothing: friction (and a spring) alone.
    Nothing,
    /// The relay's rest contact shorts the motor windings: the back-EMF drives a current that
    /// brakes the joint with `k_t^2 / R * N^2 * qd` (see [`Actuator::dynamic_braking_damping`]).
    DynamicBraking,
    /// A spring-applied holding brake: engaged unless its release line is energised, which io
    /// does only while it drives the joint and only with motor power on (so it engages when
    /// the relay opens or io disables the amplifier). Holds up to `holding_torque` at the joint
    /// (Nm, N for prismatic), slips beyond it with that torque.
    Brake {
        /// Joint-side holding torque (Nm) or force (N).
        holding_torque: f64,
        /// Time from the release line's drop to the full holding torque, s (0: at once, the
        /// file gives none).
        engagement_time_s: f64,
    },
}

impl Actuator {
    /// Product of the gear stages: motor turns per joint (output) turn.
    pub fn gear_ratio(&self) -> f64 {
        self.gear_stages.iter().product()
    }

    /// Motor shaft angle (rad) per unit of joint motion (rad for revolute, m for prismatic).
    pub fn transmission(&self) -> f64 {
        match self.lead_m_per_rev {
            Some(lead) => self.gear_ratio() * std::f64::consts::TAU / lead,
            None => self.gear_ratio(),
        }
    }

    /// Joint torque (Nm, or N for a prismatic joint) per motor ampere: kt * ratio * efficiency.
    pub fn torque_per_amp(&self) -> f64 {
        self.torque_constant_nm_per_a * self.transmission() * self.efficiency
    }

    /// Joint torque (or force) at the current limit.
    pub fn max_joint_torque(&self) -> f64 {
        self.torque_per_amp() * self.current_limit_a
    }

    /// Joint-side viscous coefficient of shorted windings, `k_t^2 / R * N^2` (Nm s/rad, or N s/m
    /// for a prismatic joint, N the transmission): the back-EMF `k_t N qd` drives `k_t N qd / R`
    /// through the short, which brakes with `k_t N` per ampere. Winding inductance (an electrical
    /// time constant well under a millisecond) is neglected.
    pub fn dynamic_braking_damping(&self) -> f64 {
        let n = self.transmission();
        self.torque_constant_nm_per_a * self.torque_constant_nm_per_a / self.winding_resistance_ohm
            * n
            * n
    }

    /// Viscous coefficient that acts while power is off: the dynamic braking's, or 0.
    pub fn unpowered_damping(&self) -> f64 {
        match self.unpowered_hold {
            UnpoweredHold::DynamicBraking => self.dynamic_braking_damping(),
            _ => 0.0,
        }
    }

    /// Holding torque (or force) of a brake while power is off, or 0.
    pub fn unpowered_holding_torque(&self) -> f64 {
        match self.unpowered_hold {
            UnpoweredHold::Brake { holding_torque, .. } => holding_torque,
            _ => 0.0,
        }
    }

    /// Engagement time of a brake, s, or 0 (no brake, or none given).
    pub fn brake_engagement_time_s(&self) -> f64 {
        match self.unpowered_hold {
            UnpoweredHold::Brake {
                engagement_time_s, ..
            } => engagement_time_s,
            _ => 0.0,
        }
    }

    /// Rotor inertia seen at the joint: rotor inertia * transmission^2.
    pub fn reflected_inertia(&self) -> f64 {
        let n = self.transmission();
        self.rotor_inertia_kgm2 * n * n
    }
}

/// Incremental encoder on the motor shaft.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Encoder {
    /// Counts per motor revolution (after quadrature decoding).
    pub counts_per_motor_rev: f64,
}

/// Absolute potentiometer on the joint, read by an ADC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Potentiometer {
    /// Largest ADC code (2^bits - 1).
    pub adc_max_code: u32,
    /// Joint position that reads `code_min`, rad or m.
    pub angle_min: f64,
    /// Joint position that reads `code_max`, rad or m.
    pub angle_max: f64,
    /// ADC code at `angle_min`.
    pub code_min: u32,
    /// ADC code at `angle_max`.
    pub code_max: u32,
    /// Standard deviation of the reading's noise, rad (m for a prismatic joint).
    pub noise_std_rad: f64,
    /// First-order lag of the reading (wire and anti-alias filter), s.
    pub lag_time_constant_s: f64,
}

/// Amplifier current monitor, read by an ADC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentMonitor {
    /// Motor current per (signed) ADC code, A.
    pub amps_per_code: f64,
}

/// Joint friction, eq. (16) of the ARMin III paper (Nef, Guidali, Riener 2009): `tau_f = sgn(w) tau_s + c w`, joint side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Friction {
    /// Breakaway (static) torque tau_s, Nm (N for prismatic).
    pub static_nm: f64,
    /// Viscous coefficient c, Nm s/rad (N s/m for prismatic).
    pub viscous_nm_s_per_rad: f64,
}

/// Rigid body moved by a joint, in that joint's link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Link {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Centre of mass in the link frame, m.
    pub com_m: [f64; 3],
    /// Principal-axis moments [ixx, iyy, izz] about the centre of mass, in link frame axes, kg m^2.
    pub inertia_kgm2: [f64; 3],
    /// Products of inertia [ixy, ixz, iyz] about the centre of mass (tensor entries, i.e.
    /// `I[0][1] = ixy`), kg m^2. Zero when the link frame axes are principal axes.
    pub inertia_products_kgm2: [f64; 3],
}

/// One joint of the robot with everything attached to it.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Name used on the command line and in files.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Denavit-Hartenberg parameters in the robot's convention.
    pub dh: Dh,
    /// Range of motion, end stops, speeds.
    pub limits: JointLimits,
    /// Motor and gears.
    pub actuator: Actuator,
    /// Motor encoder.
    pub encoder: Encoder,
    /// Joint potentiometer.
    pub pot: Potentiometer,
    /// Amplifier current monitor.
    pub current_monitor: CurrentMonitor,
    /// Joint friction.
    pub friction: Friction,
    /// The body this joint moves.
    pub link: Link,
}

impl Joint {
    /// Joint motion (rad or m) per encoder count.
    pub fn rad_per_count(&self) -> f64 {
        std::f64::consts::TAU / (self.encoder.counts_per_motor_rev * self.actuator.transmission())
    }

    /// Joint position for a potentiometer code (linear map, not clamped).
    pub fn pot_code_to_position(&self, code: f64) -> f64 {
        let p = &self.pot;
        let span = f64::from(p.code_max) - f64::from(p.code_min);
        p.angle_min + (code - f64::from(p.code_min)) * (p.angle_max - p.angle_min) / span
    }

    /// Potentiometer code for a joint position: unclamped and unrounded.
    pub fn position_to_pot_code(&self, q: f64) -> f64 {
        let p = &self.pot;
        let span = f64::from(p.code_max) - f64::from(p.code_min);
        f64::from(p.code_min) + (q - p.angle_min) * span / (p.angle_max - p.angle_min)
    }
}

/// A point fixed on a link, e.g. the end point or the humerus head.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPoint {
    /// Joint index whose link carries the point.
    pub link: usize,
    /// Position in that link's frame, m.
    pub offset_m: DVec3,
}

/// Force/torque sensor (cuff sensor) fixed on a link; sensor axes parallel to the link frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FtSensor {
    /// Name, e.g. `upper_arm_cuff`.
    pub name: String,
    /// Joint index whose link carries the sensor.
    pub link: usize,
    /// Sensor origin (where forces act and torques are taken) in the link frame, m.
    pub position_m: DVec3,
    /// Force per gauge count, N.
    pub n_per_count: f64,
    /// Torque per gauge count, Nm.
    pub nm_per_count: f64,
    /// Measuring range of each force axis (+-), N.
    pub max_force_n: f64,
    /// Measuring range of each torque axis (+-), Nm.
    pub max_torque_nm: f64,
}

/// Passive spring weight compensation on one revolute joint (the ARMin III paper (Nef, Guidali, Riener 2009), eq. (18)-(20), Fig. 9).
///
/// A spring of stiffness `k` pulls a cable from the deviation point D to the fixation point F on
/// the joint's flange (centre C). With `|DC|`, `|CF|` and the joint angle measured from
/// `zero_angle` (where F is opposite D and the spring is longest), `|DF| = sqrt(DC^2 + CF^2 +
/// 2 DC CF cos(q - q0))`, the spring force is `k (|DF| - x0)` (never negative: a slack cable
/// pulls nothing) and its torque is `F DC CF sin(q - q0) / |DF|`. With `x0 = 0` this is eq. (19).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringCompensation {
    /// Joint index the spring acts on.
    pub joint: usize,
    /// Spring constant, N/m.
    pub stiffness_n_per_m: f64,
    /// Distance deviation point D to flange centre C, m.
    pub dc_m: f64,
    /// Distance flange centre C to cable fixation F, m.
    pub cf_m: f64,
    /// Cable length offset x0, m (spring deflection = |DF| - x0).
    pub cable_offset_m: f64,
    /// Joint angle at which the spring is longest (F opposite D), rad.
    pub zero_angle: f64,
}

impl SpringCompensation {
    /// Cable length |DF| at joint angle `q`, m.
    pub fn cable_length(&self, q: f64) -> f64 {
        let (dc, cf) = (self.dc_m, self.cf_m);
        (dc * dc + cf * cf + 2.0 * dc * cf * (q - self.zero_angle).cos())
            .max(0.0)
            .sqrt()
    }

    /// Spring force at joint angle `q`, N (zero while the cable is slack).
    pub fn force(&self, q: f64) -> f64 {
        (self.stiffness_n_per_m * (self.cable_length(q) - self.cable_offset_m)).max(0.0)
    }

    /// Torque the spring applies to the joint at angle `q`, Nm, positive towards larger `q`.
    pub fn torque(&self, q: f64) -> f64 {
        let len = self.cable_length(q);
        if len <= f64::EPSILON {
            return 0.0;
        }
        self.force(q) * self.dc_m * self.cf_m * (q - self.zero_angle).sin() / len
    }
}

/// Which patient arm segment a link carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segment {
    /// Upper arm (humerus): 2.8 % of body mass (Winter).
    UpperArm,
    /// Forearm: 1.6 % of body mass.
    Forearm,
    /// Hand: 0.6 % of body mass.
    Hand,
}

/// Where a patient's arm segment sits on the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentAttachment {
    /// Which segment.
    pub segment: Segment,
    /// Joint index whose link carries it (through a cuff or the hand grip).
    pub link: usize,
    /// The segment's proximal joint centre in that link frame, m (humerus head, elbow, wrist).
    pub proximal_m: DVec3,
    /// Unit vector from proximal to distal along the segment, in the link frame.
    pub direction: DVec3,
    /// For a hand carried on the forearm link: the hand starts one forearm length along
    /// `direction` from `proximal_m` (the wrist is not a joint of the robot).
    pub after_forearm: bool,
}

/// ARMin III patient fit, eq. (14)-(15) of the ARMin III paper (Nef, Guidali, Riener 2009): `d = d_ref h / h_ref`,
/// `phi = asin(d / q3)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientFitModel {
    /// Shoulder offset d for the reference body height, m (36 mm).
    pub d_ref_m: f64,
    /// Reference body height, m (1.70 m).
    pub h_ref_m: f64,
    /// Length of segment q3, m (22.8 cm).
    pub q3_m: f64,
    /// Body heights the robot fits, m.
    pub height_min_m: f64,
    /// Body heights the robot fits, m.
    pub height_max_m: f64,
    /// Range of the passive joint P1, rad (+-40 deg).
    pub phi_min: f64,
    /// Range of the passive joint P1, rad.
    pub phi_max: f64,
}

/// A robot: joints, chain, sensors, spring, patient interface. Loaded from a TOML file.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    /// Robot name from the file.
    pub name: String,
    /// Joints in the robot file's joint order (the order of every sample and of the command line).
    pub joints: Vec<Joint>,
    /// Joint indices from the base outwards.
    pub chain_order: Vec<usize>,
    /// Denavit-Hartenberg convention of every joint's `dh`.
    pub convention: DhConvention,
    /// Pose of DH frame 0 in the base (world) frame.
    pub base: DAffine3,
    /// Gravity in the base frame, m/s^2.
    pub gravity: DVec3,
    /// Passive weight compensation, if any.
    pub spring: Option<SpringCompensation>,
    /// Force/torque sensors (at most 2).
    pub ft_sensors: Vec<FtSensor>,
    /// End point (hand grip).
    pub end_point: BodyPoint,
    /// Humerus head (shoulder centre) of a patient fitted to the robot.
    pub humerus_head: BodyPoint,
    /// Links that carry the patient's arm segments.
    pub patient_attachment: Vec<SegmentAttachment>,
    /// Patient fit model (ARMin III eq. (14)-(15)), if the robot has one.
    pub patient_fit: Option<PatientFitModel>,
    /// File the robot was loaded from.
    pub source: PathBuf,
}

/// Why a robot file could not be loaded. Every variant names the file.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotLoadError {
    /// The file could not be read.
    Read {
        /// The robot file.
        file: PathBuf,
        /// The operating system's message.
        message: String,
    },
    /// The file is not valid TOML, misses a key, has a key of the wrong type or an unknown key.
    Parse {
        /// The robot file.
        file: PathBuf,
        /// Dotted key the problem is at (empty when the TOML syntax itself is broken).
        key: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value is outside what is allowed.
    Invalid {
        /// The robot file.
        file: PathBuf,
        /// Dotted key, e.g. `joints[2].actuator.current_limit_a`.
        key: String,
        /// The value found.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

impl std::fmt::Display for RobotLoadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Read { file, message } => {
                write!(f, "{}: cannot read robot file: {message}", file.display())
            }
            Self::Parse { file, key, message } if key.is_empty() => {
                write!(f, "{}: {message}", file.display())
            }
            Self::Parse { file, key, message } => {
                write!(f, "{}: key `{key}`: {message}", file.display())
            }
            Self::Invalid {
                file,
                key,
                value,
                allowed,
            } => write!(
                f,
                "{}: key `{key}` has value {value}, allowed: {allowed}",
                file.display()
            ),
        }
    }
}

impl std::error::Error for RobotLoadError {}

impl Robot {
    /// Reads, parses and validates the robot file at `path`.
    pub fn load(path: &Path) -> Result<Robot, RobotLoadError> {
        let text = std::fs::read_to_string(path).map_err(|e| RobotLoadError::Read {
            file: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates robot file text; `origin` names the file in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Robot, RobotLoadError> {
        description::parse(text, origin)
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Index of the joint called `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Pose of every joint's link frame in the base frame, indexed by joint index; identity at
    /// index >= `dof()`.
    pub fn link_frames(&self, q: &JointVector) -> [DAffine3; MAX_JOINTS] {
        kinematics::link_frames(self, q)
    }

    /// Position of a point fixed on a link, in the base frame.
    pub fn point_position(&self, q: &JointVector, point: &BodyPoint) -> DVec3 {
        let frames = self.link_frames(q);
        frames[point.link].transform_point3(point.offset_m)
    }

    /// End point (hand grip) in the base frame, m.
    pub fn end_point(&self, q: &JointVector) -> DVec3 {
        self.point_position(q, &self.end_point)
    }

    /// Humerus head (shoulder centre) in the base frame, m.
    pub fn humerus_head(&self, q: &JointVector) -> DVec3 {
        self.point_position(q, &self.humerus_head)
    }

    /// G(q): the torque gravity demands, i.e. what the motors must supply to hold still.
    pub fn gravity_torque(&self, q: &JointVector) -> JointVector {
        dynamics::gravity_torque(self, q)
    }

    /// Torque the passive spring supplies, in the motor-torque sign convention (positive where
    /// it holds against gravity on ARMin III's arm elevation). Zero for joints without spring.
    pub fn spring_torque(&self, q: &JointVector) -> JointVector {
        let mut tau = [0.0; MAX_JOINTS];
        if let Some(s) = &self.spring {
            tau[s.joint] = s.torque(q[s.joint]);
        }
        tau
    }

    /// Friction torque a motor must supply to overcome friction at speed `qd`:
    /// `tanh(w / smoothing_speed) tau_s + c w` (exact sign function if `smoothing_speed <= 0`).
    pub fn friction_torque(&self, qd: &JointVector, smoothing_speed: f64) -> JointVector {
        let mut tau = [0.0; MAX_JOINTS];
        for (j, joint) in self.joints.iter().enumerate() {
            let w = qd[j];
            let sign = if smoothing_speed > 0.0 {
                (w / smoothing_speed).tanh()
            } else if w > 0.0 {
                1.0
            } else if w < 0.0 {
                -1.0
            } else {
                0.0
            };
            tau[j] = sign * joint.friction.static_nm + joint.friction.viscous_nm_s_per_rad * w;
        }
        tau
    }

    /// M(q), with the reflected rotor inertia on the diagonal; identity outside `dof x dof`.
    pub fn mass_matrix(&self, q: &JointVector) -> MassMatrix {
        dynamics::mass_matrix(self, q)
    }

    /// C(q, qd) qd: Coriolis and centrifugal torques.
    pub fn coriolis_torque(&self, q: &JointVector, qd: &JointVector) -> JointVector {
        dynamics::coriolis_torque(self, q, qd)
    }

    /// M(q) qdd + C(q, qd) qd + G(q) (no friction, no spring).
    pub fn inverse_dynamics(
        &self,
        q: &JointVector,
        qd: &JointVector,
        qdd: &JointVector,
    ) -> JointVector {
        dynamics::inverse_dynamics(self, q, qd, qdd)
    }

    /// qdd = M(q)^-1 (tau - C(q, qd) qd - G(q)).
    pub fn forward_dynamics(
        &self,
        q: &JointVector,
        qd: &JointVector,
        tau: &JointVector,
    ) -> JointVector {
        dynamics::forward_dynamics(self, q, qd, tau)
    }

    /// This robot with the patient's passive arm segments added to the links that carry them
    /// (`patient_attachment`). Call it on the robot as loaded: calling it again adds the arm again.
    /// A patient with a non-finite or non-positive height or mass adds nothing.
    pub fn with_patient(&self, patient: &Patient) -> Robot {
        patient::with_patient(self, patient)
    }

    /// Mass the patient's arm segments add to the robot's links, kg.
    pub fn added_patient_mass(&self, patient: &Patient) -> f64 {
        patient::added_mass(self, patient)
    }

    /// ARMin III eq. (14)-(15): shoulder offset d and P1 angle phi for a body height; `None` if
    /// the robot has no fit model or the height (or the resulting phi) is outside its range.
    pub fn patient_fit(&self, height_m: f64) -> Option<PatientFit> {
        patient::fit(self.patient_fit.as_ref()?, height_m)
    }
}
