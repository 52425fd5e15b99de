//! The running digest of a stream of simulated values (ARCHITECTURE 5).
//!
//! FNV-1a, 64 bit, over little-endian bytes: simple enough that any implementation can
//! reproduce it, and allocation-free. It covers only what it is fed; callers feed the tick
//! number and simulated values, never a wall-clock stamp.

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
}
