//! What the plant applies over a step (docs/architecture.md §7, the hold and safe-command rule):
//! the command that came on time; else the last one applied, held; else, once the safe-command
//! rule has fired, the safe command, until a command is applied again. One definition for the
//! plant role, which decides it as it flies, and `kestrel replay`, which decides it again from
//! the ledger; their commands are equal bit for bit because they are made here.

use controller::wire::CommandMessage;

use crate::Config;

/// How a tick's applied command came to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// The command of this generation, on time (or failed over to).
    Served(u64),
    /// No command on time: the previous one held.
    Held,
    /// No command on time after the allowed misses, no standby: the safe command.
    Safe,
}

/// The plant's memory of what it applied, and the command it applies when none came.
#[derive(Debug, Clone)]
pub struct HeldCommand {
    last: Option<CommandMessage>,
    on_safe_command: bool,
    safe_thrusts: [f64; 4],
}

/// What flies over a tick that had no command on time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Missed {
    pub command: CommandMessage,
    /// [`Applied::Held`] or [`Applied::Safe`].
    pub how: Applied,
    /// The safe command begins at this tick (the plant acknowledges it).
    pub safe_begins: bool,
}

impl HeldCommand {
    /// Nothing applied yet; the safe thrust `[failover] safe_thrust`, or the hover thrust when
    /// that is 0.
    pub fn new(config: &Config) -> Self {
        let safe_thrust = if config.failover.safe_thrust > 0.0 { config.failover.safe_thrust } else { config.vehicle.hover_thrust(1.0) };
        Self { last: None, on_safe_command: false, safe_thrusts: [safe_thrust; 4] }
    }

    /// A command applied on time or failed over to: it is what flies, it is held from now on,
    /// and it ends the safe command.
    pub fn served(&mut self, command: CommandMessage) -> CommandMessage {
        self.on_safe_command = false;
        self.last = Some(command);
        command
    }

    /// A tick with no command on time. `safe_due`: the safe-command rule fired at it (more than
    /// M misses in a row and no standby, [`runtime::inbox::Inbox::resolve`]); `hover`: the
    /// thrusts the plant started with, held before any command. Once on the safe command, it
    /// stays until a command is applied again: a held tick after it (a standby that answered
    /// while the active one still misses) does not bring back the command it replaced. The safe
    /// command keeps the last command's references and filter state — the references are still
    /// what the flight tracks (and what the divergence rule and the monitor measure against),
    /// not the origin.
    pub fn missed(&mut self, safe_due: bool, hover: [f64; 4]) -> Missed {
        if safe_due || self.on_safe_command {
            let safe_begins = !self.on_safe_command;
            self.on_safe_command = true;
            let base = self.last.unwrap_or_default();
            let command = CommandMessage { thrusts: self.safe_thrusts, saturated: 0, ..base };
            return Missed { command, how: Applied::Safe, safe_begins };
        }
        let command = self.last.unwrap_or(CommandMessage { thrusts: hover, ..CommandMessage::default() });
        Missed { command, how: Applied::Held, safe_begins: false }
    }

    /// The last command applied, if any was.
    pub fn last(&self) -> Option<&CommandMessage> {
        self.last.as_ref()
    }

    /// Whether the safe command is flying.
    pub fn on_safe_command(&self) -> bool {
        self.on_safe_command
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(thrust: f64) -> CommandMessage {
        CommandMessage { thrusts: [thrust; 4], position_reference: [1.0, 2.0, 3.0], saturated: 1, ..CommandMessage::default() }
    }

    #[test]
    fn a_miss_holds_the_last_command_and_before_any_the_hover_thrusts() {
        let mut held = HeldCommand::new(&Config::default());
        let first = held.missed(false, [4.0; 4]);
        assert_eq!((first.command.thrusts, first.how, first.safe_begins), ([4.0; 4], Applied::Held, false));
        held.served(command(5.0));
        assert_eq!(held.missed(false, [4.0; 4]).command, command(5.0));
    }

    #[test]
    fn the_safe_command_keeps_the_references_and_lasts_until_a_command_is_applied() {
        let mut held = HeldCommand::new(&Config::default());
        held.served(command(5.0));
        let safe = held.missed(true, [4.0; 4]);
        assert_eq!((safe.how, safe.safe_begins, safe.command.saturated), (Applied::Safe, true, 0));
        assert_eq!(safe.command.position_reference, [1.0, 2.0, 3.0]);
        assert_eq!(safe.command.thrusts, [Config::default().vehicle.hover_thrust(1.0); 4]);
        // A held tick after it stays on the safe command, and does not begin it again.
        let still = held.missed(false, [4.0; 4]);
        assert_eq!((still.how, still.safe_begins, still.command), (Applied::Safe, false, safe.command));
        held.served(command(6.0));
        assert!(!held.on_safe_command());
        assert_eq!(held.missed(false, [4.0; 4]).how, Applied::Held);
    }
}
