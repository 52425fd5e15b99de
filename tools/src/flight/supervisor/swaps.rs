//! Swaps requested from another program (`kestrel swap`): the queue of requests, one carried
//! out at a time, each checked and its shadow started, and the replies to what cannot start.

use std::path::Path;

use controller::LawKind;
use graph::Config;
use runtime::protocol::{ReplyKind, SwapReply, SwapRequest};
use runtime::wire::Header;

use super::members::OnReady;
use super::Supervisor;
use crate::flight::{Duty, Program};

/// Swap requests that may wait their turn behind the one being carried out; one more is
/// answered at once (the requester can ask again).
const MAX_QUEUED_SWAPS: usize = 16;

impl Supervisor<'_> {
    /// Carry out the swap requests that arrived. Before the clock starts they wait in the
    /// channel's buffer, and are taken once the plant is ready.
    pub(super) fn swap_requests(&mut self) -> anyhow::Result<()> {
        self.ports.requests.drain_wakeups()?;
        if !self.flying() && !self.stop_sent {
            return Ok(());
        }
        while let Some((_, request)) = self.ports.requests.try_receive()? {
            if self.stop_sent {
                let reply =
                    SwapReply::new(request.request_id, ReplyKind::FailedToStart, 0, self.ports.ticks.tick(), 0.0, "the flight is ending");
                self.ports.replies.send(Header::default(), reply)?;
            } else if self.queued_swaps.len() >= MAX_QUEUED_SWAPS {
                let message = format!("{MAX_QUEUED_SWAPS} swap requests are already waiting; ask again once one is answered");
                let reply = SwapReply::new(request.request_id, ReplyKind::FailedToStart, 0, self.ports.ticks.tick(), 0.0, &message);
                self.ports.replies.send(Header::default(), reply)?;
            } else {
                self.queued_swaps.push_back(request);
            }
        }
        self.start_queued_swap()
    }

    /// Whether a requested swap is under way: its shadow starting, or started and not yet
    /// decided by the plant.
    fn requested_swap_under_way(&self) -> bool {
        !self.pending.is_empty()
            || self.members.iter().any(|m| matches!(m.on_ready, OnReady::RequestSwap { .. }) && m.ready_by.is_some() && !m.judged)
    }

    /// Start the oldest queued request once no other is under way (a request that cannot
    /// start is answered at once, and the next one is taken).
    pub(super) fn start_queued_swap(&mut self) -> anyhow::Result<()> {
        // Not while a parameter set is applied: the shadow's setup must hold it.
        while !self.stop_sent && !self.requested_swap_under_way() && !self.set_in_flight() {
            let Some(request) = self.queued_swaps.pop_front() else { break };
            self.start_requested_swap(&request)?;
        }
        Ok(())
    }

    /// Carry out a swap request: check it, start the new controller as a shadow; once it is
    /// ready the plant is asked to switch as soon as the shadow can be. What cannot start is
    /// answered at once and changes nothing.
    fn start_requested_swap(&mut self, request: &SwapRequest) -> anyhow::Result<()> {
        // The ports of controllers already gone must not count against the channels' limits.
        self.ports.node.clean_dead_nodes();
        let generation = self.take_generation();
        let fail = |message: &str| SwapReply::new(request.request_id, ReplyKind::FailedToStart, generation, 0, 0.0, message);
        let (law, exec) = (request.law(), request.exec());
        if law == runtime::protocol::SWAP_TO_REMOTE && exec.is_empty() {
            // Back to the other host: a new stand-in on the flight's endpoint, once the one
            // before it is gone (it holds the endpoint while it lives).
            let message = match &self.plan.remote {
                None => Some("this flight has no remote controller (kestrel fly --listen ... --remote controller)".to_string()),
                Some(remote) if remote.role != "controller" => Some(format!(
                    "this flight's remote role is its {}: a swap brings back a remote controller (--remote controller)",
                    remote.role
                )),
                Some(remote) => {
                    let stand_in = remote.stand_in(&self.plan.executable);
                    let live = (0..self.members.len()).find(|&i| self.members[i].program.as_ref() == Some(&stand_in) && self.alive(i));
                    live.map(|i| format!("the remote controller (generation {}) still runs", self.members[i].generation.unwrap_or(0)))
                }
            };
            if let Some(message) = message {
                self.ports.replies.send(Header::default(), fail(&message))?;
                return Ok(());
            }
        }
        let program = match (LawKind::parse(&law), exec.is_empty()) {
            (None, true) if law == runtime::protocol::SWAP_TO_REMOTE => {
                self.plan.remote.as_ref().expect("checked above").stand_in(&self.plan.executable)
            }
            (Some(law), true) => Program::Law(law),
            (None, false) if law.is_empty() => Program::Exec(exec),
            (None, true) if !law.is_empty() => {
                let message = format!("{law:?} is not a controller: expected {}", LawKind::ALLOWED);
                self.ports.replies.send(Header::default(), fail(&message))?;
                return Ok(());
            }
            _ => {
                self.ports.replies.send(Header::default(), fail("the request names neither a law nor an executable"))?;
                return Ok(());
            }
        };
        // The new controller's gains from the file; everything else stays the flight's.
        let mut config = self.plan.config.clone();
        let gains = request.config();
        if !gains.is_empty() {
            match Config::from_file(Path::new(&gains)) {
                // The parameters' indices are the flight's from its start (docs/protocol.md): a
                // generation that declared other keys of a law's table would read them as others.
                Ok(file) if file.controller.tunable != config.controller.tunable => {
                    let message = format!(
                        "{gains}: its [controller.tunable] differs from the flight's; the keys kestrel set may change are fixed when the flight starts, so declare the same ones"
                    );
                    self.ports.replies.send(Header::default(), fail(&message))?;
                    return Ok(());
                }
                Ok(file) => config.controller = file.controller,
                Err(error) => {
                    self.ports.replies.send(Header::default(), fail(&error.to_string()))?;
                    return Ok(());
                }
            }
        }
        let path = self.write_setup(generation, &program, &config)?;
        self.note(&format!("swap requested: {} as generation {generation}", program.describe()));
        if let Err(error) =
            self.start_controller(generation, &program, Duty::Shadow, &path, OnReady::RequestSwap { request_id: request.request_id })
        {
            let message = format!("{error:#}; the active controller (generation {}) stays", self.active);
            self.note(&format!("swap to generation {generation} abandoned: {message}"));
            self.ports.replies.send(Header::default(), fail(&message))?;
        }
        Ok(())
    }
}
