//! The plausible range of every physical quantity a robot file may hold, one table checked on load.
//!
//! A robot file that parses and is self-consistent can still describe hardware that cannot exist:
//! a current limit of a megaampere, a maximum speed of 10^9 deg/s (which would switch the
//! overspeed check off), a torque constant of 10^-9 Nm/A (which makes every current command
//! saturate), an encoder with 10^-12 counts per revolution, a centre of mass 10^30 m away. Each
//! such number reaches a safety check or a control law and changes what the robot does with a
//! patient's arm, so every number in a robot file must lie in the range that real hardware of
//! this class can have: upper-limb rehabilitation exoskeletons with 1..8 joints, harmonic drives,
//! belts, cables and spindles, DC motors of 10-500 W, incremental encoders, potentiometers and
//! force/torque sensors (ARMin II and III, CINVESRobot-1, MEDARM, ULERD and their kind).
//!
//! [`PLAUSIBLE_RANGES`] is that table, keyed by the file's key name (the last part of the dotted
//! key, without an index: `current_limit_a` for `joints[2].actuator.current_limit_a`). A key name
//! carries its unit, and the range is in that unit, as written in the file (degrees where the key
//! says `_deg`). Every number of a robot file is looked up here on load; a key without an entry is
//! refused, so a new key needs its range here before any file can use it (and the unit test that
//! walks the shipped robot files says which one is missing). Non-finite values are always refused.
//! The ranges are wide enough for every robot of the class and tight enough that a slipped unit
//! (mNm for Nm, mm for m) or an absurd value is refused; they are no substitute for the
//! relational checks of the loader (end stops at or outside the range of motion, therapy speed at
//! most the maximum speed, physical inertia tensors, ...), which follow.

/// Which number of a key a [`PlausibleRange`] bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeApplies {
    /// The value, or each element of a list or vector.
    Each,
    /// The Euclidean length of a vector (its direction is free).
    Length,
}

/// The plausible range of one key of a robot file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlausibleRange {
    /// The key name as written in the file (without table path or index).
    pub key: &'static str,
    /// Smallest plausible value, in the unit of the key.
    pub min: f64,
    /// Largest plausible value, in the unit of the key.
    pub max: f64,
    /// Whether each number or the length of the vector is bounded.
    pub applies: RangeApplies,
    /// Why real hardware of this class lies in this range.
    pub why: &'static str,
}

impl PlausibleRange {
    const fn each(key: &'static str, min: f64, max: f64, why: &'static str) -> Self {
        Self {
            key,
            min,
            max,
            applies: RangeApplies::Each,
            why,
        }
    }

    const fn length(key: &'static str, min: f64, max: f64, why: &'static str) -> Self {
        Self {
            key,
            min,
            max,
            applies: RangeApplies::Length,
            why,
        }
    }

    /// Whether `v` (one number, finite) lies in the range.
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite() && v >= self.min && v <= self.max
    }

    /// What is allowed, for an error message.
    pub fn describe(&self) -> String {
        let what = match self.applies {
            RangeApplies::Each => "finite numbers",
            RangeApplies::Length => "a vector of length",
        };
        format!(
            "{what} from {} to {} (plausible range: {})",
            self.min, self.max, self.why
        )
    }
}

/// Lengths and positions of frames, links and points: an upper-limb exoskeleton spans a human arm
/// (shoulder to hand grip under 0.9 m) and its structure around the shoulder.
const LENGTH_M: f64 = 1.5;
/// One turn either way: no joint of an arm exoskeleton turns further, and a DH angle is defined
/// modulo a turn.
const TURN_DEG: f64 = 360.0;
/// Travel of a linear axis (height adjustment, linear elevation drive, forearm slider).
const TRAVEL_M: f64 = 1.0;

/// Every key of a robot file that holds a number, with its plausible range (see the module
/// documentation). Keep one entry per key name; a key shared by several tables (`mass_kg` of a
/// link and of a part) means the same quantity there.
pub const PLAUSIBLE_RANGES: &[PlausibleRange] = &[
    // --- the robot ----------------------------------------------------------------------------
    PlausibleRange::length(
        "gravity_m_s2",
        9.7,
        9.9,
        "Earth's gravity is 9.78-9.83 m/s^2 anywhere on its surface; the direction is free (a tilted base)",
    ),
    PlausibleRange::each(
        "translation_m",
        -LENGTH_M,
        LENGTH_M,
        "the base frame lies on the robot's own structure",
    ),
    PlausibleRange::each("rpy_deg", -TURN_DEG, TURN_DEG, "one turn either way"),
    // --- DH parameters ------------------------------------------------------------------------
    PlausibleRange::each(
        "a_m",
        -LENGTH_M,
        LENGTH_M,
        "link lengths of an arm exoskeleton are below an arm's length plus its shoulder structure",
    ),
    PlausibleRange::each(
        "d_m",
        -LENGTH_M,
        LENGTH_M,
        "link offsets of an arm exoskeleton are below an arm's length plus its shoulder structure",
    ),
    PlausibleRange::each(
        "alpha_deg",
        -TURN_DEG,
        TURN_DEG,
        "a DH angle is defined modulo a turn",
    ),
    PlausibleRange::each(
        "theta_offset_deg",
        -TURN_DEG,
        TURN_DEG,
        "a DH angle is defined modulo a turn",
    ),
    // --- limits -------------------------------------------------------------------------------
    PlausibleRange::each(
        "rom_deg",
        -TURN_DEG,
        TURN_DEG,
        "human joints move less than a turn; zero may be anywhere within one turn",
    ),
    PlausibleRange::each(
        "rom_m",
        -TRAVEL_M,
        TRAVEL_M,
        "linear axes of arm exoskeletons travel well under a metre",
    ),
    PlausibleRange::each(
        "end_stops_deg",
        -TURN_DEG,
        TURN_DEG,
        "mechanical stops lie within a turn of the joint's zero",
    ),
    PlausibleRange::each(
        "end_stops_m",
        -TRAVEL_M,
        TRAVEL_M,
        "linear axes of arm exoskeletons travel well under a metre",
    ),
    PlausibleRange::each(
        "max_speed_deg_s",
        1.0,
        720.0,
        "arm robots reach 100-200 deg/s (ARMin III 102-178); human reaching peaks below 720",
    ),
    PlausibleRange::each(
        "max_speed_m_s",
        0.01,
        2.0,
        "the hand moves below 2 m/s even in fast reaching; linear axes are slower",
    ),
    PlausibleRange::each(
        "therapy_speed_deg_s",
        1.0,
        720.0,
        "therapy moves slower than the robot's maximum (ARMin III 60-150 deg/s)",
    ),
    PlausibleRange::each(
        "therapy_speed_m_s",
        0.01,
        2.0,
        "therapy moves slower than the robot's maximum",
    ),
    PlausibleRange::each(
        "rest_deg",
        -360.0,
        360.0,
        "a rest posture inside the range of motion (checked against it on load)",
    ),
    PlausibleRange::each(
        "rest_m",
        -2.0,
        2.0,
        "a rest position inside the travel of a linear axis (checked against it on load)",
    ),
    PlausibleRange::each(
        "rest_tolerance_deg",
        0.5,
        15.0,
        "close enough to the rest posture that the arm is still supported there, wider than \
         the sensors' noise and the hold's settling",
    ),
    PlausibleRange::each(
        "rest_tolerance_m",
        0.001,
        0.05,
        "close enough to the rest position that the arm is still supported there",
    ),
    // --- actuator -----------------------------------------------------------------------------
    PlausibleRange::each(
        "gear_stages",
        0.1,
        200.0,
        "one stage: a belt or pulley (1:0.1 to 1:20), a cable or lever (to 1:50), a harmonic drive or planetary head (to 1:160)",
    ),
    PlausibleRange::each(
        "lead_m_per_rev",
        0.0005,
        0.05,
        "ball and lead screws advance 0.5-50 mm per revolution",
    ),
    PlausibleRange::each(
        "torque_constant_nm_per_a",
        0.002,
        1.0,
        "DC motors of 10-500 W have 2-500 mNm/A (Maxon RE 25: 23.4, RE 35: 52 mNm/A)",
    ),
    PlausibleRange::each(
        "current_limit_a",
        0.01,
        50.0,
        "amplifiers of 10-500 W motors deliver at most a few tens of amperes (ARMin III 3-10 A)",
    ),
    PlausibleRange::each(
        "rotor_inertia_kgm2",
        0.0,
        1.0e-3,
        "rotors of 10-500 W motors with a gear input have 1e-7 to 1e-4 kg m^2",
    ),
    PlausibleRange::each(
        "efficiency",
        0.1,
        1.0,
        "harmonic drives, belts and cables 0.5-0.95, self-locking spindles down to 0.2",
    ),
    PlausibleRange::each(
        "winding_resistance_ohm",
        0.05,
        100.0,
        "terminal resistance of 10-500 W DC motors for 12-48 V: about 0.1 ohm (large, low-voltage windings) to some tens of ohms (small, high-voltage ones); Maxon RE 35 windings 0.3-2 ohm",
    ),
    PlausibleRange::each(
        "brake_torque_nm",
        0.1,
        500.0,
        "joint-side holding torque of a motor brake through the gear train, at most the joint's peak torque class",
    ),
    PlausibleRange::each(
        "brake_engagement_time_s",
        0.0,
        0.5,
        "time a spring-applied motor brake takes from de-energising to full torque: some milliseconds to about 100 ms (datasheets of brakes for 10-500 W servo motors list 5-60 ms)",
    ),
    PlausibleRange::each(
        "brake_force_n",
        1.0,
        5000.0,
        "holding force of a brake on a spindle-driven linear axis, at most its peak force class",
    ),
    // --- sensors ------------------------------------------------------------------------------
    PlausibleRange::each(
        "counts_per_motor_rev",
        4.0,
        16_777_216.0,
        "from hall sensors (a few counts) to 24-bit absolute encoders",
    ),
    PlausibleRange::each(
        "adc_bits",
        8.0,
        24.0,
        "potentiometer channels are read by 8- to 24-bit converters",
    ),
    PlausibleRange::each(
        "range_deg",
        -TURN_DEG,
        TURN_DEG,
        "the potentiometer's travel covers the end stops with a margin, within a turn",
    ),
    PlausibleRange::each(
        "range_m",
        -TRAVEL_M,
        TRAVEL_M,
        "the potentiometer's travel covers the end stops of a linear axis",
    ),
    PlausibleRange::each(
        "noise_std_deg",
        0.0,
        5.0,
        "a working potentiometer channel is better than a few degrees, or it could not reference the encoder",
    ),
    PlausibleRange::each(
        "noise_std_m",
        0.0,
        0.01,
        "a working linear potentiometer is better than a centimetre",
    ),
    PlausibleRange::each(
        "lag_time_constant_s",
        0.0,
        0.1,
        "wire and anti-alias filter lag by milliseconds; more could not check a 1 kHz loop",
    ),
    PlausibleRange::each(
        "amps_per_code",
        1.0e-6,
        0.1,
        "a 10- to 24-bit current monitor over 0.1-50 A",
    ),
    // --- friction -----------------------------------------------------------------------------
    PlausibleRange::each(
        "static_nm",
        0.0,
        50.0,
        "breakaway torques of geared arm joints are 0.5-10 Nm (ARMin III 0.95-5.9)",
    ),
    PlausibleRange::each(
        "viscous_nm_s_per_rad",
        0.0,
        50.0,
        "joint-side viscous friction of geared arm joints is 0.1-5 Nm s/rad",
    ),
    PlausibleRange::each(
        "static_n",
        0.0,
        500.0,
        "breakaway forces of spindle-driven linear axes are tens of newtons",
    ),
    PlausibleRange::each(
        "viscous_n_s_per_m",
        0.0,
        2000.0,
        "viscous friction of spindle-driven linear axes",
    ),
    // --- links --------------------------------------------------------------------------------
    PlausibleRange::each(
        "mass_kg",
        0.001,
        30.0,
        "moving segments of arm exoskeletons weigh 0.1-10 kg (ARMin III 2.3-7.1, CINVESRobot-1 modules to 5.6)",
    ),
    PlausibleRange::each(
        "com_m",
        -LENGTH_M,
        LENGTH_M,
        "a link's centre of mass lies on the link, within an arm's length of its frame",
    ),
    PlausibleRange::each(
        "inertia_kgm2",
        0.0,
        5.0,
        "30 kg at 0.4 m is 4.8 kg m^2; arm exoskeleton links have 1e-4 to 0.1",
    ),
    PlausibleRange::each(
        "inertia_products_kgm2",
        -5.0,
        5.0,
        "products of inertia are bounded by the moments",
    ),
    // --- points on the robot and the patient --------------------------------------------------
    PlausibleRange::each(
        "offset_m",
        -LENGTH_M,
        LENGTH_M,
        "points of interest lie on the link, within an arm's length of its frame",
    ),
    PlausibleRange::each(
        "position_m",
        -LENGTH_M,
        LENGTH_M,
        "a force sensor sits on the link, within an arm's length of its frame",
    ),
    PlausibleRange::each(
        "proximal_m",
        -LENGTH_M,
        LENGTH_M,
        "the proximal end of a body segment lies within an arm's length of the link's frame",
    ),
    PlausibleRange::length(
        "direction",
        0.999,
        1.001,
        "a unit vector: only the direction of the segment is given",
    ),
    // --- spring compensation ------------------------------------------------------------------
    PlausibleRange::each(
        "stiffness_n_per_m",
        10.0,
        200_000.0,
        "coil and gas springs of weight compensation (ARMin III 10185 N/m)",
    ),
    PlausibleRange::each(
        "dc_m",
        0.001,
        1.0,
        "lever arms of a spring mechanism fit within the shoulder structure (ARMin III 0.101 m)",
    ),
    PlausibleRange::each(
        "cf_m",
        0.001,
        1.0,
        "lever arms of a spring mechanism fit within the shoulder structure (ARMin III 0.056 m)",
    ),
    PlausibleRange::each(
        "cable_offset_m",
        0.0,
        1.0,
        "the spring's unloaded length is shorter than its mechanism",
    ),
    PlausibleRange::each("zero_angle_deg", -TURN_DEG, TURN_DEG, "one turn either way"),
    // --- force/torque sensors -----------------------------------------------------------------
    PlausibleRange::each(
        "n_per_count",
        1.0e-6,
        1.0,
        "16- to 24-bit readings over 10-5000 N",
    ),
    PlausibleRange::each(
        "nm_per_count",
        1.0e-7,
        0.1,
        "16- to 24-bit readings over 1-500 Nm",
    ),
    PlausibleRange::each(
        "max_force_n",
        1.0,
        5000.0,
        "cuff and handle sensors of arm robots measure 100-1000 N",
    ),
    PlausibleRange::each(
        "max_torque_nm",
        0.1,
        500.0,
        "cuff and handle sensors of arm robots measure 5-100 Nm",
    ),
    // --- patient fit ---------------------------------------------------------------------------
    PlausibleRange::each(
        "d_ref_mm",
        0.0,
        200.0,
        "the humerus head moves some centimetres when the arm is raised (ARMin III 36 mm)",
    ),
    PlausibleRange::each(
        "h_ref_cm",
        100.0,
        250.0,
        "the body height of an adult reference subject",
    ),
    PlausibleRange::each(
        "q3_mm",
        1.0,
        1000.0,
        "a segment of the shoulder mechanism (ARMin III 228 mm)",
    ),
    PlausibleRange::each(
        "height_range_cm",
        100.0,
        250.0,
        "body heights of patients fitted to an arm exoskeleton (MEDARM 140-200 cm, ARMin III 150-210 cm)",
    ),
    PlausibleRange::each(
        "phi_range_deg",
        -90.0,
        90.0,
        "the shoulder angle of the fit lies within a quarter turn either way",
    ),
];

/// Plausible ranges of quantities the file does not write but its numbers imply; each is checked
/// after the numbers it is computed from and reported at the key that sets it.
pub const DERIVED_RANGES: &[PlausibleRange] = &[
    PlausibleRange::each(
        "gear_ratio",
        1.0,
        1000.0,
        "the product of the gear stages: from direct drive to a harmonic drive with belt or cable stages (ARMin III 100-435, CINVESRobot-1 161, MEDARM 5-8)",
    ),
    PlausibleRange::each(
        "peak_joint_torque_nm",
        0.01,
        500.0,
        "torque constant x gear ratio x efficiency x current limit of a revolute joint; the strongest arm exoskeleton joints have 100-150 Nm (CINVESRobot-1 142 Nm nominal, MEDARM 91 Nm peak, ARMin III 32-48 Nm)",
    ),
    PlausibleRange::each(
        "peak_joint_force_n",
        1.0,
        5000.0,
        "the same through the lead screw of a prismatic joint: a linear elevation drive lifts an arm and the robot's links, some hundred newtons",
    ),
];

/// The derived range called `name` in [`DERIVED_RANGES`].
pub(crate) fn derived_range(name: &str) -> Option<&'static PlausibleRange> {
    DERIVED_RANGES.iter().find(|r| r.key == name)
}

/// The plausible range of the key at `dotted` (`joints[2].actuator.current_limit_a`,
/// `joints[2].actuator.gear_stages[1]`), found by its last key name.
pub fn plausible_range(dotted: &str) -> Option<&'static PlausibleRange> {
    let last = dotted.rsplit('.').next().unwrap_or(dotted);
    let name = last.split('[').next().unwrap_or(last);
    PLAUSIBLE_RANGES.iter().find(|r| r.key == name)
}
