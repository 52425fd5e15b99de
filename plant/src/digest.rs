//! The running digests of a flight (docs/architecture.md, "Determinism"): the one place that
//! says which bytes, in which order, make the truth digest and the command digest. The plant
//! computes them as it steps; the monitor recomputes them from the `truth` messages and
//! `kestrel report` from the flight log, all through [`Digest::record_truth`] and
//! [`Digest::record_command`], so that equal digests mean bit-identical streams.
//!
//! FNV-1a, 64 bit, over little-endian bytes: simple enough that any implementation can
//! reproduce it, and allocation-free. It covers only what it is fed: the tick number and
//! simulated values, never a wall-clock stamp.

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// FNV-1a of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut digest = Digest::new();
    digest.bytes(bytes);
    digest.value()
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Digest(u64);

impl Default for Digest {
    fn default() -> Self {
        Self::new()
    }
}

impl Digest {
    pub const fn new() -> Self {
        Self(FNV_OFFSET)
    }

    pub fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }

    pub fn u64(&mut self, value: u64) {
        self.bytes(&value.to_le_bytes());
    }

    /// The IEEE-754 bits of `value`, so that the digest is bit-exact.
    pub fn f64(&mut self, value: f64) {
        self.u64(value.to_bits());
    }

    pub fn f64s(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }

    pub fn value(&self) -> u64 {
        self.0
    }

    /// The digest as 16 lower-case hex digits, as reports print it.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }

    /// The digest [`Digest::hex`] printed; None for anything else.
    pub fn from_hex(text: &str) -> Option<Self> {
        (text.len() == 16 && text.bytes().all(|b| b.is_ascii_hexdigit())).then(|| u64::from_str_radix(text, 16).ok().map(Self)).flatten()
    }
}

/// One tick of the truth stream, as the truth digest covers it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRecord {
    pub tick: u64,
    /// Simulated time, s.
    pub time: f64,
    /// The true state, in `State::to_array` order.
    pub state: [f64; 12],
    /// d_x, d_y, d_z, d_phi, d_theta, d_psi held over the step that starts at the tick.
    pub disturbance: [f64; 6],
    /// The true ground-effect factor.
    pub ground_effect: f64,
    pub on_ground: bool,
}

impl Digest {
    /// Feed one tick of the truth stream: tick, time, state, disturbance, ground effect,
    /// on-ground flag (as 0 or 1), in that order.
    pub fn record_truth(&mut self, truth: &TruthRecord) {
        self.u64(truth.tick);
        self.f64(truth.time);
        self.f64s(&truth.state);
        self.f64s(&truth.disturbance);
        self.f64(truth.ground_effect);
        self.u64(u64::from(truth.on_ground));
    }

    /// Feed one applied command: the tick, then the four thrusts the plant applied (after its
    /// clamp).
    pub fn record_command(&mut self, tick: u64, thrusts: &[f64; 4]) {
        self.u64(tick);
        self.f64s(thrusts);
    }
}
