//! Named, independent random streams derived from one `u64` seed (docs/model.md §6).
//!
//! Every stream is a ChaCha8 generator keyed by the run's seed, on its own ChaCha stream number
//! derived from the stream's name. ChaCha8 is portable: the same seed and name give the same
//! bits on every machine and process layout, and streams never overlap.

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::digest::fnv1a64;

/// A named random stream.
#[derive(Debug, Clone)]
pub struct Stream(ChaCha8Rng);

impl Stream {
    /// The stream called `name` of the run with `seed`.
    pub fn new(seed: u64, name: &str) -> Self {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(fnv1a64(name.as_bytes()));
        Self(rng)
    }

    /// One sample of N(0, 1).
    pub fn standard_normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.0)
    }
}
