//! Reading a flight log back ([`read`], [`parse`]): what it holds ([`FlightRecord`]) and, for one
//! its writer never finished, where it ends ([`Partial`]).

use super::*;

/// A flight log's messages as read back, per topic in file order.
#[derive(Debug, Clone, Default)]
pub struct FlightRecord {
    pub sensors: Vec<pb::Sensors>,
    pub truth: Vec<pb::Truth>,
    pub estimate: Vec<pb::Estimate>,
    pub command: Vec<pb::Command>,
    pub ledger: Vec<pb::DeadlineLedger>,
    pub events: Vec<pb::Event>,
    /// The topics the file declared.
    pub topics: Vec<String>,
    /// Every channel the file declares, by topic (every generation's `/command/N`, the 3D
    /// panel's, Foxglove's own), with the messages the file holds on it: what is in the file,
    /// before any restoring of samples held as digests.
    pub messages_per_topic: BTreeMap<String, u64>,
    /// The MCAP metadata records, by name: [`FLIGHT_METADATA`] (what reproduces the flight) and
    /// one [`controller_metadata`] record per controller generation.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// The attachments, by name: their media type and bytes (`config.toml`).
    pub attachments: BTreeMap<String, (String, Vec<u8>)>,
    /// Which ticks each per-tick topic holds in the file, before any restoring of samples held
    /// as digests.
    pub coverage: Coverage,
    /// Set when the log is not whole (its writer never finished it: a crash, a full disk, a
    /// power cut): what it holds is every tick up to its last complete chunk, and nothing after.
    pub partial: Option<Partial>,
}

impl FlightRecord {
    /// Some ledger row stands for samples the log does not hold ([`TickDigests`]): the record
    /// is whole only once [`crate::replay::restore`]d.
    pub fn holds_digests(&self) -> bool {
        self.coverage.digests || self.ledger.iter().any(|row| row.truth_digest.is_some() || row.signal_digest.is_some())
    }

    /// Leave out every message of a tick after `last_tick` (all of them when None): a partial
    /// log holds its ticks up to its last whole one.
    pub(super) fn keep_up_to(&mut self, last_tick: Option<u64>) {
        let held = |tick: u64| last_tick.is_some_and(|last| tick <= last);
        self.sensors.retain(|m| held(m.header.tick));
        self.truth.retain(|m| held(m.header.tick));
        self.estimate.retain(|m| held(m.header.tick));
        self.command.retain(|m| held(m.header.tick));
        self.ledger.retain(|m| held(m.tick));
        self.events.retain(|m| held(m.tick));
    }
}

/// Where a log that is not whole ends, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partial {
    /// The last tick the log holds (its ledger row, or in a log without a ledger, its every
    /// message); None when it holds no whole tick. Messages of later ticks are left out.
    pub last_tick: Option<u64>,
    /// The byte offset at which the readable part ends: the first record not read whole.
    pub offset: u64,
    /// Why it ends there: "the writer did not finish (the log ends inside the data section)",
    /// "cut inside a chunk", ...
    pub why: String,
}

/// The largest flight log read: a second of a monitor's log takes about 0.75 MB, so the longest
/// scenario (s2, 2100 s, about 1.6 GB) stays below.
pub const MAX_LOG_BYTES: u64 = 4 << 30;

/// The largest chunk (compressed or inflated) or record a reader accepts: Kestrel's chunks hold
/// one simulated second (a few megabytes); a damaged size field must not become an allocation
/// of exabytes.
pub(super) const MAX_CHUNK: u64 = 256 << 20;

/// A record's opcode and length.
pub(super) const RECORD_HEADER: usize = 1 + 8;

/// What a file that is not a regular file is.
pub(super) fn file_kind(file_type: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if file_type.is_fifo() {
        "a FIFO (named pipe)"
    } else if file_type.is_char_device() {
        "a character device"
    } else if file_type.is_block_device() {
        "a block device"
    } else if file_type.is_socket() {
        "a socket"
    } else if file_type.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Read a flight log whole, checking every record and every index against what it indexes.
/// Only a regular file of at most [`MAX_LOG_BYTES`] is read: a FIFO, a device or a directory is
/// refused before it is opened (and the file opened is checked again), so that nothing blocks
/// on a pipe or reads a device without end. See [`parse`] for what is checked.
pub fn read(path: &Path) -> Result<FlightRecord, FlightLogError> {
    let (file, len) = open(path)?;
    Ok(Reading::new(path, Bytes::File { file: &file, len }, true).walk()?.record)
}

/// The flight log at `path` opened for reading, with its length: a regular file of at most
/// [`MAX_LOG_BYTES`], checked by its path and again once open.
pub(super) fn open(path: &Path) -> Result<(File, usize), FlightLogError> {
    use std::os::unix::fs::OpenOptionsExt;
    let open = |source: std::io::Error| FlightLogError::Open { path: path.display().to_string(), source };
    let refuse = |problem: String| FlightLogError::Refused { path: path.display().to_string(), problem };
    let check = |meta: &std::fs::Metadata| {
        if !meta.is_file() {
            return Err(refuse(format!(
                "it is {}, not a regular file: a flight log is a file its writer wrote",
                file_kind(meta.file_type())
            )));
        }
        if meta.len() > MAX_LOG_BYTES {
            return Err(refuse(format!(
                "it is {} bytes long, more than any flight log Kestrel writes ({MAX_LOG_BYTES} bytes)",
                meta.len()
            )));
        }
        Ok(())
    };
    check(&std::fs::metadata(path).map_err(open)?)?;
    // Non-blocking and no controlling terminal, in case the path was replaced since.
    let file = std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY).open(path).map_err(open)?;
    let meta = file.metadata().map_err(open)?;
    check(&meta)?;
    Ok((file, meta.len() as usize))
}

/// [`read`] of a log already in memory; `path` names it in errors.
///
/// The file's structure is walked with the `mcap` crate's reader (`mcap::sans_io::LinearReader`),
/// which checks the data section's CRC (in the data end record), the summary's CRC (in the
/// footer), the closing magic bytes and that nothing follows them; each chunk is inflated and
/// its CRC checked by the same reader before any of its records is parsed. On top of that,
/// every message index must list exactly the messages of the chunk before it, every chunk index
/// must describe its chunk (offset, length, times, sizes, compression, where its message
/// indexes are), the summary's schemas, channels, statistics and group offsets must equal what
/// the data section holds, and the footer must point at the summary. Every CRC must be present.
///
/// Whatever cannot be read is named with the file and the byte offset of the record (for a
/// record inside a compressed chunk, the chunk's offset and the record's place in the chunk's
/// data). A log that simply stops — its writer never finished, so it does not end with the
/// closing magic bytes — reads as [`Partial`] up to its last complete chunk; a finished log
/// (one that ends with the closing magic) with anything missing or different is damaged.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<FlightRecord, FlightLogError> {
    Ok(Reading::new(path, Bytes::Memory(bytes), true).walk()?.record)
}
