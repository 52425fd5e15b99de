//! The bench's arithmetic: ns to µs, counts per million ticks, values above a limit, quantiles
//! and the per-pair medians of the ratios, and misses grouped into bursts.

use hdrhistogram::Histogram;

use super::report::{MissBurst, Ratios, SlicePair, StrategyRatios};

pub(super) fn us(ns: u64) -> f64 {
    (ns as f64 / 10.0).round() / 100.0
}

pub(super) fn per_million(count: u64, ticks: u64) -> f64 {
    if ticks == 0 {
        0.0
    } else {
        (count as f64 * 1e6 / ticks as f64 * 10.0).round() / 10.0
    }
}

/// How many values of `h` exceed `limit_ns`.
pub(super) fn count_above(h: &Histogram<u64>, limit_ns: u64) -> u64 {
    h.iter_recorded().filter(|v| v.value_iterated_to() > limit_ns).map(|v| v.count_at_value()).sum()
}

/// The `q` quantile of sorted `v`, linearly interpolated, to 3 decimals (None: empty).
pub(super) fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let at = q * (v.len() - 1) as f64;
    let (low, high) = (at.floor() as usize, at.ceil() as usize);
    let value = v[low] + (v[high] - v[low]) * (at - low as f64);
    Some((value * 1000.0).round() / 1000.0)
}

/// Every ratio's median over `pairs` (None where no pair has it).
pub(super) fn median_ratios<'a>(pairs: impl Iterator<Item = &'a SlicePair> + Clone) -> StrategyRatios {
    let median = |f: &dyn Fn(&SlicePair) -> Option<f64>| quantile(&sorted(pairs.clone().filter_map(f)), 0.5);
    let of = |pick: fn(&StrategyRatios) -> &Ratios| Ratios {
        p50: median(&|p| pick(&p.ratios).p50),
        p99: median(&|p| pick(&p.ratios).p99),
        p99_9: median(&|p| pick(&p.ratios).p99_9),
        p99_99: median(&|p| pick(&p.ratios).p99_99),
        max: median(&|p| pick(&p.ratios).max),
    };
    StrategyRatios {
        end_to_end_graph_over_transport_floor: of(|r| &r.end_to_end_graph_over_transport_floor),
        plant_wake_lateness_graph_over_timer_floor: of(|r| &r.plant_wake_lateness_graph_over_timer_floor),
    }
}

pub(super) fn sorted(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v
}

/// Misses grouped into bursts: ticks at most `GAP` apart belong to one burst. A burst longer
/// than one tick is a stall of milliseconds, the host's signature (docs/architecture.md §5).
pub(super) fn miss_bursts(miss_ticks: &[u64]) -> Vec<MissBurst> {
    const GAP: u64 = 20;
    let mut bursts: Vec<MissBurst> = Vec::new();
    for &tick in miss_ticks {
        match bursts.last_mut() {
            Some(burst) if tick <= burst.last_tick + GAP => {
                burst.last_tick = tick;
                burst.misses += 1;
            }
            _ => bursts.push(MissBurst { first_tick: tick, last_tick: tick, misses: 1 }),
        }
    }
    bursts
}
