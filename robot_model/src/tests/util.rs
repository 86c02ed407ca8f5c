//! Test helpers: the shipped robot files and small synthetic robots written as TOML.

use std::path::{Path, PathBuf};

use crate::{JointVector, MAX_JOINTS, Robot, SplitMix64};

pub fn robots_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../robots")
}

pub fn armin3_path() -> PathBuf {
    robots_dir().join("armin3.toml")
}

pub fn armin3_text() -> String {
    std::fs::read_to_string(armin3_path()).unwrap()
}

pub fn armin3() -> Robot {
    Robot::load(&armin3_path()).unwrap()
}

pub fn armin3_lower_arm() -> Robot {
    Robot::load(&robots_dir().join("armin3_lower_arm.toml")).unwrap()
}

/// Joint vector from degrees of the first entries (revolute joints).
pub fn deg(values: &[f64]) -> JointVector {
    let mut q = [0.0; MAX_JOINTS];
    for (i, v) in values.iter().enumerate() {
        q[i] = v.to_radians();
    }
    q
}

/// Joint vector from SI values.
pub fn jv(values: &[f64]) -> JointVector {
    let mut q = [0.0; MAX_JOINTS];
    q[..values.len()].copy_from_slice(values);
    q
}

/// A synthetic joint for test robots.
#[derive(Debug, Clone)]
pub struct TestJoint {
    pub name: &'static str,
    pub prismatic: bool,
    /// a (m), alpha (deg), d (m), theta offset (deg)
    pub dh: [f64; 4],
    pub mass: f64,
    pub com: [f64; 3],
    pub inertia: [f64; 3],
    pub rotor_inertia: f64,
    pub gear: f64,
}

impl TestJoint {
    pub fn revolute(
        name: &'static str,
        dh: [f64; 4],
        mass: f64,
        com: [f64; 3],
        inertia: [f64; 3],
    ) -> Self {
        Self {
            name,
            prismatic: false,
            dh,
            mass,
            com,
            inertia,
            rotor_inertia: 0.0,
            gear: 1.0,
        }
    }

    fn toml(&self) -> String {
        let [a, alpha, d, theta] = self.dh;
        let (kind, limits, pot, friction, lead) = if self.prismatic {
            (
                "prismatic",
                "rom_m = [-0.3, 0.3]\nend_stops_m = [-0.35, 0.35]\nmax_speed_m_s = 1.0\ntherapy_speed_m_s = 0.5\nrest_m = 0.0\nrest_tolerance_m = 0.01",
                "range_m = [-0.4, 0.4]\nnoise_std_m = 0.0001",
                "static_n = 1.0\nviscous_n_s_per_m = 2.0",
                "lead_m_per_rev = 0.01\n",
            )
        } else {
            (
                "revolute",
                "rom_deg = [-170.0, 170.0]\nend_stops_deg = [-175.0, 175.0]\nmax_speed_deg_s = 180.0\ntherapy_speed_deg_s = 90.0\nrest_deg = 0.0\nrest_tolerance_deg = 3.0",
                "range_deg = [-180.0, 180.0]\nnoise_std_deg = 0.1",
                "static_nm = 1.0\nviscous_nm_s_per_rad = 0.5",
                "",
            )
        };
        format!(
            r#"
[[joints]]
name = "{name}"
kind = "{kind}"
[joints.dh]
a_m = {a:?}
alpha_deg = {alpha:?}
d_m = {d:?}
theta_offset_deg = {theta:?}
[joints.limits]
{limits}
[joints.actuator]
gear_stages = [{gear:?}]
{lead}torque_constant_nm_per_a = 0.05
current_limit_a = 5.0
rotor_inertia_kgm2 = {rotor:?}
efficiency = 0.8
winding_resistance_ohm = 1.0
unpowered_hold = "none"
[joints.encoder]
counts_per_motor_rev = 4000.0
[joints.pot]
adc_bits = 12
code_range = [0, 4095]
{pot}
lag_time_constant_s = 0.0
[joints.current_monitor]
amps_per_code = 0.001
[joints.friction]
{friction}
[joints.link]
mass_kg = {mass:?}
com_m = {com:?}
inertia_kgm2 = {inertia:?}
"#,
            name = self.name,
            gear = self.gear,
            rotor = self.rotor_inertia,
            mass = self.mass,
            com = self.com,
            inertia = self.inertia,
        )
    }
}

/// TOML text of a robot from joints (file order), chain order by name, convention.
pub fn robot_toml(
    convention: &str,
    gravity: [f64; 3],
    joints: &[TestJoint],
    chain: &[&str],
) -> String {
    let last = chain.last().unwrap();
    let mut s = format!(
        "name = \"test\"\ndh_convention = \"{convention}\"\ngravity_m_s2 = {gravity:?}\nchain_order = {chain:?}\n\
         [end_point]\nlink = \"{last}\"\noffset_m = [0.0, 0.0, 0.0]\n\
         [humerus_head]\nlink = \"{first}\"\noffset_m = [0.0, 0.0, 0.0]\n",
        first = chain[0],
    );
    for j in joints {
        s.push_str(&j.toml());
    }
    s
}

pub fn build(convention: &str, gravity: [f64; 3], joints: &[TestJoint], chain: &[&str]) -> Robot {
    let text = robot_toml(convention, gravity, joints, chain);
    match Robot::from_toml_str(&text, Path::new("test.toml")) {
        Ok(r) => r,
        Err(e) => panic!("{e}\n{text}"),
    }
}

/// Deterministic pseudo-random numbers for test configurations (splitmix64).
pub struct Rng(SplitMix64);

impl Rng {
    /// A generator whose sequence is determined by `seed`.
    pub fn new(seed: u64) -> Self {
        Self(SplitMix64::new(seed))
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.0.uniform()
    }

    /// A joint vector inside each joint's range of motion.
    pub fn config(&mut self, robot: &Robot) -> JointVector {
        let mut q = [0.0; MAX_JOINTS];
        for (j, joint) in robot.joints.iter().enumerate() {
            q[j] = self.range(joint.limits.rom_min, joint.limits.rom_max);
        }
        q
    }

    /// A joint vector with entries in [-s, s) for the robot's joints.
    pub fn vector(&mut self, robot: &Robot, s: f64) -> JointVector {
        let mut v = [0.0; MAX_JOINTS];
        for x in v.iter_mut().take(robot.dof()) {
            *x = self.range(-s, s);
        }
        v
    }
}
