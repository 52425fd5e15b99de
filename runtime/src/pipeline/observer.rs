//! The observer's endpoint: `sensors[k]` in, `estimate[k]` out, warm-up and the stop.

use super::*;

/// What an observer steps on at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverInput<S> {
    /// The header of `sensors[k]`.
    pub header: Header,
    /// When the observer received it, CLOCK_MONOTONIC ns.
    pub receive_ns: u64,
    /// `sensors[k]`.
    pub sensors: S,
}

/// An observer process's side of the protocol: `sensors[k]` in, `estimate[k]` out, warm-up
/// rounds and the STOP passed on down the chain.
pub struct ObserverEndpoint<S: Pod + Debug, E: Pod + Debug> {
    pub(super) args: RoleArgs,
    pub(super) sensors: Receiver<S>,
    pub(super) estimates: Sender<E>,
    pub(super) expected: u64,
    /// The last warm-up round passed on.
    pub(super) warmups_passed: Option<u64>,
    pub(super) counts: SequenceCounts,
    pub(super) faults: FaultSchedule,
    pub(super) hot: Option<HotPath>,
    /// Where the supervisor sees which ticks it has answered.
    pub(super) progress: ProgressWriter,
    pub(super) _node: Node,
}

impl<S: Pod + Debug, E: Pod + Debug> ObserverEndpoint<S, E> {
    /// Join the run `args` names.
    pub fn open(args: &RoleArgs) -> Result<Self, RoleError> {
        let node = crate::channel::Namespace::new(&args.run_id)?.node("observer")?;
        Ok(Self {
            args: args.clone(),
            sensors: node.receiver(&sensors::<S>())?,
            estimates: node.sender(&estimate::<E>(), Delivery::of(args.mode))?,
            expected: 0,
            warmups_passed: None,
            counts: SequenceCounts::default(),
            faults: FaultSchedule::new(&args.faults),
            hot: None,
            progress: ProgressWriter::open(&node, ProgressOf::Observer)?,
            _node: node,
        })
    }

    /// Apply the placement on this thread, once the ports exist, and tell the supervisor it is
    /// ready (the `ready` line). Returns what was granted.
    pub fn ready(&mut self) -> Granted {
        let granted = self.apply_placement();
        say_ready(&granted);
        granted
    }

    /// `ready` without the `ready` line, for a caller that announces itself another way.
    pub fn apply_placement(&mut self) -> Granted {
        placement::apply(&self.args.placement)
    }

    pub(super) fn connect(&self) -> Result<(), IpcError> {
        self.estimates.update_connections()?;
        self.sensors.update_connections()
    }

    /// Wait for the next tick's sensors; `None` once the plant's STOP has passed through.
    pub fn next_tick(&mut self) -> Result<Option<ObserverInput<S>>, RoleError> {
        loop {
            while let Some((header, sensors)) = self.sensors.try_receive()? {
                if header.is_stop() {
                    // Passed on down the chain: the controllers end on it.
                    self.estimates.send(header, E::zeroed())?;
                    return Ok(None);
                }
                if header.is_warmup() {
                    // Passed on for the controllers to answer, each round once (the plant sends
                    // a round again when its answer is slow).
                    if self.warmups_passed.is_none_or(|last| header.tick > last) {
                        self.warmups_passed = Some(header.tick);
                        self.estimates.send(header, E::zeroed())?;
                        self.connect()?;
                    }
                    continue;
                }
                let receive_ns = monotonic_ns();
                self.counts.account(header.tick, self.expected);
                self.expected = header.tick + 1;
                self.faults.at_tick(header.tick, false);
                return Ok(Some(ObserverInput { header, receive_ns, sensors }));
            }
            self.sensors.wait_for_input(self.args.wait, WaitLimit::Forever)?;
        }
    }

    /// Publish the estimate for `input`'s tick, then connect newcomers in the slack.
    pub fn publish(&mut self, input: &ObserverInput<S>, estimate: E) -> Result<(), RoleError> {
        if self.args.mode == Mode::Lockstep {
            // A controller that joined since the last estimate (a replacement the plant waits
            // for) must have this one: lockstep has no later tick to catch up with.
            self.estimates.update_connections()?;
        }
        self.estimates.send(Header { receive_ns: input.receive_ns, ..input.header }, estimate)?;
        self.progress.answered(input.header.tick);
        self.connect()?;
        self.hot.get_or_insert_with(HotPath::enter);
        Ok(())
    }

    /// End, with the sequence counts.
    pub fn finish(mut self) -> SequenceCounts {
        self.hot = None;
        self.counts
    }
}
