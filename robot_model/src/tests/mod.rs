//! Unit tests: robot file loading and validation, kinematics, dynamics, the patient, and the
//! ARMin III paper's numbers (the ARMin III paper (Nef, Guidali, Riener 2009)) as acceptance criteria.

// Unwrapping is how a test says "this must succeed".
#![allow(clippy::unwrap_used)]

mod dynamics;
mod kinematics;
mod load;
mod paper;
mod patient;
mod unpowered;
pub(crate) mod util;
