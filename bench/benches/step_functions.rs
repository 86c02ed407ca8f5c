//! Criterion micro-benchmarks of every step function on the cycle path: IoCore::convert and
//! ::output, Estimator::step, Controller::step in each mode, Supervisor::step, Plant::step; and
//! the socket variant's serialisation of one sample. Each step is timed inside the running
//! closed loop (exobench::inproc), with the arm enabled and moving, so that every call sees the
//! inputs it sees in the stack.
//!
//! `cargo bench -p exobench` (add `-- --quick` for a short run).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use exobench::inproc::{Cycle, Step};
use exobench::wire::{MAX_ENCODED, Wire};
use ipc_types::{ControlMode, RawSensors};

fn config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/exo.toml")
}

/// A loop enabled and settled in `mode`.
fn running(mode: ControlMode) -> Cycle {
    let mut cycle = Cycle::new(&config()).expect("the deployment configuration loads");
    cycle.enable().expect("the loop enables");
    // The first move brings the arm from its rest on the end stop into the soft range, where
    // every mode may start.
    for _ in 0..3000 {
        cycle.cycle(None);
    }
    cycle.set_mode(mode).expect("the mode is accepted");
    // Trajectory and impedance take effect with the next move of the exercise.
    for _ in 0..10_000 {
        cycle.cycle(None);
        if cycle.mode() == mode {
            break;
        }
    }
    assert_eq!(cycle.mode(), mode, "the controller is not in {mode}");
    cycle
}

/// Times `step` over as many cycles as criterion asks for.
fn timed(c: &mut Criterion, name: &str, mode: ControlMode, step: Step) {
    let mut cycle = running(mode);
    c.bench_function(name, |b| {
        b.iter_custom(|iterations| {
            let mut total = Duration::ZERO;
            for _ in 0..iterations {
                total += cycle.cycle(Some(step));
            }
            total
        })
    });
}

fn steps(c: &mut Criterion) {
    timed(c, "io/convert", ControlMode::Trajectory, Step::IoConvert);
    timed(c, "io/output", ControlMode::Trajectory, Step::IoOutput);
    timed(
        c,
        "estimator/step",
        ControlMode::Trajectory,
        Step::Estimator,
    );
    for mode in [
        ControlMode::Passive,
        ControlMode::Hold,
        ControlMode::Transparent,
        ControlMode::Trajectory,
        ControlMode::Impedance,
    ] {
        timed(
            c,
            &format!("controller/step/{mode}"),
            mode,
            Step::Controller,
        );
    }
    timed(
        c,
        "supervisor/step",
        ControlMode::Trajectory,
        Step::Supervisor,
    );
    timed(c, "plant/step", ControlMode::Trajectory, Step::Plant);
}

/// What variant (c) pays per sample for serialising: postcard encode plus decode of the largest
/// payload (RawSensors, about 600 bytes), against iceoryx2's zero copy.
fn wire(c: &mut Criterion) {
    let mut raw = RawSensors::zeroed();
    raw.n_joints = 4;
    raw.header.t_ns = 1_234_567_890_123;
    raw.q_pot[..4].copy_from_slice(&[1.1, 0.2, -0.3, 0.9]);
    raw.encoder_counts[..4].copy_from_slice(&[123_456, -98_765, 4_321, 77_777]);
    let mut buf = [0u8; MAX_ENCODED];
    c.bench_function("wire/raw_sensors_encode_decode", |b| {
        b.iter(|| {
            let n = black_box(&raw).encode(&mut buf).expect("fits");
            RawSensors::decode(black_box(&buf[..n])).expect("decodes")
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(50);
    targets = steps, wire
}
criterion_main!(benches);
