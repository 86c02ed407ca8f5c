//! Unit tests: robot file loading and validation, kinematics, dynamics, the patient, and the
//! ARMin III paper's numbers (seed 004) as acceptance criteria.

// Unwrapping is how a test says "this must succeed".
#![allow(clippy::unwrap_used)]

mod dynamics;
mod kinematics;
mod load;
mod paper;
mod patient;
pub(crate) mod util;
