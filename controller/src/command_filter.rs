//! The second-order attitude command filter of docs/model.md §10.

use nalgebra::{Matrix2, Matrix3, Vector2};
use serde::{Deserialize, Serialize};

use vehicle::{InvalidParameter, Range};

use crate::reference::Setpoint;

/// The `[controller.command_filter]` section.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CommandFilterConfig {
    /// wn, rad/s.
    pub natural_frequency: f64,
    /// zeta.
    pub damping: f64,
}

impl Default for CommandFilterConfig {
    fn default() -> Self {
        Self { natural_frequency: 20.0, damping: 0.9 }
    }
}

impl CommandFilterConfig {
    /// wn: the filter is discretised exactly (docs/model.md §10), at any rate.
    pub const NATURAL_FREQUENCY: Range = Range::new(0.1, 1000.0, "rad/s");
    /// zeta.
    pub const DAMPING: Range = Range::new(0.05, 10.0, "");

    pub fn validate(&self) -> Result<(), InvalidParameter> {
        Self::NATURAL_FREQUENCY.check("natural_frequency", self.natural_frequency)?;
        Self::DAMPING.check("damping", self.damping)
    }
}

/// x'' = wn^2 (u - x) - 2 zeta wn x', discretised exactly with u held over the step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandFilter {
    wn2: f64,
    two_zeta_wn: f64,
    transition: Matrix2<f64>,
    input: Vector2<f64>,
    /// (x, x').
    state: Vector2<f64>,
}

impl CommandFilter {
    /// A filter at rest at `initial`.
    pub fn new(config: &CommandFilterConfig, dt: f64, initial: f64) -> Self {
        let wn = config.natural_frequency;
        let wn2 = wn * wn;
        let two_zeta_wn = 2.0 * config.damping * wn;
        #[rustfmt::skip]
        let augmented = Matrix3::new(
            0.0, 1.0, 0.0,
            -wn2, -two_zeta_wn, wn2,
            0.0, 0.0, 0.0,
        ) * dt;
        let discrete = augmented.exp();
        Self {
            wn2,
            two_zeta_wn,
            transition: discrete.fixed_view::<2, 2>(0, 0).into_owned(),
            input: discrete.fixed_view::<2, 1>(0, 2).into_owned(),
            state: Vector2::new(initial, 0.0),
        }
    }

    /// The filter's output at this tick for raw command `command` (x, x' from the state, x''
    /// from the equation), then the filter advances with `command` held over the step.
    pub fn step(&mut self, command: f64) -> Setpoint {
        let (x, rate) = (self.state.x, self.state.y);
        let output = Setpoint { value: x, rate, acceleration: self.wn2 * (command - x) - self.two_zeta_wn * rate };
        self.state = self.transition * self.state + self.input * command;
        output
    }

    /// (x, x'), the filter's state, for hand-over between controllers.
    pub fn state(&self) -> [f64; 2] {
        [self.state.x, self.state.y]
    }

    pub fn set_state(&mut self, state: [f64; 2]) {
        self.state = Vector2::new(state[0], state[1]);
    }
}
