//! The machine-readable figures of `kestrel sim` and `kestrel sweep`.

use graph::metrics::TRACKED;
use graph::{Scenario, ScenarioId};
use serde_json::{json, Value};

use crate::summary::{mean_sd, pad_distance, LawRuns, Touchdowns};

fn number(x: f64) -> Value {
    // JSON has no NaN: an undefined figure (a constant signal's correlation) is null.
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

/// One scenario: per controller and channel `rms` and `max` (mean, sd (null for one seed) and
/// per seed), the seeds, divergence, the observer's scores (d̂_k against d_{k-1}, against d_k,
/// and against the lumped disturbance), the length flown and digests. A landing adds each
/// controller's `touchdown` (mean and sd of time, distance and vertical speed over the runs that
/// touched down), and its `duration` is the mean length its runs flew (`duration_sd`), its
/// configured limit `duration_limit`.
pub fn scenario_json(id: ScenarioId, scenario: &Scenario, dt: f64, laws: &[LawRuns]) -> Value {
    let controllers: Vec<Value> = laws
        .iter()
        .map(|law| {
            let mut channels = serde_json::Map::new();
            for (c, name) in TRACKED.iter().enumerate() {
                let rms = law.rms(c);
                let max = law.max(c);
                channels.insert(
                    (*name).into(),
                    json!({
                        "rms": number(rms.mean), "rms_sd": number(rms.sd),
                        "max": number(max.mean), "max_sd": number(max.sd),
                        "rms_per_seed": law.runs.iter().map(|r| number(r.tracking.rms()[c])).collect::<Vec<_>>(),
                        "max_per_seed": law.runs.iter().map(|r| number(r.tracking.max()[c])).collect::<Vec<_>>(),
                    }),
                );
            }
            let runs: Vec<Value> = law
                .runs
                .iter()
                .map(|r| {
                    json!({
                        "seed": r.seed,
                        "ticks": r.ticks,
                        "duration_flown": r.ticks as f64 * dt,
                        "saturation": number(r.tracking.saturation()),
                        "divergence": r.divergence.as_ref().map(|d| json!({"tick": d.tick, "time": d.time, "cause": d.cause})),
                        "touchdown": r.touchdown.map(|t| json!({
                            "time": t.time, "distance": pad_distance(&t), "vertical_speed": t.vertical_speed })),
                        "observer": TRACKED[..4].iter().enumerate().map(|(i, ch)| json!({
                            "channel": ch,
                            // Both pairings, named by what d̂_k is scored against
                            // (graph::inprocess::score_observer says why).
                            "rms_error_against_previous_tick": number(r.observer_injected[i].rms_error()),
                            "correlation_with_previous_tick": number(r.observer_injected[i].correlation()),
                            "rms_error_against_same_tick": number(r.observer_same_tick[i].rms_error()),
                            "correlation_with_same_tick": number(r.observer_same_tick[i].correlation()),
                            "lumped_rms_error": number(r.observer_lumped[i].rms_error()),
                            "lumped_correlation": number(r.observer_lumped[i].correlation()),
                        })).collect::<Vec<_>>(),
                        "truth_digest": r.truth_digest.hex(),
                        "command_digest": r.command_digest.hex(),
                    })
                })
                .collect();
            let mut controller = json!({
                "controller": law.law.name(),
                "label": law.law.label(),
                "channels": channels,
                "saturation": number(law.saturation().mean),
                "diverged": law.diverged(),
                "runs": runs,
            });
            if scenario.landing {
                let t = Touchdowns::of(law, dt);
                controller["touchdown"] = json!({
                    "runs": t.count(),
                    "time": number(t.time.mean), "time_sd": number(t.time.sd),
                    "distance": number(t.distance.mean), "distance_sd": number(t.distance.sd),
                    "vertical_speed": number(t.vertical_speed.mean), "vertical_speed_sd": number(t.vertical_speed.sd),
                });
            }
            controller
        })
        .collect();
    let mut figures = json!({
        "scenario": id.name(),
        "wind": scenario.wind_speed,
        "duration": scenario.duration,
        "seeds": laws.first().map(|l| l.runs.iter().map(|r| r.seed).collect::<Vec<_>>()).unwrap_or_default(),
        "controllers": controllers,
    });
    if scenario.landing {
        // A landing's configured duration is only its limit: `duration` is what the runs flew.
        let flown = mean_sd(laws.iter().flat_map(|l| l.runs.iter().map(|r| r.ticks as f64 * dt)));
        figures["duration"] = number(flown.mean);
        figures["duration_sd"] = number(flown.sd);
        figures["duration_limit"] = number(scenario.duration);
    }
    figures
}
