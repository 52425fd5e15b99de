//! The deadline ledger (docs/architecture.md, "Timing and the deadline ledger"): per tick, the
//! plant's wake-up lateness, each hop's latency (publish to receive), each stage's execution
//! time, end to end (the plant's publish of sensors[k] to its receive of command[k]), the age
//! of the data a command was built from, and the monitor's own lag. Each is kept in an HDR
//! histogram (nanoseconds, 3 significant digits, never trimmed) and summarised as p50, p99,
//! p99.9, p99.99 and max with its count; the histograms go to a file in HdrHistogram's interval
//! log format, which its own tools read.

use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Duration;

use base64::Engine;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, IntervalLogWriterBuilder, LogEntry, Tag};
use hdrhistogram::serialization::{Deserializer, V2DeflateSerializer};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// A distribution of the ledger, in report order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The plant's wake-up: actual wake minus the scheduled tick time.
    PlantWakeLateness,
    /// sensors[k] published by the plant to received by the observer.
    HopPlantToObserver,
    /// estimate[k] published by the observer to received by the controller.
    HopObserverToController,
    /// command[k] published by the controller to received by the plant.
    HopControllerToPlant,
    /// The plant's wake-up to its publish of sensors[k].
    StagePlant,
    /// The observer's receive to its publish.
    StageObserver,
    /// The controller's receive to its publish.
    StageController,
    /// The plant's publish of sensors[k] to its receive of command[k].
    EndToEnd,
    /// The plant's wake-up to its receive of command[k]: how old the sensors were.
    DataAge,
    /// sensors[k] published to the monitor's finishing of tick k.
    MonitorLag,
    /// The time within the tick's chain — its scheduled wake-up to the active command's
    /// publish — that the host held the plant's core: the host-noise probe's gaps less the
    /// pipeline's own running ([`crate::host_noise`]). Recorded where the probe runs, for the
    /// ticks in which the host took the core: its count is the number of such ticks.
    HostNoise,
}

impl Stage {
    /// Every distribution, in report order.
    pub const ALL: [Stage; 11] = [
        Stage::PlantWakeLateness,
        Stage::HopPlantToObserver,
        Stage::HopObserverToController,
        Stage::HopControllerToPlant,
        Stage::StagePlant,
        Stage::StageObserver,
        Stage::StageController,
        Stage::EndToEnd,
        Stage::DataAge,
        Stage::MonitorLag,
        Stage::HostNoise,
    ];

    /// How many distributions there are.
    pub const COUNT: usize = Stage::ALL.len();

    /// The name in reports, logs and histogram tags: `plant_wake_lateness`, ...
    pub fn name(self) -> &'static str {
        match self {
            Stage::PlantWakeLateness => "plant_wake_lateness",
            Stage::HopPlantToObserver => "hop_plant_to_observer",
            Stage::HopObserverToController => "hop_observer_to_controller",
            Stage::HopControllerToPlant => "hop_controller_to_plant",
            Stage::StagePlant => "stage_plant",
            Stage::StageObserver => "stage_observer",
            Stage::StageController => "stage_controller",
            Stage::EndToEnd => "end_to_end",
            Stage::DataAge => "data_age",
            Stage::MonitorLag => "monitor_lag",
            Stage::HostNoise => "host_noise",
        }
    }

    /// The distribution named `name`.
    pub fn parse(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Its index in [`Stage::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The largest value a histogram holds, ns (100 s); larger values saturate there.
pub const HISTOGRAM_MAX_NS: u64 = 100_000_000_000;

/// A histogram of the ledger's bounds and precision: 1 ns to 100 s at 3 significant digits,
/// allocated once; recording never allocates.
pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, 3).expect("valid histogram bounds")
}

/// One distribution's summary, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Values recorded.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// 99.99th percentile.
    pub p9999: u64,
    /// The largest value.
    pub max: u64,
}

impl Percentiles {
    /// The summary of `h`.
    pub fn of(h: &Histogram<u64>) -> Self {
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }
}

/// The summary of every distribution, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LedgerSummary {
    /// [`Stage::PlantWakeLateness`].
    pub plant_wake_lateness: Percentiles,
    /// [`Stage::HopPlantToObserver`].
    pub hop_plant_to_observer: Percentiles,
    /// [`Stage::HopObserverToController`].
    pub hop_observer_to_controller: Percentiles,
    /// [`Stage::HopControllerToPlant`].
    pub hop_controller_to_plant: Percentiles,
    /// [`Stage::StagePlant`].
    pub stage_plant: Percentiles,
    /// [`Stage::StageObserver`].
    pub stage_observer: Percentiles,
    /// [`Stage::StageController`].
    pub stage_controller: Percentiles,
    /// [`Stage::EndToEnd`].
    pub end_to_end: Percentiles,
    /// [`Stage::DataAge`].
    pub data_age: Percentiles,
    /// [`Stage::MonitorLag`].
    pub monitor_lag: Percentiles,
    /// [`Stage::HostNoise`] (absent from reports written before it was measured).
    #[serde(default)]
    pub host_noise: Percentiles,
}

impl LedgerSummary {
    /// The summary of `stage`.
    pub fn get(&self, stage: Stage) -> &Percentiles {
        match stage {
            Stage::PlantWakeLateness => &self.plant_wake_lateness,
            Stage::HopPlantToObserver => &self.hop_plant_to_observer,
            Stage::HopObserverToController => &self.hop_observer_to_controller,
            Stage::HopControllerToPlant => &self.hop_controller_to_plant,
            Stage::StagePlant => &self.stage_plant,
            Stage::StageObserver => &self.stage_observer,
            Stage::StageController => &self.stage_controller,
            Stage::EndToEnd => &self.end_to_end,
            Stage::DataAge => &self.data_age,
            Stage::MonitorLag => &self.monitor_lag,
            Stage::HostNoise => &self.host_noise,
        }
    }

    /// The summary of `stage`, to set.
    pub fn get_mut(&mut self, stage: Stage) -> &mut Percentiles {
        match stage {
            Stage::PlantWakeLateness => &mut self.plant_wake_lateness,
            Stage::HopPlantToObserver => &mut self.hop_plant_to_observer,
            Stage::HopObserverToController => &mut self.hop_observer_to_controller,
            Stage::HopControllerToPlant => &mut self.hop_controller_to_plant,
            Stage::StagePlant => &mut self.stage_plant,
            Stage::StageObserver => &mut self.stage_observer,
            Stage::StageController => &mut self.stage_controller,
            Stage::EndToEnd => &mut self.end_to_end,
            Stage::DataAge => &mut self.data_age,
            Stage::MonitorLag => &mut self.monitor_lag,
            Stage::HostNoise => &mut self.host_noise,
        }
    }
}

/// The ledger of one flight: a histogram per [`Stage`] and the values of the tick being
/// finished.
#[derive(Debug, Clone)]
pub struct Ledger {
    histograms: Vec<Histogram<u64>>,
    this_tick: [u64; Stage::COUNT],
}

impl Default for Ledger {
    fn default() -> Self {
        Self::new()
    }
}

impl Ledger {
    /// An empty ledger; every histogram allocated now.
    pub fn new() -> Self {
        Self { histograms: Stage::ALL.iter().map(|_| histogram()).collect(), this_tick: [0; Stage::COUNT] }
    }

    /// A new tick is being finished: forget the last one's values.
    pub fn begin_tick(&mut self) {
        self.this_tick = [0; Stage::COUNT];
    }

    /// Record `later_ns - earlier_ns` for `stage`, when both stamps exist (0: not stamped).
    /// Values saturate at the histogram's bounds rather than being lost.
    pub fn record(&mut self, stage: Stage, later_ns: u64, earlier_ns: u64) {
        if later_ns != 0 && earlier_ns != 0 {
            let value = later_ns.saturating_sub(earlier_ns).clamp(1, HISTOGRAM_MAX_NS);
            self.histograms[stage.index()].saturating_record(value);
            self.this_tick[stage.index()] = value;
        }
    }

    /// Record a measured duration `ns` for `stage`; 0 is not recorded (a flight log writes 0
    /// as none, and its reader rebuilds the same histogram).
    pub fn record_duration(&mut self, stage: Stage, ns: u64) {
        if ns != 0 {
            let value = ns.min(HISTOGRAM_MAX_NS);
            self.histograms[stage.index()].saturating_record(value);
            self.this_tick[stage.index()] = value;
        }
    }

    /// Record a tick's values as another ledger took them ([`Ledger::this_tick`]; 0: none), so
    /// that a second ledger (one slice of a flight, docs/architecture.md §5) sees the same ticks.
    pub fn record_tick(&mut self, values: &[u64; Stage::COUNT]) {
        for (histogram, &value) in self.histograms.iter_mut().zip(values) {
            if value != 0 {
                histogram.saturating_record(value);
            }
        }
    }

    /// Forget everything recorded, keeping the histograms' memory.
    pub fn reset(&mut self) {
        for histogram in &mut self.histograms {
            histogram.reset();
        }
        self.this_tick = [0; Stage::COUNT];
    }

    /// The values recorded for the tick being finished, by [`Stage::index`] (0: none).
    pub fn this_tick(&self) -> &[u64; Stage::COUNT] {
        &self.this_tick
    }

    /// The histogram of `stage`.
    pub fn histogram(&self, stage: Stage) -> &Histogram<u64> {
        &self.histograms[stage.index()]
    }

    /// The summary of every distribution.
    pub fn summary(&self) -> LedgerSummary {
        let mut summary = LedgerSummary::default();
        for stage in Stage::ALL {
            *summary.get_mut(stage) = Percentiles::of(self.histogram(stage));
        }
        summary
    }

    /// Write every distribution as one interval of `length` to an HdrHistogram log at `path`.
    pub fn write_log(&self, path: &Path, length: Duration) -> std::io::Result<()> {
        let tagged: Vec<(&str, &Histogram<u64>)> = Stage::ALL.iter().map(|s| (s.name(), self.histogram(*s))).collect();
        write_log(path, "Kestrel deadline ledger, values in ns", &tagged, length)
    }
}

/// Write `histograms`, each tagged with its name, as one interval of `length` each, to an
/// HdrHistogram interval log at `path` with `comment` on top.
pub fn write_log(path: &Path, comment: &str, histograms: &[(&str, &Histogram<u64>)], length: Duration) -> std::io::Result<()> {
    let other = |e: &dyn std::fmt::Debug| std::io::Error::other(format!("{e:?}"));
    let mut file = BufWriter::new(std::fs::File::create(path)?);
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut writer = IntervalLogWriterBuilder::new()
            .add_comment(comment)
            .with_max_value_divisor(1.0)
            .begin_log_with(&mut file, &mut serializer)
            .map_err(|e| other(&e))?;
        for (tag, histogram) in histograms {
            writer.write_histogram(histogram, Duration::ZERO, length, Tag::new(tag)).map_err(|e| other(&e))?;
        }
    }
    file.flush()
}

/// An HdrHistogram log that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("cannot read the histogram log {path}: {problem}")]
pub struct LogError {
    /// The file.
    pub path: String,
    /// What is wrong.
    pub problem: String,
}

/// Every histogram of an HdrHistogram interval log, with its tag, in file order.
pub fn read_log(path: &Path) -> Result<Vec<(String, Histogram<u64>)>, LogError> {
    let fail = |problem: String| LogError { path: path.display().to_string(), problem };
    let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
    let mut deserializer = Deserializer::new();
    let mut out = Vec::new();
    for entry in IntervalLogIterator::new(&bytes) {
        if let LogEntry::Interval(interval) = entry.map_err(|e| fail(format!("{e:?}")))? {
            let tag = interval.tag().map(|t| t.as_str().to_string()).unwrap_or_default();
            let encoded = base64::engine::general_purpose::STANDARD
                .decode(interval.encoded_histogram())
                .map_err(|e| fail(format!("histogram {tag} is not base64: {e}")))?;
            let histogram: Histogram<u64> =
                deserializer.deserialize(&mut std::io::Cursor::new(encoded)).map_err(|e| fail(format!("histogram {tag}: {e:?}")))?;
            out.push((tag, histogram));
        }
    }
    Ok(out)
}
