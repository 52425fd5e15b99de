//! The strategy a bench's measurements support as the default ([`RECOMMENDATION_RULE`]):
//! starvation first, then miss bursts, then the graph's tails over the slice pairs.

use runtime::ledger::Stage;

use super::plan::StrategyKind;
use super::report::{Recommendation, SlicePair, StrategyReport};
use super::stats::{quantile, sorted};

/// The graph's tails as the slice pairs saw them: the medians over the pairs of its plant
/// wake-up p99 and its end-to-end p99, µs (a report without slices: the whole flight's).
fn graph_tails(s: &StrategyReport) -> (f64, f64) {
    match s.slicing.as_ref().filter(|slicing| !slicing.slices.is_empty()) {
        Some(slicing) => {
            let median = |f: fn(&SlicePair) -> f64| quantile(&sorted(slicing.slices.iter().map(f)), 0.5).unwrap_or(f64::NAN);
            (median(|p| p.graph_plant_wake_lateness.p99), median(|p| p.graph_end_to_end.p99))
        }
        None => (s.graph.ledger(Stage::PlantWakeLateness).p99, s.graph.ledger(Stage::EndToEnd).p99),
    }
}

/// The rule [`recommend`] applies, in words (bench.json and bench.txt say it).
pub const RECOMMENDATION_RULE: &str = "a strategy whose graph starved someone (the monitor dropped samples, a process was lost) is out; then the fewest miss bursts (misses at most 20 ticks apart), strategies within two Poisson standard deviations of the fewest tied; among the tied the default stays unless another beats it on both tails, the medians over the slice pairs of the graph's plant wake-up p99 and end-to-end p99, the best of those by end-to-end p99 then; if the default is not among the tied, the tied one with the lowest end-to-end p99";

/// The strategy these measurements support as the default (docs/architecture.md §5: the default is to
/// be chosen by measurement).
///
/// Starvation first: a polling strategy that takes the core from a process it shares it with
/// shows as samples the monitor never received. Then miss bursts: the misses of one burst are
/// not independent. One host preemption of 10 ms makes about ten misses whatever the strategy,
/// so in a 60 s run the miss count is decided by which strategy's minute the host's longest
/// stall fell into; how often the loop is hit is what a strategy changes. Burst counts are
/// Poisson: a strategy whose bursts exceed the fewest by no more than two standard deviations
/// (2 √(a + b)) is tied with it. Among the tied the current default stays unless another beats
/// it on both tails, as medians over the slice pairs, which a burst in one slice does not move
/// (a change of default needs evidence).
pub(super) fn recommend(strategies: &[StrategyReport]) -> Option<Recommendation> {
    let ticks = |s: &StrategyReport| s.graph.ticks.max(1) as f64;
    let bursts = |s: &StrategyReport| s.graph.miss_bursts.len() as f64;
    let starved = |s: &StrategyReport| s.graph.monitor_dropped > 0 || !s.graph.deaths.is_empty();
    let fit: Vec<&StrategyReport> = strategies.iter().filter(|s| !starved(s)).collect();
    // When every strategy starved someone, none is better for it: all are judged.
    let judged: Vec<&StrategyReport> = if fit.is_empty() { strategies.iter().collect() } else { fit };
    let reference_ticks = judged.iter().map(|s| ticks(s)).reduce(f64::max)?;
    // Bursts scaled to the longest flight, so that a shorter one is not favoured.
    let scaled = |s: &StrategyReport| bursts(s) * reference_ticks / ticks(s);
    let fewest = judged.iter().map(|s| scaled(s)).fold(f64::INFINITY, f64::min);
    let tied: Vec<&StrategyReport> = judged.iter().copied().filter(|s| scaled(s) - fewest <= 2.0 * (scaled(s) + fewest).sqrt()).collect();
    fn lowest_e2e<'a>(among: &[&'a StrategyReport]) -> Option<&'a StrategyReport> {
        among.iter().copied().min_by(|a, b| graph_tails(a).1.total_cmp(&graph_tails(b).1))
    }
    let default = tied.iter().copied().find(|s| s.name == StrategyKind::Default);
    let (best, why) = match default {
        Some(default) => {
            let (wake, end) = graph_tails(default);
            let better: Vec<&StrategyReport> = tied.iter().copied().filter(|s| graph_tails(s).0 < wake && graph_tails(s).1 < end).collect();
            match lowest_e2e(&better) {
                Some(best) => {
                    let (w, e) = graph_tails(best);
                    (best, format!("{} is tied with the default on miss bursts and beats it on both tails: wake-up p99 {w} µs against {wake} µs, end to end p99 {e} µs against {end} µs (medians over the slice pairs)", best.name.name()))
                }
                None => (default, format!("no strategy tied with the default on miss bursts beats its tails (wake-up p99 {wake} µs, end to end p99 {end} µs, medians over the slice pairs) on both: the default stays")),
            }
        }
        None => {
            let best = lowest_e2e(&tied)?;
            (best, format!("the default has more miss bursts than {} beyond two Poisson standard deviations; of the tied, {} has the lowest end to end p99", tied.iter().map(|s| s.name.name()).collect::<Vec<_>>().join(", "), best.name.name()))
        }
    };
    let starved_names: Vec<&str> = strategies.iter().filter(|s| starved(s)).map(|s| s.name.name()).collect();
    let why = if starved_names.is_empty() { why } else { format!("{why}; out for starving someone: {}", starved_names.join(", ")) };
    let (wake_p99, end_p99) = graph_tails(best);
    Some(Recommendation {
        strategy: best.name,
        rule: RECOMMENDATION_RULE.into(),
        tied: tied.iter().map(|s| s.name).collect(),
        miss_bursts: best.graph.miss_bursts.len() as u64,
        misses_per_million: best.graph.misses.total_per_million,
        runtime_misses_per_million: best.graph.misses.runtime_per_million,
        end_to_end_p99_us: end_p99,
        plant_wake_p99_us: Some(wake_p99),
        why: Some(why),
    })
}
