//! The text report of a flight, rendered from its `report.json` (so that the two never
//! disagree).

use serde_json::Value;

fn us(ns: &Value) -> String {
    ns.as_f64().map_or("—".into(), |v| format!("{:.1}", v / 1000.0))
}

pub fn render(report: &Value) -> String {
    let mut out = String::new();
    let plant = &report["plant"];
    let monitor = &report["monitor"];
    out += &format!(
        "\nFlight {}: {} with {}, W20 = {} m/s, seed {}, {} mode\n",
        report["run_id"].as_str().unwrap_or("?"),
        report["scenario"].as_str().unwrap_or("?"),
        report["controller"].as_str().unwrap_or("?"),
        report["wind"],
        report["seed"],
        report["mode"].as_str().unwrap_or("?")
    );
    out += &format!("ticks flown: {}", plant["ticks"]);
    if plant["stopped_early"] == true {
        out += "  (the clock was stopped early)";
    }
    if report["interrupted"] == true {
        out += "  (interrupted by a signal)";
    }
    out += "\n";
    if let Some(placement) = report["placement"].as_object() {
        out += "placement and priority as granted (read back):\n";
        for (role, granted) in placement {
            out += &format!(
                "  {:<11} cores {}, {} {}, memory locked {}, timer slack {} ns",
                role,
                granted["cores"].as_array().map(|c| c.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",")).unwrap_or_default(),
                granted["policy"].as_str().unwrap_or("?"),
                granted["priority"],
                granted["memory_locked"],
                granted["timer_slack_ns"]
            );
            for refusal in granted["refused"].as_array().into_iter().flatten() {
                out += &format!("; REFUSED {}", refusal.as_str().unwrap_or("?"));
            }
            out += "\n";
        }
    }
    if let Some(env) = report["environment"].as_object() {
        out += &format!(
            "environment: kernel {}, preemption {}, {} ({} cores), governor {}, idle driver {}, isolated cores {}, sched_rt_runtime_us {}\n",
            env["kernel"].as_str().unwrap_or("?"),
            env["preemption"].as_str().unwrap_or("?"),
            env["cpu_model"].as_str().unwrap_or("?"),
            env["cores"],
            env["governor"].as_str().unwrap_or("?"),
            env["cpuidle_driver"].as_str().unwrap_or("?"),
            env["isolated_cores"].as_str().unwrap_or("?"),
            env["sched_rt_runtime_us"].as_str().unwrap_or("?"),
        );
    }
    if let Some(d) = plant["divergence"].as_object() {
        out += &format!("DIVERGED at tick {} (t = {} s): {}\n", d["tick"], d["time"], d["cause"].as_str().unwrap_or("?"));
    }
    for death in report["deaths"].as_array().into_iter().flatten() {
        out += &format!(
            "PROCESS LOST: {} at tick {} ({})\n",
            death["role"].as_str().unwrap_or("?"),
            death["tick"],
            death["status"].as_str().unwrap_or("?")
        );
    }
    for swap in plant["swaps"].as_array().into_iter().flatten() {
        out += &format!(
            "swap at tick {} to generation {}: {}; {} consecutive on-time shadow commands, largest command difference over the window {:.4} N\n",
            swap["tick"],
            swap["generation"],
            swap["outcome"].as_str().unwrap_or("?"),
            swap["consecutive_shadow_commands"],
            swap["max_command_difference"].as_f64().unwrap_or(f64::NAN)
        );
        if let (Some(tick), Some(misses)) = (swap["tick"].as_u64(), monitor["miss_ticks"].as_array()) {
            let near: Vec<u64> = misses.iter().filter_map(|t| t.as_u64()).filter(|t| t.abs_diff(tick) <= 100).collect();
            out += &format!("  misses within 100 ticks of it: {near:?}\n");
        }
    }
    let same = |a: &Value, b: &Value| if a == b { "equal" } else { "DIFFERENT" };
    out += &format!(
        "truth digest:   plant {}  monitor {}  ({})\ncommand digest: plant {}  monitor {}  ({})\n",
        plant["truth_digest"].as_str().unwrap_or("—"),
        monitor["truth_digest"].as_str().unwrap_or("—"),
        same(&plant["truth_digest"], &monitor["truth_digest"]),
        plant["command_digest"].as_str().unwrap_or("—"),
        monitor["command_digest"].as_str().unwrap_or("—"),
        same(&plant["command_digest"], &monitor["command_digest"]),
    );
    out += &format!(
        "misses: {} (platform {}, runtime {}); refused commands {} (non-finite {}, inactive generation {}, wrong tick {})\n",
        plant["misses"],
        plant["platform_misses"],
        plant["runtime_misses"],
        plant["refused"]["total"],
        plant["refused"]["non_finite"],
        plant["refused"]["inactive_generation"],
        plant["refused"]["wrong_tick"]
    );
    out += "processes:";
    for (name, key) in [("plant", "plant"), ("observer", "observer"), ("controller", "controller_process"), ("shadow", "shadow_process"), ("monitor", "monitor")] {
        if !report[key].is_null() {
            out += &format!("  {name} pid {}", report[key]["pid"]);
        }
    }
    out += &format!("  supervisor pid {}\n", report["supervisor_pid"]);
    out += "inputs not of the expected tick (gaps / duplicates / stale):";
    for (name, key) in [("plant", "plant"), ("observer", "observer"), ("controller", "controller_process")] {
        let r = &report[key];
        out += &format!("  {name} {}/{}/{}", r["gaps"], r["duplicates"], r["stale"]);
    }
    out += "\n";
    if let Some(dropped) = monitor["dropped"].as_array() {
        out += &format!(
            "monitor samples dropped: sensors {}, truth {}, estimate {}, command {}\n",
            dropped[0], dropped[1], dropped[2], dropped[3]
        );
    }
    if let Some(ledger) = monitor["ledger"].as_array() {
        out += &format!("\n{:<30}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n", "deadline ledger (µs)", "count", "p50", "p99", "p99.9", "p99.99", "max");
        for entry in ledger {
            let (name, p) = (&entry[0], &entry[1]);
            out += &format!(
                "  {:<28}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n",
                name.as_str().unwrap_or("?"),
                p["count"],
                us(&p["p50"]),
                us(&p["p99"]),
                us(&p["p999"]),
                us(&p["p9999"]),
                us(&p["max"])
            );
        }
        out += "  (lockstep has no clock: wake-up lateness is not recorded there)\n";
    }
    if let (Some(rms), Some(max)) = (monitor["tracking_rms"].as_array(), monitor["tracking_max"].as_array()) {
        out += &format!("\n{:<16}{:>12}{:>12}\n", "tracking (SPEC 8)", "E_RMS", "E_MAX");
        for (r, m) in rms.iter().zip(max) {
            out += &format!("  {:<14}{:>12.6}{:>12.6}\n", r[0].as_str().unwrap_or("?"), r[1].as_f64().unwrap_or(f64::NAN), m[1].as_f64().unwrap_or(f64::NAN));
        }
        out += &format!("  rotor saturation {:.2}%\n", 100.0 * monitor["saturation"].as_f64().unwrap_or(0.0));
    }
    out
}
