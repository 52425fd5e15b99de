//! Placement and priority (docs/architecture.md §5): the default graph, the `--placement` and
//! `--priority` overrides and their errors, the argument a child receives, and `apply`, whose
//! read-back is checked against the request: each request is either read back as asked or
//! listed as refused, never both and never neither. These pass with and without privilege.
//!
//! `apply` runs in spawned threads so that the harness threads keep their scheduling; memory
//! locking (process-wide) is not applied here, only its `VmLck` parser is tested.

use runtime::placement::{
    apply, available_cores, config_hz, cpu_model, preempt_mode, preemption_from_uname, vmlck_kb, Environment, Granted, GraphPlacement,
    PlacementError, Priority, Role, RolePlacement,
};

const TWO_CORES: [usize; 2] = [0, 1];

fn rt(core: usize, priority: u8) -> RolePlacement {
    RolePlacement { core: Some(core), priority: Priority::Fifo(priority), lock_memory: true }
}

fn normal(core: Option<usize>) -> RolePlacement {
    RolePlacement { core, priority: Priority::Normal, lock_memory: false }
}

// ---------------------------------------------------------------------------------------------
// Defaults and roles
// ---------------------------------------------------------------------------------------------

#[test]
fn defaults_follow_architecture_4() {
    let graph = GraphPlacement::defaults_for(&TWO_CORES);
    assert_eq!(graph.plant, rt(0, 80));
    assert_eq!(graph.observer, rt(0, 79));
    assert_eq!(graph.controller, rt(0, 78));
    assert_eq!(graph.monitor, normal(Some(1)));
    assert_eq!(graph.supervisor, normal(Some(1)));

    let one_core = GraphPlacement::defaults_for(&[0]);
    assert_eq!(one_core.plant, rt(0, 80));
    assert_eq!(one_core.monitor, normal(Some(0)));
    assert_eq!(one_core.supervisor, normal(Some(0)));

    // This machine's default is the same rule over the cores this process may use.
    let cores = available_cores();
    assert!(!cores.is_empty(), "this process may run on no core at all?");
    let here = GraphPlacement::default();
    assert_eq!(here, GraphPlacement::defaults_for(&cores));
    assert_eq!(here.plant.core, Some(cores[0]));
    assert_eq!(here.monitor.core, Some(*cores.get(1).unwrap_or(&cores[0])));
}

#[test]
fn roles_are_named_and_parsed() {
    let names: Vec<&str> = Role::ALL.iter().map(|role| role.name()).collect();
    assert_eq!(names, ["plant", "observer", "controller", "monitor", "supervisor"]);
    for role in Role::ALL {
        assert_eq!(Role::parse(role.name()), Some(role));
        assert_eq!(Role::parse(&role.name().to_uppercase()), Some(role));
        assert_eq!(role.to_string(), role.name());
    }
    assert_eq!(Role::parse("pilot"), None);
    assert_eq!(Role::parse(""), None);
}

// ---------------------------------------------------------------------------------------------
// Overrides
// ---------------------------------------------------------------------------------------------

#[test]
fn placement_overrides_apply_on_top_of_the_defaults() {
    let mut graph = GraphPlacement::defaults_for(&TWO_CORES);
    graph.with_placement_among("plant=0,observer=1", &TWO_CORES).unwrap();
    assert_eq!(graph.plant.core, Some(0));
    assert_eq!(graph.observer.core, Some(1));
    assert_eq!(graph.controller.core, Some(0), "an unnamed role keeps its placement");
    assert_eq!(graph.observer.priority, Priority::Fifo(79), "placement leaves the priority alone");

    graph.with_placement_among("all=1", &TWO_CORES).unwrap();
    assert!(Role::ALL.iter().all(|&role| graph.get(role).core == Some(1)));

    graph.with_placement_among(" all = 0 , monitor = any ", &TWO_CORES).unwrap();
    assert_eq!(graph.plant.core, Some(0));
    assert_eq!(graph.monitor.core, None);
    assert_eq!(graph.supervisor.core, Some(0));

    // Against this machine's own cores.
    let cores = available_cores();
    let last = *cores.last().unwrap();
    let mut here = GraphPlacement::default();
    here.with_placement(&format!("controller={last},supervisor=any")).unwrap();
    assert_eq!(here.controller.core, Some(last));
    assert_eq!(here.supervisor.core, None);
}

#[test]
fn priority_overrides_apply_on_top_of_the_defaults() {
    let mut graph = GraphPlacement::defaults_for(&TWO_CORES);
    graph.with_priority("plant=90,monitor=10,controller=normal").unwrap();
    assert_eq!(graph.plant.priority, Priority::Fifo(90));
    assert_eq!(graph.observer.priority, Priority::Fifo(79));
    assert_eq!(graph.controller.priority, Priority::Normal);
    assert_eq!(graph.monitor.priority, Priority::Fifo(10));
    assert_eq!(graph.plant.core, Some(0), "priority leaves the placement alone");

    graph.with_priority("lock=off").unwrap();
    assert!(Role::ALL.iter().all(|&role| !graph.get(role).lock_memory));
    graph.with_priority("LOCK=ON").unwrap();
    assert!(Role::PIPELINE.iter().all(|&role| graph.get(role).lock_memory));
    assert!(!graph.monitor.lock_memory && !graph.supervisor.lock_memory, "lock covers the pipeline only");

    graph.with_priority("none").unwrap();
    for role in Role::ALL {
        assert_eq!(*graph.get(role), normal(GraphPlacement::defaults_for(&TWO_CORES).get(role).core), "{role}");
    }

    graph.with_priority("none,plant=80,lock=on").unwrap();
    assert_eq!(graph.plant.priority, Priority::Fifo(80));
    assert_eq!(graph.observer.priority, Priority::Normal);
    assert!(graph.observer.lock_memory);

    graph.with_priority("all=1").unwrap();
    assert!(Role::ALL.iter().all(|&role| graph.get(role).priority == Priority::Fifo(1)));
    graph.with_priority("all=99,all=normal").unwrap();
    assert!(Role::ALL.iter().all(|&role| graph.get(role).priority == Priority::Normal), "later items win");
}

/// The message of `error`, which must name the flag and the item and say what is allowed.
fn message(error: PlacementError, flag: &str, item: &str) -> String {
    let text = error.to_string();
    assert!(text.starts_with(flag), "{text:?} does not start with {flag}");
    assert!(text.contains(&format!("`{item}`")), "{text:?} does not name the item `{item}`");
    text
}

#[test]
fn malformed_placement_specs_name_the_item() {
    let defaults = GraphPlacement::defaults_for(&TWO_CORES);
    let cases = [
        ("pilot=0", "pilot=0", "unknown role `pilot`"),
        ("plant=0,lock=on", "lock=on", "unknown role `lock`"),
        ("plant", "plant", "not a role=core pair"),
        ("plant=", "plant=", "not a role=core pair"),
        ("=0", "=0", "not a role=core pair"),
        ("plant=fast", "plant=fast", "`fast` is neither a core number nor `any`"),
        ("plant=-1", "plant=-1", "neither a core number"),
        ("plant=0,,observer=0", "plant=0,,observer=0", "an item is empty"),
        ("plant=0,", "plant=0,", "an item is empty"),
        ("", "", "the spec is empty"),
    ];
    for (spec, item, problem) in cases {
        let mut graph = defaults.clone();
        let text = message(graph.with_placement_among(spec, &TWO_CORES).unwrap_err(), "--placement", item);
        assert!(text.contains(problem), "{spec:?}: {text:?} does not say {problem:?}");
        assert!(text.contains("expected comma-separated role=core"), "{spec:?}: {text:?} does not say what is allowed");
        assert_eq!(graph, defaults, "{spec:?}: a refused spec changes nothing");
    }

    // A core this machine does not have: the error names it and the cores there are.
    let mut graph = defaults.clone();
    let error = graph.with_placement_among("plant=0,observer=2", &TWO_CORES).unwrap_err();
    assert_eq!(
        error,
        PlacementError::NoSuchCore { flag: "--placement", item: "observer=2".into(), core: 2, available: TWO_CORES.to_vec() }
    );
    let text = message(error, "--placement", "observer=2");
    assert!(text.contains("core 2 is not available on this machine") && text.contains("cores available: 0, 1"), "{text:?}");
    assert_eq!(graph, defaults);

    let cores = available_cores();
    let missing = (0..).find(|core| !cores.contains(core)).unwrap();
    let text =
        message(GraphPlacement::default().with_placement(&format!("all={missing}")).unwrap_err(), "--placement", &format!("all={missing}"));
    let listed = cores.iter().map(usize::to_string).collect::<Vec<_>>().join(", ");
    assert!(text.contains(&format!("cores available: {listed}")), "{text:?}");
}

/// A role given twice, or `all` after a role (or twice), would silently override an earlier
/// item: refused, naming the item. `all` first and then the roles that differ is the way.
#[test]
fn placement_specs_name_each_role_once() {
    let defaults = GraphPlacement::defaults_for(&TWO_CORES);
    let cases = [
        ("plant=0,plant=1", "plant=1", "role `plant` is already placed by `plant=0`"),
        ("plant=0,observer=1,PLANT=any", "PLANT=any", "role `plant` is already placed by `plant=0`"),
        ("monitor=1,all=0", "all=0", "it would override `monitor=1`"),
        ("all=0,all=1", "all=1", "it would override `all=0`"),
        ("all=0,monitor=1,monitor=0", "monitor=0", "role `monitor` is already placed by `monitor=1`"),
    ];
    for (spec, item, problem) in cases {
        let mut graph = defaults.clone();
        let text = message(graph.with_placement_among(spec, &TWO_CORES).unwrap_err(), "--placement", item);
        assert!(text.contains(problem), "{spec:?}: {text:?} does not say {problem:?}");
        assert!(text.contains("each role once and all first"), "{spec:?}: {text:?} does not say what is allowed");
        assert_eq!(graph, defaults, "{spec:?}: a refused spec changes nothing");
    }
    let mut graph = defaults.clone();
    graph.with_placement_among("all=0,monitor=1,supervisor=any", &TWO_CORES).expect("all first, then overrides");
    assert_eq!((graph.plant.core, graph.monitor.core, graph.supervisor.core), (Some(0), Some(1), None));
}

#[test]
fn malformed_priority_specs_name_the_item() {
    let defaults = GraphPlacement::defaults_for(&TWO_CORES);
    let cases = [
        ("plant=0", "plant=0", "priority 0 is outside 1..=99"),
        ("observer=100", "observer=100", "priority 100 is outside 1..=99"),
        ("plant=80,controller=300", "controller=300", "priority 300 is outside 1..=99"),
        ("pilot=80", "pilot=80", "unknown role `pilot`"),
        ("plant=high", "plant=high", "`high` is neither a priority 1..=99 nor normal"),
        ("plant=-5", "plant=-5", "neither a priority"),
        ("lock=maybe", "lock=maybe", "`maybe` is neither on nor off"),
        ("nothing", "nothing", "not a role=priority pair nor `none`"),
        ("plant=80,", "plant=80,", "an item is empty"),
        ("  ", "", "the spec is empty"),
    ];
    for (spec, item, problem) in cases {
        let mut graph = defaults.clone();
        let text = message(graph.with_priority(spec).unwrap_err(), "--priority", item);
        assert!(text.contains(problem), "{spec:?}: {text:?} does not say {problem:?}");
        assert!(text.contains("expected comma-separated role=N"), "{spec:?}: {text:?} does not say what is allowed");
        assert_eq!(graph, defaults, "{spec:?}: a refused spec changes nothing");
    }
}

// ---------------------------------------------------------------------------------------------
// What the supervisor hands a child
// ---------------------------------------------------------------------------------------------

#[test]
fn a_role_placement_round_trips_through_its_argument() {
    let graph = GraphPlacement::defaults_for(&TWO_CORES);
    assert_eq!(graph.plant.to_arg(), "core=0,priority=fifo:80,lock=on");
    assert_eq!(graph.monitor.to_arg(), "core=1,priority=normal,lock=off");

    let variants = [
        graph.plant,
        graph.controller,
        graph.monitor,
        normal(None),
        RolePlacement { core: None, priority: Priority::Fifo(1), lock_memory: false },
        RolePlacement { core: Some(63), priority: Priority::Fifo(99), lock_memory: true },
        RolePlacement { core: Some(5), priority: Priority::Normal, lock_memory: true },
    ];
    for placement in variants {
        let arg = placement.to_arg();
        assert_eq!(RolePlacement::from_arg(&arg), Ok(placement), "{arg}");
        assert_eq!(placement.to_string(), arg);
    }
    // Order does not matter; a core the reader cannot use is still read (apply reports it).
    assert_eq!(RolePlacement::from_arg("lock=off,priority=normal,core=any"), Ok(normal(None)));
    assert_eq!(RolePlacement::from_arg("core=512,priority=fifo:80,lock=on"), Ok(rt(512, 80)));

    let bad = [
        ("core=0,priority=fifo:80", "core=0,priority=fifo:80", "a key is missing"),
        ("core=0,core=1,priority=normal,lock=on", "core=1", "`core` is given twice"),
        ("core=0,priority=fifo:0,lock=on", "priority=fifo:0", "neither fifo:N with N in 1..=99"),
        ("core=0,priority=80,lock=on", "priority=80", "neither fifo:N"),
        ("core=zero,priority=normal,lock=on", "core=zero", "neither a core number"),
        ("core=0,priority=normal,lock=yes", "lock=yes", "neither on nor off"),
        ("core=0,priority=normal,lock=on,nice=5", "nice=5", "unknown key `nice`"),
        ("garbage", "garbage", "not a key=value pair"),
    ];
    for (arg, item, problem) in bad {
        let text = message(RolePlacement::from_arg(arg).unwrap_err(), "role placement argument", item);
        assert!(text.contains(problem), "{arg:?}: {text:?} does not say {problem:?}");
        assert!(text.contains("expected core=<N|any>"), "{text:?}");
    }
}

#[test]
fn spec_strings_rebuild_the_graph() {
    let mut graph = GraphPlacement::defaults_for(&TWO_CORES);
    graph.with_placement_among("observer=1,supervisor=any", &TWO_CORES).unwrap();
    graph.with_priority("controller=normal,monitor=5,lock=off").unwrap();
    let (placement, priority) = graph.to_spec_strings();
    assert_eq!(placement, "plant=0,observer=1,controller=0,monitor=1,supervisor=any");
    assert_eq!(priority, "plant=80,observer=79,controller=normal,monitor=5,supervisor=normal,lock=off");

    let mut rebuilt = GraphPlacement::defaults_for(&[1, 0]);
    rebuilt.with_placement_among(&placement, &TWO_CORES).unwrap();
    rebuilt.with_priority(&priority).unwrap();
    assert_eq!(rebuilt, graph);

    let json = serde_json::to_string(&graph).unwrap();
    assert_eq!(serde_json::from_str::<GraphPlacement>(&json).unwrap(), graph);
}

// ---------------------------------------------------------------------------------------------
// apply: read back, and consistent with the request or refused
// ---------------------------------------------------------------------------------------------

/// Apply each request in order on a fresh thread (the harness threads keep their scheduling).
fn apply_in_thread(requests: Vec<RolePlacement>) -> Vec<Granted> {
    std::thread::spawn(move || requests.iter().map(apply).collect()).join().expect("apply panicked")
}

fn refusals<'a>(granted: &'a Granted, prefix: &str) -> Vec<&'a String> {
    granted.refused.iter().filter(|line| line.starts_with(prefix)).collect()
}

/// Every request is either read back as asked or refused with a reason, never both.
fn check_consistent(granted: &Granted, allowed_cores: &[usize]) {
    let asked = granted.requested;
    let context = serde_json::to_string(granted).unwrap();

    let (pinned, pin_prefix) = match asked.core {
        Some(core) => (granted.cores == [core], format!("pin to core {core}")),
        // Unpinned: at least every core the thread had before (the kernel may allow more).
        None => (allowed_cores.iter().all(|core| granted.cores.contains(core)), "allow every core".to_string()),
    };
    assert_eq!(pinned, refusals(granted, &pin_prefix).is_empty(), "affinity: {context}");
    assert!(!granted.cores.is_empty(), "a thread runs somewhere: {context}");

    let (policy, priority, prefix) = match asked.priority {
        Priority::Fifo(n) => ("SCHED_FIFO", i32::from(n), "SCHED_FIFO"),
        Priority::Normal => ("SCHED_OTHER", 0, "SCHED_OTHER"),
    };
    let scheduled = granted.policy == policy && granted.priority == priority;
    assert_eq!(scheduled, refusals(granted, prefix).is_empty(), "policy: {context}");

    // A real-time thread gets no slack at all from the kernel; any other thread the 1 ns asked.
    let slack_ok = granted.timer_slack_ns <= 1;
    assert_eq!(slack_ok, refusals(granted, "timer slack").is_empty(), "timer slack: {context}");
    if granted.policy == "SCHED_OTHER" && slack_ok {
        assert_eq!(granted.timer_slack_ns, 1, "{context}");
    }

    assert!(!asked.lock_memory);
    assert_eq!(granted.mlockall_result, None, "mlockall was not asked: {context}");
    assert_eq!(granted.memory_locked, granted.locked_kb > 0, "{context}");
    assert!(granted.refused.iter().all(|line| !line.trim().is_empty()));
}

#[test]
fn apply_pins_and_prioritises_then_reads_back() {
    let allowed = available_cores();
    let core = allowed[0];
    let fifo = RolePlacement { core: Some(core), priority: Priority::Fifo(10), lock_memory: false };
    let back = RolePlacement { core: None, priority: Priority::Normal, lock_memory: false };
    let granted = apply_in_thread(vec![fifo, back]);
    println!("fifo: {}\nnormal: {}", serde_json::to_string(&granted[0]).unwrap(), serde_json::to_string(&granted[1]).unwrap());

    assert_eq!(granted[0].requested, fifo);
    check_consistent(&granted[0], &allowed);
    assert_eq!(granted[1].requested, back);
    check_consistent(&granted[1], &allowed);

    let json = serde_json::to_string(&granted[0]).unwrap();
    assert_eq!(serde_json::from_str::<Granted>(&json).unwrap(), granted[0]);
}

#[test]
fn apply_lists_what_cannot_be_granted_and_runs_on() {
    let allowed = available_cores();
    // A core the kernel does not know (one the process may not use can still exist and be granted).
    // SAFETY: sysconf takes a name only.
    let missing = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) }.max(1) as usize;
    let requests = vec![
        RolePlacement { core: Some(missing), priority: Priority::Fifo(0), lock_memory: false },
        RolePlacement { core: Some(4096), priority: Priority::Fifo(100), lock_memory: false },
    ];
    let granted = apply_in_thread(requests);

    for g in &granted {
        let context = serde_json::to_string(g).unwrap();
        assert!(!g.is_complete(), "{context}");
        assert_eq!(g.cores, allowed, "the thread keeps its cores: {context}");
        assert_eq!(g.policy, "SCHED_OTHER", "the thread keeps its policy: {context}");
        assert!(g.refused[0].starts_with("pin to core "), "{context}");
        assert!(g.refused[1].starts_with("SCHED_FIFO priority "), "{context}");
        check_consistent(g, &allowed);
    }
    assert!(granted[0].refused[0].contains(&format!("pin to core {missing}: ")), "{:?}", granted[0].refused);
    assert!(granted[1].refused[0].contains("beyond the 1024 cores"), "{:?}", granted[1].refused);
    assert!(granted[1].refused[1].contains("100 is outside 1..=99"), "{:?}", granted[1].refused);
}

#[test]
fn vmlck_is_read_from_proc_status() {
    let status = "Name:\tplant\nVmPeak:\t  123456 kB\nVmLck:\t    2048 kB\nVmPin:\t       0 kB\n";
    assert_eq!(vmlck_kb(status), Some(2048));
    assert_eq!(vmlck_kb("VmLck:\t       0 kB\n"), Some(0));
    assert_eq!(vmlck_kb("Name:\tplant\nVmPin:\t 0 kB\n"), None);
    assert_eq!(vmlck_kb("VmLck:\t lots kB\n"), None);
    let own = std::fs::read_to_string("/proc/self/status").unwrap();
    assert!(vmlck_kb(&own).is_some(), "no VmLck line in this process's status");
}

// ---------------------------------------------------------------------------------------------
// Environment
// ---------------------------------------------------------------------------------------------

#[test]
fn platform_text_is_parsed() {
    assert_eq!(preempt_mode("none voluntary (full) lazy\n").as_deref(), Some("full (dynamic)"));
    assert_eq!(preempt_mode("(none) voluntary full").as_deref(), Some("none (dynamic)"));
    assert_eq!(preempt_mode("none voluntary full"), None);
    assert_eq!(preemption_from_uname("#1 SMP PREEMPT_DYNAMIC @0").as_deref(), Some("PREEMPT_DYNAMIC"));
    assert_eq!(preemption_from_uname("#1 SMP PREEMPT_RT Thu Jan 1").as_deref(), Some("PREEMPT_RT"));
    assert_eq!(preemption_from_uname("#5 SMP PREEMPT Mon").as_deref(), Some("PREEMPT"));
    assert_eq!(preemption_from_uname("#1 SMP Debian 6.1.0"), None);
    let cpuinfo = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\nflags\t: fpu\n";
    assert_eq!(cpu_model(cpuinfo).as_deref(), Some("AMD EPYC"));
    assert_eq!(cpu_model("processor\t: 0\n"), None);
    assert_eq!(config_hz("# CONFIG_HZ_100 is not set\nCONFIG_HZ_250=y\nCONFIG_HZ=250\n").as_deref(), Some("250"));
    assert_eq!(config_hz("CONFIG_HZ_250=y\n"), None);
}

#[test]
fn environment_is_captured() {
    let env = Environment::capture();
    println!("{}", serde_json::to_string_pretty(&env).unwrap());
    assert!(!env.kernel.is_empty() && env.kernel != "unknown", "{env:?}");
    assert!(env.cores >= 1, "{env:?}");
    assert!(env.cores >= available_cores().len(), "{env:?}");
    for value in [
        &env.preemption,
        &env.cpu_model,
        &env.governor,
        &env.cpuidle_driver,
        &env.isolated_cores,
        &env.sched_rt_runtime_us,
        &env.hz,
        &env.timer_slack_ns,
    ] {
        assert!(!value.trim().is_empty(), "an empty value instead of \"unknown\": {env:?}");
    }
    let json = serde_json::to_string(&env).unwrap();
    assert_eq!(serde_json::from_str::<Environment>(&json).unwrap(), env);
}
