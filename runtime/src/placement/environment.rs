//! Probing the platform a report was measured on ([`Environment`]): kernel, preemption model,
//! CPU, governor, tick rate and the like.

use serde::{Deserialize, Serialize};

use super::apply::available_cores;

/// The platform facts a latency report depends on (docs/architecture.md §5, 8). A value that cannot be
/// read is "unknown", never an error.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Environment {
    /// `uname -r`.
    pub kernel: String,
    /// The preemption model: the current mode from `/sys/kernel/debug/sched/preempt` (e.g.
    /// "none (dynamic)"), else PREEMPT_RT, PREEMPT_DYNAMIC or PREEMPT from `uname -v`.
    pub preemption: String,
    /// `model name` of `/proc/cpuinfo`.
    pub cpu_model: String,
    /// cpufreq governor of cpu0 (virtual machines often have none: "unknown").
    pub governor: String,
    /// `/sys/devices/system/cpu/cpuidle/current_driver`.
    pub cpuidle_driver: String,
    /// `/sys/devices/system/cpu/isolated`; "none" when the kernel isolates no core.
    pub isolated_cores: String,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (950000: real-time threads lose 50 ms a second).
    pub sched_rt_runtime_us: String,
    /// Cores online (`sysconf(_SC_NPROCESSORS_ONLN)`).
    pub cores: usize,
    /// The kernel's tick rate, `CONFIG_HZ` of `/boot/config-<release>` or `/proc/config.gz`
    /// (250 on the development machines: a jiffy is 4 ms, which is what iceoryx2's timed waits
    /// round to).
    #[serde(default = "unknown")]
    pub hz: String,
    /// The timer slack of the capturing thread, ns (`PR_GET_TIMERSLACK`): what a process under
    /// the normal scheduler gets unless it asks (50000 by default). The roles ask for 1 ns
    /// ([`apply`]); their [`Granted::timer_slack_ns`] says what they got.
    #[serde(default = "unknown")]
    pub timer_slack_ns: String,
}

fn unknown() -> String {
    UNKNOWN.into()
}

const UNKNOWN: &str = "unknown";

impl Environment {
    /// Every value "unknown": a platform nobody recorded (a run rebuilt from its flight log).
    pub fn unknown() -> Environment {
        let unknown = || "unknown".to_string();
        Environment {
            kernel: unknown(),
            preemption: unknown(),
            cpu_model: unknown(),
            governor: unknown(),
            cpuidle_driver: unknown(),
            isolated_cores: unknown(),
            sched_rt_runtime_us: unknown(),
            cores: 0,
            hz: unknown(),
            timer_slack_ns: unknown(),
        }
    }

    /// Read every value now.
    pub fn capture() -> Environment {
        let (release, version) = uname();
        let preemption = read_trimmed("/sys/kernel/debug/sched/preempt")
            .and_then(|text| preempt_mode(&text))
            .or_else(|| version.as_deref().and_then(preemption_from_uname))
            .unwrap_or_else(|| UNKNOWN.into());
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|text| cpu_model(&text));
        // SAFETY: sysconf takes a name only.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
        Environment {
            kernel: release.clone().unwrap_or_else(|| UNKNOWN.into()),
            preemption,
            cpu_model: cpu_model.unwrap_or_else(|| UNKNOWN.into()),
            governor: known(read_trimmed("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")),
            cpuidle_driver: known(read_trimmed("/sys/devices/system/cpu/cpuidle/current_driver")),
            isolated_cores: match std::fs::read_to_string("/sys/devices/system/cpu/isolated") {
                Ok(text) if text.trim().is_empty() => "none".into(),
                Ok(text) => text.trim().to_string(),
                Err(_) => UNKNOWN.into(),
            },
            sched_rt_runtime_us: known(read_trimmed("/proc/sys/kernel/sched_rt_runtime_us")),
            cores: if online >= 1 { online as usize } else { available_cores().len().max(1) },
            hz: release.as_deref().and_then(kernel_hz).unwrap_or_else(|| UNKNOWN.into()),
            // SAFETY: PR_GET_TIMERSLACK takes no argument and returns the calling thread's slack.
            timer_slack_ns: match unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) } {
                slack if slack >= 0 => slack.to_string(),
                _ => UNKNOWN.into(),
            },
        }
    }
}

/// `CONFIG_HZ` of the running kernel (`release` is `uname -r`): from `/boot/config-<release>`,
/// else from `/proc/config.gz`; `None` if neither is readable.
fn kernel_hz(release: &str) -> Option<String> {
    let text = std::fs::read_to_string(format!("/boot/config-{release}")).ok().or_else(|| {
        use std::io::Read;
        let file = std::fs::File::open("/proc/config.gz").ok()?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(file).read_to_string(&mut text).ok()?;
        Some(text)
    })?;
    config_hz(&text)
}

/// The `CONFIG_HZ=` value of a kernel configuration text.
pub fn config_hz(kernel_config: &str) -> Option<String> {
    kernel_config.lines().find_map(|line| line.strip_prefix("CONFIG_HZ=")).map(|hz| hz.trim().to_string())
}

fn known(value: Option<String>) -> String {
    value.unwrap_or_else(|| UNKNOWN.into())
}

/// A file's trimmed text, `None` if unreadable or empty.
fn read_trimmed(path: &str) -> Option<String> {
    let text = std::fs::read_to_string(path).ok()?;
    let text = text.trim();
    (!text.is_empty()).then(|| text.to_string())
}

/// `uname -r` and `uname -v`.
fn uname() -> (Option<String>, Option<String>) {
    // SAFETY: an all-zero utsname is valid; uname fills it with NUL-terminated strings.
    let mut names: libc::utsname = unsafe { std::mem::zeroed() };
    if unsafe { libc::uname(&mut names) } != 0 {
        return (None, None);
    }
    let field = |chars: &[libc::c_char]| {
        let bytes: Vec<u8> = chars.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
        let text = String::from_utf8_lossy(&bytes).trim().to_string();
        (!text.is_empty()).then_some(text)
    };
    (field(&names.release), field(&names.version))
}

/// The current mode of `/sys/kernel/debug/sched/preempt` ("none voluntary (full) lazy" →
/// "full (dynamic)").
pub fn preempt_mode(text: &str) -> Option<String> {
    let start = text.find('(')?;
    let end = start + text[start..].find(')')?;
    let mode = text[start + 1..end].trim();
    (!mode.is_empty()).then(|| format!("{mode} (dynamic)"))
}

/// The preemption model named in `uname -v` (e.g. "#1 SMP PREEMPT_DYNAMIC ..."), if any.
pub fn preemption_from_uname(version: &str) -> Option<String> {
    let words: Vec<&str> = version.split_whitespace().collect();
    ["PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT"].into_iter().find(|model| words.contains(model)).map(str::to_string)
}

/// `model name` of a `/proc/cpuinfo` text.
pub fn cpu_model(cpuinfo: &str) -> Option<String> {
    cpuinfo.lines().find_map(|line| {
        let (key, value) = line.split_once(':')?;
        (key.trim() == "model name" && !value.trim().is_empty()).then(|| value.trim().to_string())
    })
}
