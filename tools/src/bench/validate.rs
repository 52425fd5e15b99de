//! The completeness check of what a bench wrote, read back from bench.json: every distribution
//! sampled, every file written, every slice accounted for, no shared memory left. It asserts no
//! timing.

use std::path::Path;

use anyhow::{anyhow, bail};
use runtime::ledger::Stage;

use super::report::BenchReport;

/// What the smoke run asserts (never a timing): every distribution has samples, every file
/// exists, no shared memory is left. That every figure is there is the type's to say: bench.json
/// has been read back as a [`BenchReport`].
pub(super) fn validate(bench: &BenchReport, out: &Path) -> anyhow::Result<()> {
    if bench.strategies.is_empty() {
        bail!("bench.json has no strategy");
    }
    for s in &bench.strategies {
        let name = s.name.name();
        let counts = [
            ("timer_floor.wake_lateness", s.timer_floor.wake_lateness),
            ("transport_floor.end_to_end", s.transport_floor.end_to_end),
            ("graph.ledger.end_to_end", s.graph.ledger(Stage::EndToEnd)),
            ("graph.ledger.plant_wake_lateness", s.graph.ledger(Stage::PlantWakeLateness)),
        ];
        for (key, summary) in counts {
            if summary.count == 0 {
                bail!("strategy {name}: {key} has no samples");
            }
        }
        for file in [&s.histogram_log, &s.plot] {
            let path = out.join(file);
            if !path.is_file() || std::fs::metadata(&path)?.len() == 0 {
                bail!("strategy {name}: {} was not written", path.display());
            }
        }
        // The slices: one pair per slice planned (unless the flight ended early), one pause of
        // the graph before each, and every graph tick in exactly one slice.
        let slicing = s.slicing.as_ref().ok_or_else(|| anyhow!("strategy {name}: no slices"))?;
        let planned = (bench.ticks_per_measurement as f64 / (slicing.slice_s * f64::from(bench.rate_hz)).round()).ceil() as u64;
        if s.graph.divergence.is_none() && slicing.pairs != planned {
            bail!("strategy {name}: {} slice pairs, {planned} planned", slicing.pairs);
        }
        if slicing.graph_pauses != slicing.pairs {
            bail!("strategy {name}: the graph paused {} times for {} slice pairs", slicing.graph_pauses, slicing.pairs);
        }
        let sliced: u64 = slicing.slices.iter().map(|p| p.graph_ticks).sum();
        if sliced != s.graph.ticks {
            bail!("strategy {name}: the slices hold {sliced} graph ticks, the graph flew {}", s.graph.ticks);
        }
        for (what, leftovers) in [("transport floor", &s.transport_floor.namespace_leftovers), ("graph", &s.graph.namespace_leftovers)] {
            if !leftovers.is_empty() {
                bail!("strategy {name}: the {what} left shared memory in /dev/shm: {}", leftovers.join(", "));
            }
        }
    }
    Ok(())
}
