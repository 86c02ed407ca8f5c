//! A running service's presence towards the service manager and the operator: readiness once
//! its ports are open (`READY=1`), keep-alives of systemd's watchdog from its loop, and its
//! [`ServiceInfo`] (which real-time settings took effect) for `exoctl status`.
//!
//! [`Presence::tick`] runs once per loop iteration and costs a clock read and two comparisons;
//! it sends a keep-alive at most every quarter of `WatchdogSec=` and lets late `exoctl status`
//! subscribers connect (the info's history is delivered when the publisher updates its
//! connections) every [`INFO_REFRESH`]. A loop that hangs stops ticking, and systemd restarts
//! the service.

use ipc_topics::{StackService, Wire};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::BackpressureStrategy;
use ipc_topics::contract::ContractMismatch;
use ipc_topics::service_info::ServiceInfoTopic;
use ipc_topics::topics::open_topic;
use ipc_types::ServiceId;
use ipc_types::service_info::ServiceInfo;

use crate::notify::{SystemdNotifier, WatchdogPacer, watchdog_timeout};
use crate::{cleanup_dead_nodes, instance_id, monotonic_ns, realtime_report};

/// How often the info publisher lets new subscribers connect.
pub const INFO_REFRESH: Duration = Duration::from_millis(100);

/// How long creating the info publisher retries while dead nodes of an earlier instance still
/// hold publisher slots.
const PUBLISHER_RETRY: Duration = Duration::from_millis(1500);

/// The service's presence; see the module documentation.
#[derive(Debug)]
pub struct Presence {
    notifier: SystemdNotifier,
    watchdog: Option<WatchdogPacer>,
    info: Option<Publisher<StackService, Wire<ServiceInfo>, ()>>,
    next_refresh_ns: u64,
    /// A failed keep-alive is logged once, not once per attempt.
    watchdog_failure_logged: bool,
}

fn create_info_publisher(
    node: &Node<StackService>,
) -> Result<Publisher<StackService, Wire<ServiceInfo>, ()>> {
    let services = open_topic::<ServiceInfoTopic>(node)?;
    let started = Instant::now();
    loop {
        match services
            .data
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
        {
            Ok(p) => return Ok(p),
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers)
                if started.elapsed() < PUBLISHER_RETRY =>
            {
                cleanup_dead_nodes(node.config());
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => {
                return Err(
                    anyhow::Error::new(e).context("creating the publisher of exo/service_info")
                );
            }
        }
    }
}

impl Presence {
    /// Announces service `name` as ready: publishes its [`ServiceInfo`] and tells systemd
    /// `READY=1` (where `$NOTIFY_SOCKET` is set). Call it once every port of the service is
    /// open. Problems with either are logged once and never stop the service, except one:
    /// an `exo/service_info` service that differs from exo's contract for it is refused like
    /// every other service (the error; the caller exits).
    pub fn announce(name: &str, node: &Node<StackService>) -> Result<Presence> {
        let notifier = SystemdNotifier::from_env().unwrap_or_else(|e| {
            tracing::warn!("systemd notification off: {e}");
            SystemdNotifier::disabled()
        });
        let info = match (ServiceId::from_name(name), realtime_report()) {
            (Some(id), Some(report)) => {
                let mut payload = report.service_info(id);
                // Locked memory now includes the ports' shared memory.
                payload.locked_kib = crate::realtime::ProcessState::of_self().locked_kib;
                payload.header.t_ns = monotonic_ns();
                payload.header.instance = instance_id();
                payload.config_hash = crate::own_config_hash();
                let published = create_info_publisher(node).and_then(|publisher| {
                    let sample = publisher.loan_uninit().context("loan")?;
                    sample.write_payload(Wire(payload)).send().context("send")?;
                    Ok(publisher)
                });
                match published {
                    Ok(p) => Some(p),
                    Err(e) if e.chain().any(|c| c.is::<ContractMismatch>()) => return Err(e),
                    Err(e) => {
                        tracing::warn!(
                            "service info not published (exoctl status will not show it): {e:#}"
                        );
                        None
                    }
                }
            }
            _ => None,
        };
        let status = match realtime_report() {
            Some(r) => format!("running; {r}"),
            None => "running".to_string(),
        };
        if let Err(e) = notifier.ready(&status) {
            tracing::warn!("READY=1 to systemd failed: {e}");
        }
        let my_pid = std::process::id();
        let watchdog = watchdog_timeout(
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            my_pid,
        )
        .filter(|_| notifier.is_enabled())
        .map(WatchdogPacer::new);
        if let Some(w) = &watchdog {
            tracing::info!(
                "systemd watchdog on: a keep-alive every {} ms",
                w.interval().as_millis()
            );
        }
        Ok(Presence {
            notifier,
            watchdog,
            info,
            next_refresh_ns: 0,
            watchdog_failure_logged: false,
        })
    }

    /// Once per loop iteration: a keep-alive when one is due, and new subscribers of the info.
    pub fn tick(&mut self) {
        if self.watchdog.is_none() && self.info.is_none() {
            return;
        }
        let now = monotonic_ns();
        if let Some(pacer) = &mut self.watchdog
            && pacer.due(now)
            && let Err(e) = self.notifier.watchdog()
            && !self.watchdog_failure_logged
        {
            self.watchdog_failure_logged = true;
            tracing::warn!("WATCHDOG=1 to systemd failed: {e}");
        }
        if now >= self.next_refresh_ns {
            self.next_refresh_ns = now + INFO_REFRESH.as_nanos() as u64;
            if let Some(publisher) = &self.info {
                // A failure here only delays a status display; the next refresh retries.
                let _ = publisher.update_connections();
            }
        }
    }

    /// Tells systemd a status line (`systemctl status` shows it); for transitions, not cycles.
    pub fn status(&self, text: &str) {
        let _ = self.notifier.status(text);
    }
}
