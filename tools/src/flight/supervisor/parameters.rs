//! Parameters changed in flight (`kestrel set`, docs/architecture.md §7): each request checked
//! against the flight's gains as they stand, then sent to the plant as one set, which the plant
//! applies at a tick boundary and acknowledges change by change; the requester is told the
//! tick. One set at a time, and never while a controller is starting: a controller's setup
//! file holds every change acknowledged before it was written, and it hears of every later one
//! on `control_ack`, which it reads before it says it is ready — so no controller misses a
//! change, and none sees one twice from different sources.

use runtime::protocol::{ControlRequest, Loss, ReplyKind, SwapReply, MAX_CHANGES};
use runtime::wire::Header;

use controller::tuning::describe;
use controller::{Change, ControllerConfig};

use super::Supervisor;
use crate::flight::{EventKind, FlightEvent, Program};

/// Set requests that may wait behind the one being applied; one more is refused at once.
const MAX_QUEUED_SETS: usize = 16;

/// The set the plant has been sent and not yet acknowledged whole.
#[derive(Debug, Clone)]
pub(super) struct SetInFlight {
    set: u64,
    request_id: u64,
    changes: Vec<Change>,
    acknowledged: usize,
}

impl Supervisor<'_> {
    /// Take the set requests that arrived. Before the clock starts they wait in the channel's
    /// buffer, and are taken once the plant is ready.
    pub(super) fn set_requests(&mut self) -> anyhow::Result<()> {
        self.ports.set_requests.drain_wakeups()?;
        if !self.flying() && !self.stop_sent {
            return Ok(());
        }
        while let Some((_, request)) = self.ports.set_requests.try_receive()? {
            if self.stop_sent {
                self.refuse_set(request.request_id, "the flight is ending")?;
            } else if self.queued_sets.len() >= MAX_QUEUED_SETS {
                self.refuse_set(
                    request.request_id,
                    &format!("{MAX_QUEUED_SETS} set requests are already waiting; ask again once one is answered"),
                )?;
            } else {
                self.queued_sets.push_back(request);
            }
        }
        self.start_queued_set()
    }

    /// Whether a controller is starting: its setup is written, its ports may not exist yet.
    fn controller_starting(&self) -> bool {
        self.members.iter().enumerate().any(|(i, m)| m.generation.is_some() && m.ready_by.is_some() && self.alive(i))
    }

    /// Whether a set is being applied (no controller may start meanwhile).
    pub(super) fn set_in_flight(&self) -> bool {
        self.set_in_flight.is_some()
    }

    /// Send the oldest queued set once none is in flight and no controller is starting (one
    /// that cannot be made is refused at once, and the next is taken).
    pub(super) fn start_queued_set(&mut self) -> anyhow::Result<()> {
        while !self.stop_sent && self.set_in_flight.is_none() && !self.controller_starting() {
            let Some(request) = self.queued_sets.pop_front() else { break };
            match self.check_set(&request.changes()) {
                Err(message) => self.refuse_set(request.request_id, &message)?,
                Ok(changes) => {
                    let set = self.next_set;
                    self.next_set += 1;
                    for change in &changes {
                        self.send(ControlRequest::set_parameter(set, change.index as u64, change.value));
                    }
                    self.send(ControlRequest::apply_parameters(set, changes.len() as u64));
                    self.set_in_flight = Some(SetInFlight { set, request_id: request.request_id, changes, acknowledged: 0 });
                }
            }
        }
        Ok(())
    }

    /// The changes of a request, each checked, and the gains they leave checked whole; or why
    /// not, naming the key, its value and what is allowed.
    fn check_set(&self, texts: &[String]) -> Result<Vec<Change>, String> {
        if texts.is_empty() {
            return Err("the request holds no change".into());
        }
        if texts.len() > MAX_CHANGES {
            return Err(format!("{} changes in one request: at most {MAX_CHANGES}", texts.len()));
        }
        let mut gains = self.tuned_gains(&self.plan.config.controller).map_err(|e| e.to_string())?;
        let tunables = gains.tunables();
        let mut changes: Vec<Change> = Vec::with_capacity(texts.len());
        for text in texts {
            let change = gains.change(text).map_err(|e| e.to_string())?;
            if changes.iter().any(|c| c.index == change.index) {
                return Err(format!("{} is given twice: one value per key", tunables[change.index].key));
            }
            gains.apply(&change).map_err(|e| e.to_string())?;
            changes.push(change);
        }
        Ok(changes)
    }

    /// `gains` with every change acknowledged in flight so far, in order.
    pub(super) fn tuned_gains(&self, gains: &ControllerConfig) -> Result<ControllerConfig, controller::TuningError> {
        let mut tuned = gains.clone();
        for change in &self.tuned {
            tuned.apply(change)?;
        }
        Ok(tuned)
    }

    fn refuse_set(&self, request_id: u64, message: &str) -> anyhow::Result<()> {
        let reply = SwapReply::new(request_id, ReplyKind::ParametersRefused, 0, self.ports.ticks.tick(), 0.0, message);
        self.ports.set_replies.send(Header::default(), reply)?;
        Ok(())
    }

    /// The plant's `ParameterSet` of set `set` at `tick`: once every change of the set is
    /// acknowledged, they are the flight's, the requester is told, and what waited goes on.
    pub(super) fn parameter_set(&mut self, set: u64, tick: u64) {
        let Some(in_flight) = self.set_in_flight.as_mut().filter(|f| f.set == set) else { return };
        in_flight.acknowledged += 1;
        if in_flight.acknowledged < in_flight.changes.len() {
            return;
        }
        let in_flight = self.set_in_flight.take().expect("checked above");
        let tunables = self.plan.config.controller.tunables();
        let text = in_flight.changes.iter().map(|c| describe(&tunables, c)).collect::<Vec<_>>().join(", ");
        self.note(&format!("tick {tick}: parameters set: {text}"));
        let reply = SwapReply::new(in_flight.request_id, ReplyKind::ParametersSet, 0, tick, 0.0, &text);
        let _ = self.ports.set_replies.send(Header::default(), reply);
        self.events.push(FlightEvent::new(tick, EventKind::ParametersSet, format!("parameters set: {text}"), 0));
        self.tuned.extend(in_flight.changes);
        self.after_set();
    }

    /// The plant refused set `set` (it did not come whole): nothing changed.
    pub(super) fn parameters_refused(&mut self, set: u64, tick: u64) {
        let Some(in_flight) = self.set_in_flight.take_if(|f| f.set == set) else { return };
        let message = "the plant refused the set (its changes did not all reach it): nothing changed";
        self.note(&format!("tick {tick}: {message}"));
        let _ = self.refuse_set(in_flight.request_id, message);
        self.after_set();
    }

    /// A set is decided: the standbys held back start, then the swaps and sets that waited.
    fn after_set(&mut self) {
        for (program, replacing) in std::mem::take(&mut self.deferred_standbys) {
            if !self.bring_up_standby(program, replacing) {
                if let Some(replacing) = replacing {
                    // Nothing will take over: the plant stops waiting for a replacement.
                    self.send(ControlRequest::lost(replacing, Loss::Died));
                }
            }
        }
        if let Err(error) = self.start_queued_swap() {
            self.note(&format!("the next swap request could not be started: {error:#}"));
        }
        if let Err(error) = self.start_queued_set() {
            self.note(&format!("the next set request could not be sent: {error:#}"));
        }
    }

    /// A standby to start once the set in flight is decided.
    pub(super) fn defer_standby(&mut self, program: Program, replacing: Option<u64>) {
        self.deferred_standbys.push((program, replacing));
    }

    /// Answer the set requests still open when the flight ends.
    pub(super) fn answer_open_sets(&self) -> anyhow::Result<()> {
        if let Some(in_flight) = &self.set_in_flight {
            self.refuse_set(in_flight.request_id, "the flight ended before the plant applied the set")?;
        }
        for request in &self.queued_sets {
            self.refuse_set(request.request_id, "the flight ended before its turn")?;
        }
        Ok(())
    }
}
