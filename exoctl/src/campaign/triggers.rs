//! How the campaign causes each row's fault ([`Trigger`]) on the prepared bench: a fault placed
//! in the plant or in a service's messages on an exact cycle, a process killed, stopped or
//! restarted, the virtual patient pushing, the services' wall clock jumping (libfaketime), a
//! second instance of a service binary; and what is undone once the row has been observed.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use ipc_types::{ControlMode, PlantFault, ServiceId, tamper::tamper_kind, tamper::tamper_stream};

use super::catalogue::{RowSpec, Trigger};
use super::{Bench, DEG, raised_posture};
use crate::faults::{FaultSpec, Injection, inject};
use crate::link::Link;
use crate::stack::{ProcessSignal, RECORDER};

/// libfaketime, which fakes CLOCK_REALTIME for the processes it is preloaded into (Debian
/// package faketime).
pub(super) const FAKETIME_LIB: &str = "/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1";
/// Plant time from the first clock jump to the encoder fault that must still be caught.
pub(super) const CLOCK_JUMP_CHECK_S: f64 = 0.6;

/// What triggering a row's fault leaves for the observation and the judgment.
#[derive(Debug, Clone)]
pub(super) struct Triggered {
    /// Plant time of the fault: the one prepared for it, or when the plant applied it (which
    /// may be later than asked).
    pub(super) at_ns: u64,
    /// Plant time from which nothing may stop until the fault is visible (row 12: the clock
    /// jumps come first).
    pub(super) quiet_from: Option<u64>,
    /// Plant time at which a process was killed or stopped.
    pub(super) kill_instant: Option<u64>,
    /// Remarks on the trigger, the start of the row's note.
    pub(super) note: String,
    /// False if the trigger showed that the row fails whatever the reaction (a faked clock
    /// that did not jump, a second instance that was not refused).
    pub(super) extra_pass: bool,
}

/// Causes the row's fault on the prepared bench; `at_ns` is the plant time prepared for it.
pub(super) fn trigger(b: &mut Bench, spec: &RowSpec, at_ns: u64) -> Result<Triggered> {
    let period = b.deployment.loaded.config.cycle.period_ns();
    let mut t = Triggered {
        at_ns,
        quiet_from: None,
        kill_instant: None,
        note: String::new(),
        extra_pass: true,
    };
    match spec.trigger {
        Trigger::Inject {
            fault,
            joint,
            magnitude,
            duration_s,
            count,
        } => inject(
            &b.link,
            &Injection {
                fault,
                joint,
                magnitude,
                at_ns,
                duration_ns: (duration_s * 1e9) as u64,
                count,
            },
        )?,
        Trigger::Signal { service, signal } => {
            b.wait_plant_until(at_ns)?;
            b.stack.hold_down(service)?;
            t.kill_instant = Some(b.plant_time());
            b.stack.signal(service, signal)?;
        }
        Trigger::RestartedService(service) => {
            // Killed and restarted by the stack like systemd would (Restart=always).
            b.wait_plant_until(at_ns)?;
            t.kill_instant = Some(b.plant_time());
            b.stack.signal(service, ProcessSignal::Kill)?;
        }
        Trigger::PatientPush { joint, torque_nm } => {
            b.wait_plant_until(at_ns.saturating_sub(period))?;
            // The push acts from the cycle the plant applied it, which may be later than asked.
            t.at_ns = patient_push(&b.link, joint, torque_nm)?;
        }
        Trigger::PushAtSoftLimit { joint, torque_nm } => {
            t.at_ns = push_at_soft_limit(b, joint, torque_nm, period)?;
            t.note = limit_note(b, joint);
        }
        Trigger::PastPatientRange {
            joint, current_a, ..
        } => {
            t.at_ns = drive_past_patient_range(b, joint, current_a)?;
            t.note = limit_note(b, joint);
        }
        Trigger::ResetWhilePersisting => {
            inject_plant(&b.link, PlantFault::PotOpen, 0.0, at_ns)?;
        }
        Trigger::WeldedRelay => {
            inject_plant(&b.link, PlantFault::RelayWelded, 0.0, at_ns)?;
            inject_plant(
                &b.link,
                PlantFault::EncoderJump,
                1_000.0,
                at_ns + 5 * period,
            )?;
        }
        Trigger::ClockJump => jump_clock_then_fault(b, &mut t)?,
        Trigger::RecorderKilled => {
            b.wait_plant_until(at_ns)?;
            b.stack.hold_down(RECORDER)?;
            t.at_ns = b.plant_time();
            b.stack.signal(RECORDER, ProcessSignal::Kill)?;
        }
        Trigger::Rogue(service) => start_second_instance(b, service, &mut t)?,
    }
    Ok(t)
}

/// Once the row has been observed: a stopped process continues, and the stack may restart a
/// process it held down again.
pub(super) fn release(b: &mut Bench, spec: &RowSpec) -> Result<()> {
    if let Trigger::Signal { service, signal } = spec.trigger {
        if signal == ProcessSignal::Stop {
            b.stack.signal(service, ProcessSignal::Continue)?;
        }
        b.stack.release(service)?;
    }
    Ok(())
}

/// Why a row that brings a joint to its limit does not meet the fault at the raised posture.
fn limit_note(b: &Bench, joint: u32) -> String {
    let name = b
        .deployment
        .loaded
        .robot
        .joints
        .get(joint as usize)
        .map_or("the joint", |j| j.name.as_str());
    format!(
        "raised posture but {name} at its limit, not at the raised posture: the row's fault is at that limit"
    )
}

/// Row [`Trigger::PushAtSoftLimit`]: brings the arm a few degrees inside the joint's upper soft
/// limit, makes the controller transparent, and has the patient push; returns the plant time
/// at which the plant applied the push.
fn push_at_soft_limit(b: &mut Bench, joint: u32, torque_nm: f64, period: u64) -> Result<u64> {
    let j = joint as usize;
    let hi = b
        .deployment
        .loaded
        .config
        .controller
        .resolved_soft_rom_max(&b.deployment.loaded.robot);
    let dof = b.deployment.loaded.robot.dof();
    let q = b.latest.estimate.ok_or_else(|| anyhow!("no estimate"))?.q;
    // From the raised posture, the joint under test a few degrees inside its limit.
    let mut target = raised_posture(&b.deployment.loaded);
    target[j] = hi[j] - 8.0 * DEG;
    // Slow enough for the therapy speed of every joint from anywhere in the range.
    let r = b.link.move_to(&target, 3.0, ControlMode::Trajectory)?;
    if r.accepted != 1 {
        bail!(
            "move near the soft limit refused: reason {} joint {} (from {:?} deg)",
            r.reason,
            r.joint,
            q[..dof]
                .iter()
                .map(|x| (x / DEG).round())
                .collect::<Vec<_>>()
        );
    }
    let t = b.plant_time();
    b.wait_plant_until(t + ((r.duration_s + 0.3) * 1e9) as u64)?;
    let r = b.link.set_mode(ControlMode::Transparent)?;
    if r.accepted != 1 {
        bail!("transparent mode refused: reason {}", r.reason);
    }
    let at_ns = b.plant_time() + 50_000_000;
    b.wait_plant_until(at_ns.saturating_sub(period))?;
    // The push acts from the cycle the plant applied it, which may be later than asked.
    patient_push(&b.link, joint, torque_nm)
}

/// Row [`Trigger::PastPatientRange`]: brings the arm 1 deg inside the patient's soft limit of
/// the joint, then has the controller's command stream carry a constant `current_a` on it;
/// returns the plant time the command fault is placed at.
fn drive_past_patient_range(b: &mut Bench, joint: u32, current_a: f64) -> Result<u64> {
    let j = joint as usize;
    let hi = b
        .deployment
        .loaded
        .config
        .controller
        .patient_soft_rom(&b.deployment.loaded.robot)
        .max;
    // From the raised posture, the joint under test 1 deg inside the patient's limit.
    let mut target = raised_posture(&b.deployment.loaded);
    target[j] = hi[j] - DEG;
    let r = b.link.move_to(&target, 3.0, ControlMode::Trajectory)?;
    if r.accepted != 1 {
        bail!(
            "move near the patient's limit refused: reason {} joint {}",
            r.reason,
            r.joint
        );
    }
    let t = b.plant_time();
    b.wait_plant_until(t + ((r.duration_s + 0.3) * 1e9) as u64)?;
    let at_ns = b.plant_time() + 50_000_000;
    inject(
        &b.link,
        &Injection {
            fault: FaultSpec::Message {
                service: ServiceId::Controller,
                stream: tamper_stream::PRIMARY,
                kind: tamper_kind::HUGE,
            },
            joint,
            magnitude: current_a,
            at_ns,
            duration_ns: 0,
            count: 0,
        },
    )?;
    Ok(at_ns)
}

/// Row [`Trigger::ClockJump`]: back a day, then forward a day past the real time, then a fault
/// that must still be detected within its budget; the stack must not stop because of the
/// jumps (from `t.quiet_from` on). The jumps as `date` saw them go into the note.
fn jump_clock_then_fault(b: &mut Bench, t: &mut Triggered) -> Result<()> {
    b.wait_plant_until(t.at_ns)?;
    t.quiet_from = Some(b.plant_time());
    let faked = b.deployment.dir.join("faketime");
    std::fs::write(&faked, "-86400\n")?;
    let back = faked_wall_offset_s(&b.deployment.dir)?;
    let now = b.plant_time();
    b.wait_plant_until(now + 300_000_000)?;
    std::fs::write(&faked, "+86400\n")?;
    let forward = faked_wall_offset_s(&b.deployment.dir)?;
    let at_ns = b.plant_time() + (CLOCK_JUMP_CHECK_S * 0.5 * 1e9) as u64;
    t.note = format!(
        "CLOCK_REALTIME of the services jumped by {back:+.0} s and then {forward:+.0} s (as `date` saw it under the same preload)"
    );
    if back > -80_000.0 || forward < 80_000.0 {
        t.extra_pass = false;
        t.note.push_str("; the faked clock did not jump");
    }
    // On a loaded machine the fast plant may pass `at_ns` before the request arrives.
    t.at_ns = inject_plant(&b.link, PlantFault::EncoderJump, 1_000.0, at_ns)?;
    Ok(())
}

/// Row [`Trigger::Rogue`]: at the fault's time, a second instance of the service's binary,
/// which must exit refused (an IPC failure saying so).
fn start_second_instance(b: &mut Bench, service: ServiceId, t: &mut Triggered) -> Result<()> {
    b.wait_plant_until(t.at_ns)?;
    let (code, stderr) = run_rogue(&b.bin_dir.join(service.name()), &b.deployment.config_path)?;
    if code != Some(service_common::exit::IPC_FAILURE) || !stderr.contains("refused") {
        t.extra_pass = false;
    }
    t.note = format!(
        "second {service} exited with {code:?} ({})",
        stderr.lines().last().unwrap_or("").trim()
    );
    Ok(())
}

/// Injects a plant fault of the whole arm or joint 0, lasting until cleared, at `at_ns`.
fn inject_plant(link: &Link, fault: PlantFault, magnitude: f64, at_ns: u64) -> Result<u64> {
    let r = link.inject(fault, 0, magnitude, at_ns, 0)?;
    if r.accepted != 1 {
        let text = ipc_types::RejectReason::try_from(r.reason)
            .map_or_else(|e| e.to_string(), |r| r.name().into());
        bail!("{} refused: {text}", fault.name());
    }
    // The plant starts a fault asked for a time already past at once: the fault acts from the
    // later of the two, and that is when it became visible.
    Ok(at_ns.max(r.t_ns))
}

/// The virtual patient pushes on `joint` with `torque_nm` from now on; returns the plant time
/// at which the plant applied it.
fn patient_push(link: &Link, joint: u32, torque_nm: f64) -> Result<u64> {
    let r = link.sim(ipc_types::requests::SimRequest {
        kind: ipc_types::requests::sim_kind::PATIENT_TORQUE,
        joint,
        magnitude: torque_nm,
        ..Default::default()
    })?;
    if r.accepted != 1 {
        bail!("patient torque refused: reason {}", r.reason);
    }
    Ok(r.t_ns)
}

/// The environment that preloads libfaketime with the offset in `dir/faketime`; the monotonic
/// clock stays real (the stack's time base must not be touched, only the wall clock).
pub(super) fn faketime_env(dir: &Path) -> Vec<(String, String)> {
    vec![
        ("LD_PRELOAD".into(), FAKETIME_LIB.into()),
        (
            "FAKETIME_TIMESTAMP_FILE".into(),
            dir.join("faketime").to_string_lossy().into_owned(),
        ),
        ("FAKETIME_NO_CACHE".into(), "1".into()),
        ("DONT_FAKE_MONOTONIC".into(), "1".into()),
    ]
}

/// How far the faked CLOCK_REALTIME is from the real one, as `date` sees it under the same
/// preload, s.
fn faked_wall_offset_s(dir: &Path) -> Result<f64> {
    let out = std::process::Command::new("date")
        .arg("+%s")
        .envs(faketime_env(dir))
        .output()
        .context("running date under libfaketime")?;
    let faked: f64 = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .context("reading date's output")?;
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    Ok(faked - real)
}

/// Starts a second instance of a service binary; returns its exit code and stderr.
fn run_rogue(binary: &Path, config: &Path) -> Result<(Option<i32>, String)> {
    let mut child = std::process::Command::new(binary)
        .arg("--config")
        .arg(config)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", binary.display()))?;
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait()? {
            let out = child.wait_with_output()?;
            return Ok((
                status.code(),
                String::from_utf8_lossy(&out.stderr).into_owned(),
            ));
        }
        if started.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            let _ = child.wait();
            return Ok((None, "still running after 20 s: it was NOT refused".into()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
