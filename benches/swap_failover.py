#!/usr/bin/env python3
"""Swap and failover timing (issue 5's benchmark; docs/architecture.md §7), on the real process graph.

  python3 benches/swap_failover.py [--trials 20] [--kestrel target/release/kestrel]

Swap: one realtime flight, `kestrel swap --to dsmndobc` requested `trials` times in a row from
a second process; each request's time to its switch tick is what `kestrel swap` reports (from
the request leaving to the plant's acknowledgement of the switch reaching it).
Failover: one realtime flight with `--standby dsmndobc --restart`; the active controller is
SIGKILLed `trials` times, one second apart; each time the replacement comes back as the
standby. Death to first applied standby command is the failover tick minus the tick the
supervisor saw the death at (it polls every 200 us), in ticks of 1 ms.

Nothing is asserted: it prints p50 and max, and every trial, so that no outlier is hidden.
"""
import argparse
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time


def start_flight(kestrel, run_dir, duration, extra):
    flight = subprocess.Popen(
        [kestrel, "fly", "--mode", "realtime", "--duration", str(duration), "--run-dir", run_dir, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    first = flight.stdout.readline()
    match = re.match(r"run (\S+):", first)
    if not match:
        sys.exit(f"kestrel fly did not print its run id: {first!r}")
    return flight, match.group(1)


def finish(flight, run_dir, run_id):
    flight.stdout.read()
    flight.wait()
    with open(os.path.join(run_dir, run_id, "report.json")) as f:
        report = json.load(f)
    # The figures are printed from the report; the run directory (hundreds of MB of logs) goes.
    shutil.rmtree(run_dir, ignore_errors=True)
    return report


def controller_pid(run_id, generation):
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                args = f.read().decode(errors="replace").split("\0")
        except OSError:
            continue
        pairs = list(zip(args, args[1:]))
        if ("role", "controller") in pairs and ("--run-id", run_id) in pairs and ("--generation", str(generation)) in pairs:
            return int(pid)
    return None


def summary(name, unit, values):
    ordered = sorted(values)
    print(f"{name}: n = {len(values)}, p50 = {statistics.median(ordered):.1f} {unit}, max = {ordered[-1]:.1f} {unit}")
    print(f"  every trial: {', '.join(f'{v:.1f}' for v in values)}")


def bench_swaps(kestrel, trials):
    run_dir = tempfile.mkdtemp(prefix="kestrel-bench-swap-")
    flight, run_id = start_flight(kestrel, run_dir, 2.0 + trials * 0.6, [])
    time.sleep(1.0)
    times = []
    for trial in range(trials):
        done = subprocess.run([kestrel, "swap", "--run", run_id, "--to", "dsmndobc"], capture_output=True, text=True)
        match = re.search(r"active from tick (\d+) \(([\d.]+) ms after the request\)", done.stdout)
        if done.returncode != 0 or not match:
            print(f"  trial {trial}: not swapped: {done.stderr.strip() or done.stdout.strip()}")
            continue
        times.append(float(match.group(2)))
    report = finish(flight, run_dir, run_id)
    near = [e.get("misses_within_100_ticks", []) for e in report["events"] if e["kind"] == "swap"]
    summary("kestrel swap to the switch tick", "ms", times)
    print(f"  misses within 100 ticks of a switch: {sum(len(n) for n in near)} over {len(near)} swaps; "
          f"flight misses {report['plant']['misses']} (runtime {report['plant']['runtime_misses']})")


def bench_failovers(kestrel, trials):
    run_dir = tempfile.mkdtemp(prefix="kestrel-bench-failover-")
    flight, run_id = start_flight(kestrel, run_dir, 2.0 + trials * 1.0, ["--standby", "dsmndobc", "--restart"])
    time.sleep(1.0)
    # Generation 1 is active, 2 the standby; each failover makes the standby active and brings
    # the next generation up as the standby.
    for active in range(1, trials + 1):
        deadline = time.time() + 5
        pid = None
        while pid is None and time.time() < deadline:
            pid = controller_pid(run_id, active)
            time.sleep(0.01)
        if pid is None:
            print(f"  generation {active} never ran")
            break
        # The standby must be up before the next death, or there is nothing to fail over to.
        while controller_pid(run_id, active + 1) is None and time.time() < deadline:
            time.sleep(0.01)
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)
    report = finish(flight, run_dir, run_id)
    deaths = {d["generation"]: d["tick"] for d in report["deaths"] if d.get("generation")}
    failovers = [e for e in report["events"] if e["kind"] == "failover"]
    ticks = [e["tick"] - deaths[e["previous_generation"]] for e in failovers if e["previous_generation"] in deaths]
    summary("death of the active controller to the first applied standby command", "ticks (ms)", ticks)
    print(f"  failovers {len(failovers)} of {trials} deaths; within 3 ticks: {sum(t <= 3 for t in ticks)}; "
          f"safe command ticks {report['plant']['safe_command_ticks']}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--kestrel", default="target/release/kestrel")
    args = parser.parse_args()
    if not os.access(args.kestrel, os.X_OK):
        sys.exit(f"--kestrel {args.kestrel}: not an executable (build with cargo build --release)")
    bench_swaps(args.kestrel, args.trials)
    bench_failovers(args.kestrel, args.trials)


if __name__ == "__main__":
    main()
