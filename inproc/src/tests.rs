//! Cores against the real loops' order: requests between cycles are judged against the
//! supervisor's newest status, the verdict on the cycle just run, as the controller's loop
//! judges them (`controller::cycle::ControllerCycle`).

use std::path::Path;

use exo_config::StackConfig;
use ipc_types::requests::{
    ControllerRequest, OperatorRequest, SimRequest, controller_kind, operator_kind, sim_kind,
};
use ipc_types::{ControlMode, RejectReason, SafetyState};

use crate::Cores;

fn cores() -> Cores {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/exo.toml");
    let loaded = StackConfig::load(&path).expect("deploy/exo.toml loads");
    Cores::new(&loaded, 1)
}

fn deadman(cores: &mut Cores, held: bool) {
    let r = cores.sim(&SimRequest {
        kind: sim_kind::DEADMAN,
        magnitude: if held { 1.0 } else { 0.0 },
        ..Default::default()
    });
    assert_eq!(r.accepted, 1);
}

/// A move inside the patient's range of motion (degrees, ARMin III's four joints), so that only
/// the state decides.
fn a_move() -> ControllerRequest {
    let mut req = ControllerRequest {
        kind: controller_kind::MOVE_TO,
        mode: ControlMode::Trajectory.as_u32(),
        n_joints: 4,
        ..Default::default()
    };
    for (j, deg) in [60.0f64, 20.0, 10.0, 60.0].iter().enumerate() {
        req.target[j] = deg.to_radians();
    }
    req
}

/// Runs until the status first reports `state`: the controller's step of that cycle still used
/// the status before it.
fn until_first(cores: &mut Cores, state: SafetyState) {
    assert_ne!(cores.state(), Some(state));
    assert!(
        cores.run_until(state, 2000),
        "no {state:?}: {:?}",
        cores.status()
    );
}

#[test]
fn a_move_right_after_the_cycle_that_enabled_is_judged_against_enabled() {
    let mut cores = cores();
    until_first(&mut cores, SafetyState::Ready);
    // A press the supervisor sees: released until Ready, then held.
    deadman(&mut cores, true);
    cores.run(2);
    let r = cores.operator(&OperatorRequest {
        kind: operator_kind::ENABLE,
        _reserved: 0,
    });
    assert_eq!(r.accepted, 1, "enable refused: {}", r.reason);
    until_first(&mut cores, SafetyState::Enabled);
    let r = cores.controller_request(&a_move());
    assert_eq!(
        (r.accepted, r.reason),
        (1, RejectReason::None as u32),
        "the operator saw Enabled: the move is not refused as not enabled"
    );
}

#[test]
fn a_move_right_after_the_cycle_that_began_a_stop_is_refused() {
    let mut cores = cores();
    until_first(&mut cores, SafetyState::Ready);
    // A press the supervisor sees: released until Ready, then held.
    deadman(&mut cores, true);
    cores.run(2);
    cores.operator(&OperatorRequest {
        kind: operator_kind::ENABLE,
        _reserved: 0,
    });
    until_first(&mut cores, SafetyState::Enabled);
    cores.run(100);
    // The dead-man released: the supervisor's status of the next cycle says Stopping, while
    // the controller stepped that cycle with Enabled.
    deadman(&mut cores, false);
    until_first(&mut cores, SafetyState::Stopping);
    let r = cores.controller_request(&a_move());
    assert_eq!(
        (r.accepted, r.reason),
        (0, RejectReason::NotEnabled as u32),
        "a stop the supervisor has begun refuses motion at once"
    );
}
