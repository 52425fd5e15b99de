//! Per-tick compute of the observer, the controller and one whole in-process tick (issue 3's
//! performance targets: a whole tick under 1.5 µs).

use controller::LawKind;
use criterion::{criterion_group, criterion_main, Criterion};
use graph::inprocess::Loop;
use graph::Config;

fn s1_config() -> Config {
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config
}

fn bench_tick(c: &mut Criterion) {
    let config = s1_config();
    let mut flight = Loop::new(&config, LawKind::Dsmndobc).expect("s1 builds");
    // Warm the loop up so that every state is a flight state, not the initial hover.
    for _ in 0..1000 {
        flight.step(|_| true).expect("wind");
    }
    let mut sample = None;
    flight
        .step(|t| {
            sample = Some((*t.sample, *t.estimate));
            true
        })
        .expect("wind");
    let (sample, estimate) = sample.expect("a tick");
    let observer = flight.observer.clone();

    c.bench_function("observer step (4 channels)", |b| {
        let mut observer = observer.clone();
        b.iter(|| observer.update(std::hint::black_box(&sample.measured), &sample.applied_thrusts))
    });
    for law in LawKind::ALL {
        let Loop { controller: law_controller, .. } = Loop::new(&config, law).expect("s1 builds");
        let mut law_controller = law_controller;
        c.bench_function(&format!("controller step ({})", law.name()), |b| {
            b.iter(|| law_controller.step(sample.time, std::hint::black_box(&sample.measured), &estimate))
        });
    }
    c.bench_function("whole in-process tick (plant + observer + dsmndobc)", |b| {
        b.iter(|| {
            flight
                .step(|t| {
                    std::hint::black_box(t);
                    true
                })
                .expect("wind")
        })
    });
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
