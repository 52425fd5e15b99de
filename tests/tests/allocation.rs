//! The per-tick code of every role allocates nothing (the real-time path rule): a counting
//! global allocator watches the plant, observer and controller steps of every law over flight
//! ticks, including the land scenario, whose descent makes the Dryden filters recompute their
//! coefficients as the altitude changes.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use controller::LawKind;
use graph::inprocess::Loop;
use graph::Config;

struct CountingAllocator;

// Only the thread under test counts: the test harness's own threads allocate now and then
// (timers, output capture), and a global flag once charged those to the flight (CI, s3+).
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

fn counting() -> bool {
    // `try_with`: during thread teardown the slot may be gone; nothing to count then.
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

fn set_counting(on: bool) {
    COUNTING.with(|c| c.set(on));
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Count allocations over `ticks` ticks of `Loop::step` (plant sample, observer update,
/// controller step, plant apply): the per-tick work of the three roles, the code `kestrel sim`
/// flies.
fn allocations_per_run(scenario: &str, law: LawKind, ticks: u64) -> u64 {
    let mut config = Config::default();
    config.scenario.name = scenario.into();
    config.scenario.wind = Some(20.0);
    let mut flight = Loop::new(&config, law).expect("scenario builds");
    ALLOCATIONS.store(0, Ordering::SeqCst);
    set_counting(true);
    for _ in 0..ticks {
        flight.step(|_| true).expect("wind model");
    }
    set_counting(false);
    ALLOCATIONS.load(Ordering::SeqCst)
}

#[test]
fn per_tick_code_of_every_role_allocates_nothing() {
    // One test function: the counter is global, so the cases must not run concurrently.
    for law in LawKind::ALL {
        assert_eq!(allocations_per_run("s1", law, 5_000), 0, "s1 with {}", law.name());
        assert_eq!(allocations_per_run("s3+", law, 5_000), 0, "s3+ (sensor noise) with {}", law.name());
        // 25 s of land: hover, then the descent through many Dryden coefficient updates.
        assert_eq!(allocations_per_run("land", law, 25_000), 0, "land with {}", law.name());
    }
    // The counter itself works: a Vec allocates.
    set_counting(true);
    let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
    set_counting(false);
    drop(v);
    assert!(ALLOCATIONS.load(Ordering::SeqCst) > 0, "the counting allocator must see an allocation");
}
