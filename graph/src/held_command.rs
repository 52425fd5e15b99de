//! What Kestrel's quadrotor plant applies when no command came on time (docs/architecture.md
//! §7): the runtime's rule ([`runtime::plant_loop::HeldCommand`]: the last command held, or the
//! safe command once the rule has fired, until a command is applied again) with the quadrotor's
//! start (the hover thrusts it started with) and its safe command ([`safe_command`]). The plant
//! role flies it through the runtime's plant loop; `kestrel replay` decides it again here from
//! the ledger. Their commands are equal bit for bit because both are made by these functions.

use controller::wire::CommandMessage;

pub use runtime::plant_loop::Applied;

use crate::Config;

/// What flies over a tick that had no command on time.
pub type Missed = runtime::plant_loop::Missed<CommandMessage>;

/// The safe thrust of a flight: `[failover] safe_thrust`, or the hover thrust when that is 0.
pub fn safe_thrusts(config: &Config) -> [f64; 4] {
    let safe_thrust = if config.failover.safe_thrust > 0.0 { config.failover.safe_thrust } else { config.vehicle.hover_thrust(1.0) };
    [safe_thrust; 4]
}

/// The safe command: the safe thrusts with the last command's references and filter state —
/// the references are still what the flight tracks (and what the divergence rule and the
/// monitor measure against), not the origin.
pub fn safe_command(last: Option<&CommandMessage>, thrusts: [f64; 4]) -> CommandMessage {
    CommandMessage { thrusts, saturated: 0, ..last.copied().unwrap_or_default() }
}

/// The command held before any came: the thrusts the plant started with.
pub fn start_command(hover: [f64; 4]) -> CommandMessage {
    CommandMessage { thrusts: hover, ..CommandMessage::default() }
}

/// The plant's memory of what it applied, and the command it applies when none came.
#[derive(Debug, Clone)]
pub struct HeldCommand {
    rule: runtime::plant_loop::HeldCommand<CommandMessage>,
    safe_thrusts: [f64; 4],
}

impl HeldCommand {
    /// Nothing applied yet, in a flight of `config`.
    pub fn new(config: &Config) -> Self {
        Self { rule: Default::default(), safe_thrusts: safe_thrusts(config) }
    }

    /// A command applied on time or failed over to.
    pub fn served(&mut self, command: CommandMessage) -> CommandMessage {
        self.rule.served(command)
    }

    /// A tick with no command on time; `safe_due`: the safe-command rule fired at it; `hover`:
    /// the thrusts the plant started with.
    pub fn missed(&mut self, safe_due: bool, hover: [f64; 4]) -> Missed {
        let thrusts = self.safe_thrusts;
        self.rule.missed(safe_due, || start_command(hover), |last| safe_command(last, thrusts))
    }

    /// The last command applied, if any was.
    pub fn last(&self) -> Option<&CommandMessage> {
        self.rule.last()
    }

    /// Whether the safe command is flying.
    pub fn on_safe_command(&self) -> bool {
        self.rule.on_safe_command()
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
