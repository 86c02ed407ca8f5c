//! The patient: anthropometric arm segments added to the robot's links, and ARMin III's patient fit.
//!
//! Segment data are Dempster's as tabulated by Winter (Biomechanics and Motor Control of Human
//! Movement, Table 4.1): human data, not robot data, so they live here and not in robot files.

use glam::DVec3;
use nalgebra::Matrix3;

use crate::description::{combine_bodies, link_tensor};
use crate::{PatientFitModel, Robot, Segment};

/// The patient strapped into the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Patient {
    /// Body height, m.
    pub height_m: f64,
    /// Body mass, kg.
    pub mass_kg: f64,
}

/// Setting of ARMin III's passive shoulder joint P1 for a patient (the ARMin III paper (Nef, Guidali, Riener 2009), eq. (14)-(15)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientFit {
    /// Distance d between the arm-elevation axis and the humerus head, m.
    pub d_m: f64,
    /// Angle phi of the passive joint P1, rad.
    pub phi_rad: f64,
}

/// Anthropometric data of one segment (Winter, Table 4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentData {
    /// Segment mass / body mass.
    pub mass_fraction: f64,
    /// Segment length / body height (joint centre to joint centre; hand: wrist to knuckle II).
    pub length_fraction: f64,
    /// Distance of the centre of mass from the proximal end / segment length.
    pub com_fraction: f64,
    /// Radius of gyration about the centre of mass (transverse axes) / segment length.
    pub gyration_fraction: f64,
}

impl Segment {
    /// Winter's (Dempster's) values for this segment.
    pub fn data(self) -> SegmentData {
        match self {
            Segment::UpperArm => SegmentData {
                mass_fraction: 0.028,
                length_fraction: 0.186,
                com_fraction: 0.436,
                gyration_fraction: 0.322,
            },
            Segment::Forearm => SegmentData {
                mass_fraction: 0.016,
                length_fraction: 0.146,
                com_fraction: 0.430,
                gyration_fraction: 0.303,
            },
            Segment::Hand => SegmentData {
                mass_fraction: 0.006,
                length_fraction: 0.108,
                com_fraction: 0.506,
                gyration_fraction: 0.297,
            },
        }
    }
}

/// Moment of inertia about a segment's long axis as a fraction of the transverse one.
/// Assumption: a limb segment is close to a cylinder whose radius is about a seventh of its length,
/// for which this ratio is about 0.15 (Winter tabulates only transverse radii of gyration).
const AXIAL_TO_TRANSVERSE: f64 = 0.15;

/// Mass (kg) the patient adds to the robot's links: the sum over the robot's patient attachments.
pub(crate) fn added_mass(robot: &Robot, patient: &Patient) -> f64 {
    if !valid(patient) {
        return 0.0;
    }
    robot
        .patient_attachment
        .iter()
        .map(|a| a.segment.data().mass_fraction * patient.mass_kg)
        .sum()
}

fn valid(patient: &Patient) -> bool {
    patient.height_m.is_finite()
        && patient.height_m > 0.0
        && patient.mass_kg.is_finite()
        && patient.mass_kg > 0.0
}

pub(crate) fn with_patient(robot: &Robot, patient: &Patient) -> Robot {
    let mut out = robot.clone();
    // exo_config validates the patient; anything else adds nothing rather than poisoning the model.
    if !valid(patient) {
        return out;
    }
    let forearm_length = Segment::Forearm.data().length_fraction * patient.height_m;
    for a in &robot.patient_attachment {
        let data = a.segment.data();
        let mass = data.mass_fraction * patient.mass_kg;
        let length = data.length_fraction * patient.height_m;
        let start = if a.after_forearm { forearm_length } else { 0.0 };
        let com = a.proximal_m + a.direction * (start + data.com_fraction * length);
        let transverse = mass * (data.gyration_fraction * length).powi(2);
        let axial = AXIAL_TO_TRANSVERSE * transverse;
        let u = nalgebra::Vector3::new(a.direction.x, a.direction.y, a.direction.z);
        let uu = u * u.transpose();
        let segment_tensor = (Matrix3::identity() - uu) * transverse + uu * axial;
        let link = &out.joints[a.link].link;
        let bodies = [
            (
                link.mass_kg,
                DVec3::from_array(link.com_m),
                link_tensor(link),
            ),
            (mass, com, segment_tensor),
        ];
        out.joints[a.link].link = combine_bodies(&bodies);
    }
    out
}

pub(crate) fn fit(model: &PatientFitModel, height_m: f64) -> Option<PatientFit> {
    if !(height_m >= model.height_min_m && height_m <= model.height_max_m) {
        return None;
    }
    // Eq. (14): d scales with body height. Eq. (15): P1 tilts the link q3 so that d = q3 sin(phi).
    let d_m = model.d_ref_m * height_m / model.h_ref_m;
    let ratio = d_m / model.q3_m;
    if ratio.abs() > 1.0 {
        return None;
    }
    let phi_rad = ratio.asin();
    if phi_rad < model.phi_min || phi_rad > model.phi_max {
        return None;
    }
    Some(PatientFit { d_m, phi_rad })
}
