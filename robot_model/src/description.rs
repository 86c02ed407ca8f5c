//! The robot file: its TOML format (serde, unknown keys refused), conversion to SI and validation
//! with errors that name the file, the dotted key, the value and what is allowed.
//!
//! Angles are written in degrees where a human writes them (keys end in `_deg`, `_deg_s`);
//! everything is converted to rad, m, s on load. A unit-carrying key says its unit in its name
//! and exists in a revolute and a prismatic form (`rom_deg` / `rom_m`); a joint must use the
//! form of its kind.

use std::path::Path;

use glam::{DAffine3, DMat3, DQuat, DVec3, EulerRot};
use nalgebra::Matrix3;
use serde::Deserialize;

use crate::plausible::{RangeApplies, derived_range, plausible_range};
use crate::{
    Actuator, BodyPoint, CurrentMonitor, Dh, DhConvention, Encoder, Friction, FtSensor, Joint,
    JointKind, JointLimits, Link, MAX_JOINTS, PatientFitModel, Potentiometer, Robot,
    RobotLoadError, Segment, SegmentAttachment, SpringCompensation, UnpoweredHold,
};

/// Most force/torque sensors a robot may have (equals `ipc_types::MAX_FT_SENSORS`).
pub(crate) const MAX_FT_SENSORS: usize = 2;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: String,
    dh_convention: RawConvention,
    gravity_m_s2: [f64; 3],
    #[serde(default)]
    base: Option<RawPose>,
    chain_order: Vec<JointRef>,
    joints: Vec<RawJoint>,
    end_point: RawPoint,
    humerus_head: RawPoint,
    #[serde(default)]
    spring: Option<RawSpring>,
    #[serde(default)]
    ft_sensors: Vec<RawFt>,
    #[serde(default)]
    patient_attachment: Vec<RawAttachment>,
    #[serde(default)]
    patient_fit: Option<RawFit>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "lowercase")]
enum RawConvention {
    Standard,
    Modified,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "lowercase")]
enum RawKind {
    Revolute,
    Prismatic,
}

/// A joint named in the file: by name (preferred) or by 0-based index.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum JointRef {
    Index(i64),
    Name(String),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPose {
    translation_m: [f64; 3],
    /// Roll about x, pitch about y, yaw about z; applied as Rz(yaw) Ry(pitch) Rx(roll).
    rpy_deg: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    name: String,
    kind: RawKind,
    dh: RawDh,
    limits: RawLimits,
    actuator: RawActuator,
    encoder: RawEncoder,
    pot: RawPot,
    current_monitor: RawCurrentMonitor,
    friction: RawFriction,
    link: RawLink,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDh {
    a_m: f64,
    alpha_deg: f64,
    d_m: f64,
    theta_offset_deg: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLimits {
    rom_deg: Option<[f64; 2]>,
    rom_m: Option<[f64; 2]>,
    end_stops_deg: Option<[f64; 2]>,
    end_stops_m: Option<[f64; 2]>,
    max_speed_deg_s: Option<f64>,
    max_speed_m_s: Option<f64>,
    therapy_speed_deg_s: Option<f64>,
    therapy_speed_m_s: Option<f64>,
    rest_deg: Option<f64>,
    rest_m: Option<f64>,
    rest_tolerance_deg: Option<f64>,
    rest_tolerance_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawActuator {
    gear_stages: Vec<f64>,
    lead_m_per_rev: Option<f64>,
    torque_constant_nm_per_a: f64,
    current_limit_a: f64,
    rotor_inertia_kgm2: f64,
    efficiency: f64,
    winding_resistance_ohm: f64,
    /// Required: every robot file says how each joint is held without power.
    unpowered_hold: RawHold,
    brake_torque_nm: Option<f64>,
    brake_force_n: Option<f64>,
    /// Time from the release line's de-energising to the brake's full torque; absent: 0 (the
    /// brake holds in the cycle its line drops, an engagement delay not modelled).
    brake_engagement_time_s: Option<f64>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "snake_case")]
enum RawHold {
    None,
    DynamicBraking,
    Brake,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEncoder {
    counts_per_motor_rev: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPot {
    adc_bits: u32,
    code_range: [i64; 2],
    range_deg: Option<[f64; 2]>,
    range_m: Option<[f64; 2]>,
    noise_std_deg: Option<f64>,
    noise_std_m: Option<f64>,
    lag_time_constant_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCurrentMonitor {
    amps_per_code: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFriction {
    static_nm: Option<f64>,
    viscous_nm_s_per_rad: Option<f64>,
    static_n: Option<f64>,
    viscous_n_s_per_m: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLink {
    mass_kg: Option<f64>,
    com_m: Option<[f64; 3]>,
    inertia_kgm2: Option<[f64; 3]>,
    inertia_products_kgm2: Option<[f64; 3]>,
    parts: Option<Vec<RawPart>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPart {
    name: String,
    mass_kg: f64,
    com_m: [f64; 3],
    inertia_kgm2: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPoint {
    link: JointRef,
    offset_m: [f64; 3],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpring {
    joint: JointRef,
    stiffness_n_per_m: f64,
    dc_m: f64,
    cf_m: f64,
    cable_offset_m: f64,
    zero_angle_deg: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFt {
    name: String,
    link: JointRef,
    position_m: [f64; 3],
    n_per_count: f64,
    nm_per_count: f64,
    max_force_n: f64,
    max_torque_nm: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum RawSegment {
    UpperArm,
    Forearm,
    Hand,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAttachment {
    segment: RawSegment,
    link: JointRef,
    proximal_m: [f64; 3],
    direction: [f64; 3],
    #[serde(default)]
    after_forearm: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFit {
    d_ref_mm: f64,
    h_ref_cm: f64,
    q3_mm: f64,
    height_range_cm: [f64; 2],
    phi_range_deg: [f64; 2],
}

/// Parses and validates a robot file's text.
pub(crate) fn parse(text: &str, origin: &Path) -> Result<Robot, RobotLoadError> {
    let raw: RawRobot = toml::from_str(text).map_err(|e| parse_error(text, origin, &e))?;
    Validator { file: origin }.robot(raw)
}

/// Turns a TOML/serde error into [`RobotLoadError::Parse`], naming the dotted key at the error's
/// position (found in a spanned parse of the same text).
fn parse_error(text: &str, origin: &Path, err: &toml::de::Error) -> RobotLoadError {
    let message = err.to_string().trim_end().to_string();
    let mut key = String::new();
    if let (Some(span), Ok(doc)) = (err.span(), toml::de::DeTable::parse(text)) {
        key = key_at(doc.get_ref(), span.start, String::new());
        // A missing key is reported at the table that lacks it: name the key itself.
        if let Some(missing) = err.message().strip_prefix("missing field `")
            && let Some(name) = missing.split('`').next()
        {
            key = if key.is_empty() {
                name.to_string()
            } else {
                format!("{key}.{name}")
            };
        }
    }
    RobotLoadError::Parse {
        file: origin.to_path_buf(),
        key,
        message,
    }
}

/// Dotted key path of the deepest table entry whose key or value contains byte `pos`.
fn key_at(table: &toml::de::DeTable<'_>, pos: usize, prefix: String) -> String {
    for (k, v) in table.iter() {
        let name = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        if k.span().contains(&pos) {
            return name;
        }
        if let Some(found) = value_key_at(v, pos, &name) {
            return found;
        }
    }
    prefix
}

fn value_key_at(
    v: &toml::Spanned<toml::de::DeValue<'_>>,
    pos: usize,
    name: &str,
) -> Option<String> {
    match v.get_ref() {
        toml::de::DeValue::Table(t) => {
            let inner = key_at(t, pos, name.to_string());
            if inner != name || v.span().contains(&pos) {
                return Some(inner);
            }
            None
        }
        toml::de::DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                let item_name = format!("{name}[{i}]");
                if let Some(found) = value_key_at(item, pos, &item_name) {
                    return Some(found);
                }
                if item.span().contains(&pos) {
                    return Some(item_name);
                }
            }
            v.span().contains(&pos).then(|| name.to_string())
        }
        _ => v.span().contains(&pos).then(|| name.to_string()),
    }
}

/// Checks values and builds the [`Robot`]; every error names `file`.
struct Validator<'a> {
    file: &'a Path,
}

type Res<T> = Result<T, RobotLoadError>;

/// The numbers of one key's value: a number, a pair or a vector.
trait Numbers: std::fmt::Debug {
    fn numbers(&self) -> &[f64];
}

impl Numbers for f64 {
    fn numbers(&self) -> &[f64] {
        std::slice::from_ref(self)
    }
}

impl<const N: usize> Numbers for [f64; N] {
    fn numbers(&self) -> &[f64] {
        self
    }
}

impl Validator<'_> {
    fn invalid(
        &self,
        key: &str,
        value: impl std::fmt::Debug,
        allowed: impl Into<String>,
    ) -> RobotLoadError {
        RobotLoadError::Invalid {
            file: self.file.to_path_buf(),
            key: key.to_string(),
            value: format!("{value:?}"),
            allowed: allowed.into(),
        }
    }

    /// Checks the value at `key`, as written in the file, against its plausible range
    /// ([`crate::PLAUSIBLE_RANGES`]); non-finite numbers are never plausible.
    fn plausible(&self, key: &str, v: &impl Numbers) -> Res<()> {
        let Some(range) = plausible_range(key) else {
            // Fail safe: a number without a documented range is not accepted.
            return Err(self.invalid(
                key,
                v,
                "a key with a plausible range (none is defined for it: add it to robot_model's PLAUSIBLE_RANGES)",
            ));
        };
        let numbers = v.numbers();
        let ok = match range.applies {
            RangeApplies::Each => numbers.iter().all(|x| range.contains(*x)),
            RangeApplies::Length => {
                numbers.iter().all(|x| x.is_finite())
                    && range.contains(numbers.iter().map(|x| x * x).sum::<f64>().sqrt())
            }
        };
        if ok {
            Ok(())
        } else {
            Err(self.invalid(key, v, range.describe()))
        }
    }

    /// Checks a quantity computed from the file's numbers against its range in
    /// [`crate::DERIVED_RANGES`]; the error names `key`, the number that sets it.
    fn derived(&self, key: &str, written: impl std::fmt::Debug, name: &str, value: f64) -> Res<()> {
        match derived_range(name) {
            Some(range) if range.contains(value) => Ok(()),
            Some(range) => Err(self.invalid(
                key,
                written,
                format!(
                    "a value for which the {name} ({value}) is from {} to {} (plausible range: {})",
                    range.min, range.max, range.why
                ),
            )),
            None => Err(self.invalid(key, written, format!("a defined range for {name}"))),
        }
    }

    fn finite(&self, key: &str, v: f64) -> Res<f64> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.invalid(key, v, "a finite number"))
        }
    }

    fn finite3(&self, key: &str, v: [f64; 3]) -> Res<DVec3> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(DVec3::from_array(v))
        } else {
            Err(self.invalid(key, v, "three finite numbers"))
        }
    }

    fn positive(&self, key: &str, v: f64) -> Res<f64> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(key, v, "a finite number > 0"))
        }
    }

    fn non_negative(&self, key: &str, v: f64) -> Res<f64> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.invalid(key, v, "a finite number >= 0"))
        }
    }

    fn range(&self, key: &str, v: f64, min: f64, max: f64) -> Res<f64> {
        if v.is_finite() && v >= min && v <= max {
            Ok(v)
        } else {
            Err(self.invalid(key, v, format!("a number from {min} to {max}")))
        }
    }

    /// An ordered pair `[min, max]` with `min < max`.
    fn ordered(&self, key: &str, v: [f64; 2]) -> Res<[f64; 2]> {
        if v[0].is_finite() && v[1].is_finite() && v[0] < v[1] {
            Ok(v)
        } else {
            Err(self.invalid(key, v, "[min, max] with finite min < max"))
        }
    }

    /// Picks the key matching the joint kind (`deg` for revolute, `m` for prismatic) and
    /// converts it to SI with `to_si`; the other form must be absent.
    fn by_kind<T: Numbers + Copy>(
        &self,
        prefix: &str,
        kind: JointKind,
        (rev_key, rev): (&str, Option<T>),
        (pri_key, pri): (&str, Option<T>),
        to_si: impl Fn(T) -> T,
    ) -> Res<(String, T)> {
        let (want_key, want, other_key, other) = match kind {
            JointKind::Revolute => (rev_key, rev, pri_key, pri),
            JointKind::Prismatic => (pri_key, pri, rev_key, rev),
        };
        let kind_name = match kind {
            JointKind::Revolute => "revolute",
            JointKind::Prismatic => "prismatic",
        };
        if let Some(v) = other {
            return Err(self.invalid(
                &format!("{prefix}.{other_key}"),
                v,
                format!("no `{other_key}` on a {kind_name} joint (use `{want_key}`)"),
            ));
        }
        let full = format!("{prefix}.{want_key}");
        match want {
            Some(v) => {
                self.plausible(&full, &v)?;
                Ok((full, to_si(v)))
            }
            None => Err(self.invalid(
                &full,
                "missing",
                format!("`{want_key}` is required on a {kind_name} joint"),
            )),
        }
    }

    fn joint_ref(&self, key: &str, r: &JointRef, names: &[String]) -> Res<usize> {
        match r {
            JointRef::Index(i) => usize::try_from(*i)
                .ok()
                .filter(|i| *i < names.len())
                .ok_or_else(|| {
                    self.invalid(
                        key,
                        i,
                        format!("a joint index from 0 to {}", names.len() - 1),
                    )
                }),
            JointRef::Name(n) => names
                .iter()
                .position(|x| x == n)
                .ok_or_else(|| self.invalid(key, n, format!("one of the joint names {names:?}"))),
        }
    }

    fn robot(&self, raw: RawRobot) -> Res<Robot> {
        if raw.name.trim().is_empty() {
            return Err(self.invalid("name", &raw.name, "a non-empty name"));
        }
        let n = raw.joints.len();
        if n == 0 || n > MAX_JOINTS {
            return Err(self.invalid(
                "joints",
                format!("{n} joints"),
                format!("1 to {MAX_JOINTS} joints"),
            ));
        }
        let mut names: Vec<String> = Vec::with_capacity(n);
        for (i, j) in raw.joints.iter().enumerate() {
            let key = format!("joints[{i}].name");
            let ok = !j.name.is_empty()
                && j.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            if !ok {
                return Err(self.invalid(&key, &j.name, "a non-empty name of A-Z a-z 0-9 _ -"));
            }
            if names.contains(&j.name) {
                return Err(self.invalid(&key, &j.name, "a name no other joint has"));
            }
            names.push(j.name.clone());
        }

        let convention = match raw.dh_convention {
            RawConvention::Standard => DhConvention::Standard,
            RawConvention::Modified => DhConvention::Modified,
        };
        self.plausible("gravity_m_s2", &raw.gravity_m_s2)?;
        let gravity = self.finite3("gravity_m_s2", raw.gravity_m_s2)?;
        let base = match &raw.base {
            None => DAffine3::IDENTITY,
            Some(p) => {
                self.plausible("base.translation_m", &p.translation_m)?;
                self.plausible("base.rpy_deg", &p.rpy_deg)?;
                let t = self.finite3("base.translation_m", p.translation_m)?;
                let rpy = self.finite3("base.rpy_deg", p.rpy_deg)?;
                let rot = DQuat::from_euler(
                    EulerRot::ZYX,
                    rpy.z.to_radians(),
                    rpy.y.to_radians(),
                    rpy.x.to_radians(),
                );
                DAffine3::from_mat3_translation(DMat3::from_quat(rot), t)
            }
        };

        if raw.chain_order.len() != n {
            return Err(self.invalid(
                "chain_order",
                &raw.chain_order,
                format!("a list of all {n} joints (names or indices), each once, base first"),
            ));
        }
        let mut chain_order = Vec::with_capacity(n);
        for (i, r) in raw.chain_order.iter().enumerate() {
            let key = format!("chain_order[{i}]");
            let j = self.joint_ref(&key, r, &names)?;
            if chain_order.contains(&j) {
                return Err(self.invalid(
                    &key,
                    r,
                    "each joint exactly once (a permutation of the joints)",
                ));
            }
            chain_order.push(j);
        }

        let mut joints = Vec::with_capacity(n);
        for (i, rj) in raw.joints.into_iter().enumerate() {
            joints.push(self.joint(i, rj)?);
        }

        let end_point = self.point("end_point", &raw.end_point, &names)?;
        let humerus_head = self.point("humerus_head", &raw.humerus_head, &names)?;

        let spring = match &raw.spring {
            None => None,
            Some(s) => {
                let joint = self.joint_ref("spring.joint", &s.joint, &names)?;
                if joints[joint].kind != JointKind::Revolute {
                    return Err(self.invalid("spring.joint", &s.joint, "a revolute joint"));
                }
                self.plausible("spring.stiffness_n_per_m", &s.stiffness_n_per_m)?;
                self.plausible("spring.dc_m", &s.dc_m)?;
                self.plausible("spring.cf_m", &s.cf_m)?;
                self.plausible("spring.cable_offset_m", &s.cable_offset_m)?;
                self.plausible("spring.zero_angle_deg", &s.zero_angle_deg)?;
                let dc_m = self.positive("spring.dc_m", s.dc_m)?;
                let cf_m = self.positive("spring.cf_m", s.cf_m)?;
                let cable_offset_m =
                    self.range("spring.cable_offset_m", s.cable_offset_m, 0.0, dc_m + cf_m)?;
                Some(SpringCompensation {
                    joint,
                    stiffness_n_per_m: self
                        .positive("spring.stiffness_n_per_m", s.stiffness_n_per_m)?,
                    dc_m,
                    cf_m,
                    cable_offset_m,
                    zero_angle: self
                        .range("spring.zero_angle_deg", s.zero_angle_deg, -360.0, 360.0)?
                        .to_radians(),
                })
            }
        };

        if raw.ft_sensors.len() > MAX_FT_SENSORS {
            return Err(self.invalid(
                "ft_sensors",
                format!("{} sensors", raw.ft_sensors.len()),
                format!("at most {MAX_FT_SENSORS} force/torque sensors"),
            ));
        }
        let mut ft_sensors: Vec<FtSensor> = Vec::with_capacity(raw.ft_sensors.len());
        for (i, f) in raw.ft_sensors.iter().enumerate() {
            let p = format!("ft_sensors[{i}]");
            if f.name.trim().is_empty() || ft_sensors.iter().any(|s| s.name == f.name) {
                return Err(self.invalid(
                    &format!("{p}.name"),
                    &f.name,
                    "a non-empty name no other sensor has",
                ));
            }
            self.plausible(&format!("{p}.position_m"), &f.position_m)?;
            self.plausible(&format!("{p}.n_per_count"), &f.n_per_count)?;
            self.plausible(&format!("{p}.nm_per_count"), &f.nm_per_count)?;
            self.plausible(&format!("{p}.max_force_n"), &f.max_force_n)?;
            self.plausible(&format!("{p}.max_torque_nm"), &f.max_torque_nm)?;
            ft_sensors.push(FtSensor {
                name: f.name.clone(),
                link: self.joint_ref(&format!("{p}.link"), &f.link, &names)?,
                position_m: self.finite3(&format!("{p}.position_m"), f.position_m)?,
                n_per_count: self.positive(&format!("{p}.n_per_count"), f.n_per_count)?,
                nm_per_count: self.positive(&format!("{p}.nm_per_count"), f.nm_per_count)?,
                max_force_n: self.positive(&format!("{p}.max_force_n"), f.max_force_n)?,
                max_torque_nm: self.positive(&format!("{p}.max_torque_nm"), f.max_torque_nm)?,
            });
        }

        let mut patient_attachment: Vec<SegmentAttachment> =
            Vec::with_capacity(raw.patient_attachment.len());
        for (i, a) in raw.patient_attachment.iter().enumerate() {
            let p = format!("patient_attachment[{i}]");
            let segment = match a.segment {
                RawSegment::UpperArm => Segment::UpperArm,
                RawSegment::Forearm => Segment::Forearm,
                RawSegment::Hand => Segment::Hand,
            };
            if patient_attachment.iter().any(|x| x.segment == segment) {
                return Err(self.invalid(
                    &format!("{p}.segment"),
                    a.segment,
                    "each segment at most once",
                ));
            }
            if a.after_forearm && segment != Segment::Hand {
                return Err(self.invalid(
                    &format!("{p}.after_forearm"),
                    true,
                    "true only for segment = \"hand\"",
                ));
            }
            self.plausible(&format!("{p}.proximal_m"), &a.proximal_m)?;
            self.plausible(&format!("{p}.direction"), &a.direction)?;
            let dir = self.finite3(&format!("{p}.direction"), a.direction)?;
            if (dir.length() - 1.0).abs() > 1e-3 {
                return Err(self.invalid(
                    &format!("{p}.direction"),
                    a.direction,
                    "a unit vector (length 1)",
                ));
            }
            patient_attachment.push(SegmentAttachment {
                segment,
                link: self.joint_ref(&format!("{p}.link"), &a.link, &names)?,
                proximal_m: self.finite3(&format!("{p}.proximal_m"), a.proximal_m)?,
                direction: dir.normalize(),
                after_forearm: a.after_forearm,
            });
        }

        let patient_fit = match &raw.patient_fit {
            None => None,
            Some(f) => {
                self.plausible("patient_fit.d_ref_mm", &f.d_ref_mm)?;
                self.plausible("patient_fit.h_ref_cm", &f.h_ref_cm)?;
                self.plausible("patient_fit.q3_mm", &f.q3_mm)?;
                self.plausible("patient_fit.height_range_cm", &f.height_range_cm)?;
                self.plausible("patient_fit.phi_range_deg", &f.phi_range_deg)?;
                let h = self.ordered("patient_fit.height_range_cm", f.height_range_cm)?;
                if h[0] <= 0.0 {
                    return Err(self.invalid("patient_fit.height_range_cm", h, "heights > 0"));
                }
                let phi = self.ordered("patient_fit.phi_range_deg", f.phi_range_deg)?;
                if phi[0] < -90.0 || phi[1] > 90.0 {
                    return Err(self.invalid(
                        "patient_fit.phi_range_deg",
                        phi,
                        "angles within -90..90",
                    ));
                }
                Some(PatientFitModel {
                    d_ref_m: self.positive("patient_fit.d_ref_mm", f.d_ref_mm)? / 1000.0,
                    h_ref_m: self.positive("patient_fit.h_ref_cm", f.h_ref_cm)? / 100.0,
                    q3_m: self.positive("patient_fit.q3_mm", f.q3_mm)? / 1000.0,
                    height_min_m: h[0] / 100.0,
                    height_max_m: h[1] / 100.0,
                    phi_min: phi[0].to_radians(),
                    phi_max: phi[1].to_radians(),
                })
            }
        };

        Ok(Robot {
            name: raw.name,
            joints,
            chain_order,
            convention,
            base,
            gravity,
            spring,
            ft_sensors,
            end_point,
            humerus_head,
            patient_attachment,
            patient_fit,
            source: self.file.to_path_buf(),
        })
    }

    fn point(&self, key: &str, p: &RawPoint, names: &[String]) -> Res<BodyPoint> {
        self.plausible(&format!("{key}.offset_m"), &p.offset_m)?;
        Ok(BodyPoint {
            link: self.joint_ref(&format!("{key}.link"), &p.link, names)?,
            offset_m: self.finite3(&format!("{key}.offset_m"), p.offset_m)?,
        })
    }

    fn joint(&self, i: usize, rj: RawJoint) -> Res<Joint> {
        let p = format!("joints[{i}]");
        let kind = match rj.kind {
            RawKind::Revolute => JointKind::Revolute,
            RawKind::Prismatic => JointKind::Prismatic,
        };
        self.plausible(&format!("{p}.dh.a_m"), &rj.dh.a_m)?;
        self.plausible(&format!("{p}.dh.alpha_deg"), &rj.dh.alpha_deg)?;
        self.plausible(&format!("{p}.dh.d_m"), &rj.dh.d_m)?;
        self.plausible(&format!("{p}.dh.theta_offset_deg"), &rj.dh.theta_offset_deg)?;
        let dh = Dh {
            a: self.finite(&format!("{p}.dh.a_m"), rj.dh.a_m)?,
            alpha: self
                .range(&format!("{p}.dh.alpha_deg"), rj.dh.alpha_deg, -360.0, 360.0)?
                .to_radians(),
            d: self.finite(&format!("{p}.dh.d_m"), rj.dh.d_m)?,
            theta_offset: self
                .range(
                    &format!("{p}.dh.theta_offset_deg"),
                    rj.dh.theta_offset_deg,
                    -360.0,
                    360.0,
                )?
                .to_radians(),
        };

        let lp = format!("{p}.limits");
        let l = &rj.limits;
        let pair_si = |v: [f64; 2]| match kind {
            JointKind::Revolute => [v[0].to_radians(), v[1].to_radians()],
            JointKind::Prismatic => v,
        };
        let scalar_si = |v: f64| match kind {
            JointKind::Revolute => v.to_radians(),
            JointKind::Prismatic => v,
        };
        let (rom_key, rom) = self.by_kind(
            &lp,
            kind,
            ("rom_deg", l.rom_deg),
            ("rom_m", l.rom_m),
            pair_si,
        )?;
        let rom = self.ordered(&rom_key, rom).map_err(|_| {
            self.invalid(
                &rom_key,
                l.rom_deg.or(l.rom_m),
                "[min, max] with finite min < max",
            )
        })?;
        let (stop_key, stops) = self.by_kind(
            &lp,
            kind,
            ("end_stops_deg", l.end_stops_deg),
            ("end_stops_m", l.end_stops_m),
            pair_si,
        )?;
        let raw_stops = l.end_stops_deg.or(l.end_stops_m);
        if !(stops[0].is_finite() && stops[1].is_finite()) || stops[0] > rom[0] || stops[1] < rom[1]
        {
            return Err(self.invalid(
                &stop_key,
                raw_stops,
                format!(
                    "[min, max] at or outside the range of motion {:?}",
                    l.rom_deg.or(l.rom_m)
                ),
            ));
        }
        let (max_key, max_speed) = self.by_kind(
            &lp,
            kind,
            ("max_speed_deg_s", l.max_speed_deg_s),
            ("max_speed_m_s", l.max_speed_m_s),
            scalar_si,
        )?;
        let max_speed = self.positive(&max_key, max_speed).map_err(|_| {
            self.invalid(
                &max_key,
                l.max_speed_deg_s.or(l.max_speed_m_s),
                "a finite number > 0",
            )
        })?;
        let (th_key, therapy_speed) = self.by_kind(
            &lp,
            kind,
            ("therapy_speed_deg_s", l.therapy_speed_deg_s),
            ("therapy_speed_m_s", l.therapy_speed_m_s),
            scalar_si,
        )?;
        if !(therapy_speed.is_finite() && therapy_speed > 0.0 && therapy_speed <= max_speed) {
            return Err(self.invalid(
                &th_key,
                l.therapy_speed_deg_s.or(l.therapy_speed_m_s),
                format!(
                    "a number > 0 and at most the max speed {:?}",
                    l.max_speed_deg_s.or(l.max_speed_m_s)
                ),
            ));
        }
        // The rest posture is where a session ends with the relay open: it must be a posture
        // the robot can reach under control (inside the range of motion).
        let (rest_key, rest) = self.by_kind(
            &lp,
            kind,
            ("rest_deg", l.rest_deg),
            ("rest_m", l.rest_m),
            scalar_si,
        )?;
        if !(rest.is_finite() && rest >= rom[0] && rest <= rom[1]) {
            return Err(self.invalid(
                &rest_key,
                l.rest_deg.or(l.rest_m),
                format!(
                    "a number inside the range of motion {:?}",
                    l.rom_deg.or(l.rom_m)
                ),
            ));
        }
        let (tol_key, rest_tolerance) = self.by_kind(
            &lp,
            kind,
            ("rest_tolerance_deg", l.rest_tolerance_deg),
            ("rest_tolerance_m", l.rest_tolerance_m),
            scalar_si,
        )?;
        let rest_tolerance = self.positive(&tol_key, rest_tolerance).map_err(|_| {
            self.invalid(
                &tol_key,
                l.rest_tolerance_deg.or(l.rest_tolerance_m),
                "a finite number > 0",
            )
        })?;
        let limits = JointLimits {
            rom_min: rom[0],
            rom_max: rom[1],
            stop_min: stops[0],
            stop_max: stops[1],
            max_speed,
            therapy_speed,
            rest,
            rest_tolerance,
        };

        let ap = format!("{p}.actuator");
        let a = &rj.actuator;
        if a.gear_stages.is_empty() {
            return Err(self.invalid(
                &format!("{ap}.gear_stages"),
                &a.gear_stages,
                "at least one stage (1.0 for direct drive)",
            ));
        }
        for (s, r) in a.gear_stages.iter().enumerate() {
            self.plausible(&format!("{ap}.gear_stages[{s}]"), r)?;
            self.positive(&format!("{ap}.gear_stages[{s}]"), *r)?;
        }
        let lead_m_per_rev = match (kind, a.lead_m_per_rev) {
            (JointKind::Revolute, None) => None,
            (JointKind::Revolute, Some(v)) => {
                return Err(self.invalid(
                    &format!("{ap}.lead_m_per_rev"),
                    v,
                    "no lead on a revolute joint",
                ));
            }
            (JointKind::Prismatic, Some(v)) => {
                self.plausible(&format!("{ap}.lead_m_per_rev"), &v)?;
                Some(self.positive(&format!("{ap}.lead_m_per_rev"), v)?)
            }
            (JointKind::Prismatic, None) => {
                return Err(self.invalid(
                    &format!("{ap}.lead_m_per_rev"),
                    "missing",
                    "required on a prismatic joint, > 0",
                ));
            }
        };
        self.plausible(
            &format!("{ap}.torque_constant_nm_per_a"),
            &a.torque_constant_nm_per_a,
        )?;
        self.plausible(&format!("{ap}.current_limit_a"), &a.current_limit_a)?;
        self.plausible(&format!("{ap}.rotor_inertia_kgm2"), &a.rotor_inertia_kgm2)?;
        self.plausible(&format!("{ap}.efficiency"), &a.efficiency)?;
        self.plausible(
            &format!("{ap}.winding_resistance_ohm"),
            &a.winding_resistance_ohm,
        )?;
        let winding_resistance_ohm = self.positive(
            &format!("{ap}.winding_resistance_ohm"),
            a.winding_resistance_ohm,
        )?;
        let unpowered_hold = self.unpowered_hold(&ap, kind, a)?;
        let actuator = Actuator {
            gear_stages: a.gear_stages.clone(),
            lead_m_per_rev,
            torque_constant_nm_per_a: self.positive(
                &format!("{ap}.torque_constant_nm_per_a"),
                a.torque_constant_nm_per_a,
            )?,
            current_limit_a: self.positive(&format!("{ap}.current_limit_a"), a.current_limit_a)?,
            rotor_inertia_kgm2: self
                .non_negative(&format!("{ap}.rotor_inertia_kgm2"), a.rotor_inertia_kgm2)?,
            efficiency: {
                let key = format!("{ap}.efficiency");
                if a.efficiency.is_finite() && a.efficiency > 0.0 && a.efficiency <= 1.0 {
                    a.efficiency
                } else {
                    return Err(self.invalid(&key, a.efficiency, "a number > 0 and <= 1"));
                }
            },
            winding_resistance_ohm,
            unpowered_hold,
        };

        self.plausible(
            &format!("{p}.encoder.counts_per_motor_rev"),
            &rj.encoder.counts_per_motor_rev,
        )?;
        self.derived(
            &format!("{ap}.gear_stages"),
            &a.gear_stages,
            "gear_ratio",
            actuator.gear_ratio(),
        )?;
        let peak = match kind {
            JointKind::Revolute => "peak_joint_torque_nm",
            JointKind::Prismatic => "peak_joint_force_n",
        };
        self.derived(
            &format!("{ap}.current_limit_a"),
            a.current_limit_a,
            peak,
            actuator.max_joint_torque(),
        )?;
        let encoder = Encoder {
            counts_per_motor_rev: self.positive(
                &format!("{p}.encoder.counts_per_motor_rev"),
                rj.encoder.counts_per_motor_rev,
            )?,
        };

        let pp = format!("{p}.pot");
        let rp = &rj.pot;
        self.plausible(&format!("{pp}.adc_bits"), &f64::from(rp.adc_bits))?;
        let adc_max_code = if rp.adc_bits == 32 {
            u32::MAX
        } else {
            (1u32 << rp.adc_bits) - 1
        };
        let code = |c: i64| u32::try_from(c).ok().filter(|c| *c <= adc_max_code);
        let (code_min, code_max) = match (code(rp.code_range[0]), code(rp.code_range[1])) {
            (Some(a), Some(b)) if a != b => (a, b),
            _ => {
                return Err(self.invalid(
                    &format!("{pp}.code_range"),
                    rp.code_range,
                    format!("two different codes from 0 to {adc_max_code}"),
                ));
            }
        };
        let (range_key, range) = self.by_kind(
            &pp,
            kind,
            ("range_deg", rp.range_deg),
            ("range_m", rp.range_m),
            pair_si,
        )?;
        let raw_range = rp.range_deg.or(rp.range_m);
        self.ordered(&range_key, range)
            .map_err(|_| self.invalid(&range_key, raw_range, "[min, max] with finite min < max"))?;
        if range[0] > limits.stop_min || range[1] < limits.stop_max {
            return Err(self.invalid(
                &range_key,
                raw_range,
                format!("a range that covers the end stops {raw_stops:?}"),
            ));
        }
        let (noise_key, noise) = self.by_kind(
            &pp,
            kind,
            ("noise_std_deg", rp.noise_std_deg),
            ("noise_std_m", rp.noise_std_m),
            scalar_si,
        )?;
        self.non_negative(&noise_key, noise)?;
        self.plausible(
            &format!("{pp}.lag_time_constant_s"),
            &rp.lag_time_constant_s,
        )?;
        let pot = Potentiometer {
            adc_max_code,
            angle_min: range[0],
            angle_max: range[1],
            code_min,
            code_max,
            noise_std_rad: noise,
            lag_time_constant_s: self.range(
                &format!("{pp}.lag_time_constant_s"),
                rp.lag_time_constant_s,
                0.0,
                1.0,
            )?,
        };

        self.plausible(
            &format!("{p}.current_monitor.amps_per_code"),
            &rj.current_monitor.amps_per_code,
        )?;
        let current_monitor = CurrentMonitor {
            amps_per_code: self.positive(
                &format!("{p}.current_monitor.amps_per_code"),
                rj.current_monitor.amps_per_code,
            )?,
        };

        let fp = format!("{p}.friction");
        let f = &rj.friction;
        let (k, s) = self.by_kind(
            &fp,
            kind,
            ("static_nm", f.static_nm),
            ("static_n", f.static_n),
            |v| v,
        )?;
        let static_nm = self.non_negative(&k, s)?;
        let (k, c) = self.by_kind(
            &fp,
            kind,
            ("viscous_nm_s_per_rad", f.viscous_nm_s_per_rad),
            ("viscous_n_s_per_m", f.viscous_n_s_per_m),
            |v| v,
        )?;
        let friction = Friction {
            static_nm,
            viscous_nm_s_per_rad: self.non_negative(&k, c)?,
        };

        let link = self.link(&format!("{p}.link"), &rj.link)?;

        Ok(Joint {
            name: rj.name,
            kind,
            dh,
            limits,
            actuator,
            encoder,
            pot,
            current_monitor,
            friction,
            link,
        })
    }

    /// `unpowered_hold` with its brake torque (`brake_torque_nm`, `brake_force_n` on a prismatic
    /// joint): required with a brake, refused without one (a torque that holds nothing would
    /// mislead the reader of the file).
    fn unpowered_hold(&self, ap: &str, kind: JointKind, a: &RawActuator) -> Res<UnpoweredHold> {
        let (key, other, value, other_value) = match kind {
            JointKind::Revolute => (
                "brake_torque_nm",
                "brake_force_n",
                a.brake_torque_nm,
                a.brake_force_n,
            ),
            JointKind::Prismatic => (
                "brake_force_n",
                "brake_torque_nm",
                a.brake_force_n,
                a.brake_torque_nm,
            ),
        };
        let key = format!("{ap}.{key}");
        if let Some(v) = other_value {
            return Err(self.invalid(
                &format!("{ap}.{other}"),
                v,
                format!("no {other} on a {kind:?} joint (use {key})").to_lowercase(),
            ));
        }
        let engagement_key = format!("{ap}.brake_engagement_time_s");
        let engagement_time_s = match (a.unpowered_hold, a.brake_engagement_time_s) {
            (RawHold::Brake, Some(t)) => {
                self.plausible(&engagement_key, &t)?;
                self.non_negative(&engagement_key, t)?
            }
            (RawHold::Brake, None) => 0.0,
            (_, Some(t)) => {
                return Err(self.invalid(
                    &engagement_key,
                    t,
                    "no brake engagement time unless unpowered_hold = \"brake\"",
                ));
            }
            (_, None) => 0.0,
        };
        match (a.unpowered_hold, value) {
            (RawHold::Brake, Some(v)) => {
                self.plausible(&key, &v)?;
                Ok(UnpoweredHold::Brake {
                    holding_torque: self.positive(&key, v)?,
                    engagement_time_s,
                })
            }
            (RawHold::Brake, None) => Err(self.invalid(
                &key,
                "missing",
                "the brake's joint-side holding torque, required with unpowered_hold = \"brake\"",
            )),
            (_, Some(v)) => {
                Err(self.invalid(&key, v, "no brake torque unless unpowered_hold = \"brake\""))
            }
            (RawHold::None, None) => Ok(UnpoweredHold::Nothing),
            (RawHold::DynamicBraking, None) => Ok(UnpoweredHold::DynamicBraking),
        }
    }

    fn link(&self, p: &str, l: &RawLink) -> Res<Link> {
        match (&l.parts, l.mass_kg, l.com_m, l.inertia_kgm2) {
            (Some(parts), None, None, None) => {
                if l.inertia_products_kgm2.is_some() {
                    return Err(self.invalid(
                        &format!("{p}.inertia_products_kgm2"),
                        l.inertia_products_kgm2,
                        "not together with `parts` (the parts' inertias are combined)",
                    ));
                }
                if parts.is_empty() {
                    return Err(self.invalid(&format!("{p}.parts"), "[]", "at least one part"));
                }
                let mut bodies = Vec::with_capacity(parts.len());
                for (i, part) in parts.iter().enumerate() {
                    let pp = format!("{p}.parts[{i}]");
                    if part.name.trim().is_empty() {
                        return Err(self.invalid(&format!("{pp}.name"), &part.name, "a non-empty name"));
                    }
                    self.plausible(&format!("{pp}.mass_kg"), &part.mass_kg)?;
                    self.plausible(&format!("{pp}.com_m"), &part.com_m)?;
                    self.plausible(&format!("{pp}.inertia_kgm2"), &part.inertia_kgm2)?;
                    let m = self.positive(&format!("{pp}.mass_kg"), part.mass_kg)?;
                    let c = self.finite3(&format!("{pp}.com_m"), part.com_m)?;
                    let inertia = self.inertia(&format!("{pp}.inertia_kgm2"), part.inertia_kgm2, [0.0; 3])?;
                    bodies.push((m, c, inertia));
                }
                Ok(combine_bodies(&bodies))
            }
            (None, Some(m), Some(c), Some(i)) => {
                self.plausible(&format!("{p}.mass_kg"), &m)?;
                self.plausible(&format!("{p}.com_m"), &c)?;
                self.plausible(&format!("{p}.inertia_kgm2"), &i)?;
                if let Some(products) = &l.inertia_products_kgm2 {
                    self.plausible(&format!("{p}.inertia_products_kgm2"), products)?;
                }
                let mass_kg = self.positive(&format!("{p}.mass_kg"), m)?;
                let com = self.finite3(&format!("{p}.com_m"), c)?;
                let products = l.inertia_products_kgm2.unwrap_or([0.0; 3]);
                let key = if l.inertia_products_kgm2.is_some() {
                    format!("{p}.inertia_products_kgm2")
                } else {
                    format!("{p}.inertia_kgm2")
                };
                self.finite3(&format!("{p}.inertia_products_kgm2"), products)?;
                let tensor = self.inertia(&key, i, products)?;
                Ok(link_from_tensor(mass_kg, com, &tensor))
            }
            _ => Err(self.invalid(
                p,
                "an incomplete link",
                "either `mass_kg`, `com_m` and `inertia_kgm2` (optionally `inertia_products_kgm2`), or `parts`",
            )),
        }
    }

    /// A physically possible inertia tensor: symmetric positive semi-definite, principal moments
    /// obeying the triangle inequality.
    fn inertia(&self, key: &str, diag: [f64; 3], products: [f64; 3]) -> Res<Matrix3<f64>> {
        let t = tensor(diag, products);
        let bad = || {
            self.invalid(
                key,
                (diag, products),
                "finite moments >= 0 forming a physical inertia tensor (positive semi-definite, each principal moment <= sum of the other two)",
            )
        };
        if !t.iter().all(|x| x.is_finite()) {
            return Err(bad());
        }
        let eig = t.symmetric_eigenvalues();
        let scale = eig.amax().max(1e-12);
        let tol = 1e-9 * scale;
        let (a, b, c) = (eig[0], eig[1], eig[2]);
        if a < -tol || b < -tol || c < -tol || a > b + c + tol || b > a + c + tol || c > a + b + tol
        {
            return Err(bad());
        }
        Ok(t)
    }
}

/// Inertia tensor from [ixx, iyy, izz] and [ixy, ixz, iyz].
pub(crate) fn tensor(diag: [f64; 3], products: [f64; 3]) -> Matrix3<f64> {
    let [xx, yy, zz] = diag;
    let [xy, xz, yz] = products;
    Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
}

/// The link data for a mass, a centre of mass and a tensor about it.
pub(crate) fn link_from_tensor(mass_kg: f64, com: DVec3, t: &Matrix3<f64>) -> Link {
    Link {
        mass_kg,
        com_m: com.to_array(),
        inertia_kgm2: [t[(0, 0)], t[(1, 1)], t[(2, 2)]],
        inertia_products_kgm2: [t[(0, 1)], t[(0, 2)], t[(1, 2)]],
    }
}

/// One rigid body from several: total mass, common centre of mass, tensor about it (parallel
/// axis theorem). Each body is (mass, centre of mass, tensor about its own centre of mass), all
/// in the same frame.
pub(crate) fn combine_bodies(bodies: &[(f64, DVec3, Matrix3<f64>)]) -> Link {
    let mass: f64 = bodies.iter().map(|b| b.0).sum();
    let com = bodies.iter().fold(DVec3::ZERO, |acc, b| acc + b.1 * b.0) / mass;
    let mut t = Matrix3::zeros();
    for (m, c, ti) in bodies {
        let r = nalgebra::Vector3::new(c.x - com.x, c.y - com.y, c.z - com.z);
        t += ti + (Matrix3::identity() * r.dot(&r) - r * r.transpose()) * *m;
    }
    link_from_tensor(mass, com, &t)
}

/// Tensor of a link about its centre of mass.
pub(crate) fn link_tensor(link: &Link) -> Matrix3<f64> {
    tensor(link.inertia_kgm2, link.inertia_products_kgm2)
}
