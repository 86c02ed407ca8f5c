//! The shell every service process puts around its cycle (`cycle::Shell`): it stops on
//! SIGTERM/SIGINT, reports its presence to systemd once per loop iteration, and, with
//! `sim.fault_injection`, serves fault-injection requests and hangs when one says so.

use anyhow::Result;
use ipc_topics::requests::RequestService;
use ipc_types::tamper::{TamperRequest, TamperResponse};

use crate::presence::Presence;
use crate::tamper::{self, Tamper, Tamperable};
use crate::{log, termination_requested};

/// A service's shell: its name (for the log), its presence and its tamper port.
#[derive(Debug)]
pub struct ServiceShell<'a, S, A, B>
where
    S: RequestService<Request = TamperRequest, Response = TamperResponse>,
{
    name: &'static str,
    pub presence: Presence,
    tamper: &'a Tamper<S, A, B>,
}

impl<'a, S, A, B> ServiceShell<'a, S, A, B>
where
    S: RequestService<Request = TamperRequest, Response = TamperResponse>,
    A: Tamperable,
    B: Tamperable,
{
    pub fn new(name: &'static str, presence: Presence, tamper: &'a Tamper<S, A, B>) -> Self {
        ServiceShell {
            name,
            presence,
            tamper,
        }
    }
}

impl<S, A, B> cycle::Shell for ServiceShell<'_, S, A, B>
where
    S: RequestService<Request = TamperRequest, Response = TamperResponse>,
    A: Tamperable,
    B: Tamperable,
{
    fn stop(&self) -> bool {
        termination_requested()
    }

    fn tick(&mut self) {
        self.presence.tick();
    }

    fn fault_requests(&mut self) -> Result<()> {
        if let Some(request) = self.tamper.serve()? {
            log(self.name, tamper::describe(&request));
        }
        Ok(())
    }

    fn hung_at(&mut self, t_ns: u64) -> bool {
        if !self.tamper.hangs_at(t_ns) {
            return false;
        }
        log(self.name, "fault injection: hanging");
        tamper::hang();
        true
    }
}

/// Implements `cycle::Shell` for a process's own shell type (one that adds request servers or
/// bookkeeping for its service's loop) by handing every hook to its [`ServiceShell`] field:
/// `delegate_shell!(Shell<'_>, common);`.
#[macro_export]
macro_rules! delegate_shell {
    ($shell:ty, $field:ident) => {
        impl $crate::cycle::Shell for $shell {
            fn stop(&self) -> bool {
                $crate::cycle::Shell::stop(&self.$field)
            }
            fn tick(&mut self) {
                $crate::cycle::Shell::tick(&mut self.$field)
            }
            fn fault_requests(&mut self) -> anyhow::Result<()> {
                $crate::cycle::Shell::fault_requests(&mut self.$field)
            }
            fn hung_at(&mut self, t_ns: u64) -> bool {
                $crate::cycle::Shell::hung_at(&mut self.$field, t_ns)
            }
        }
    };
}
