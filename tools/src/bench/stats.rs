//! The bench's arithmetic: ns to µs, counts per million ticks, values above a limit, sorting and
//! quantiles.

use hdrhistogram::Histogram;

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

pub(super) fn sorted(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v
}
