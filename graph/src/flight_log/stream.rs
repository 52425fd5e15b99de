//! Reading a flight log in bounded memory, for a reader that goes through its ticks in order
//! (`kestrel replay`): [`index`] checks the whole file as [`read`] does but keeps only what is
//! small — the events, the metadata, the attachments, which ticks each topic holds and where
//! each chunk is ([`LogIndex`]) — and [`Chunks`] then reads the chunks again one at a time,
//! each decoded into a [`FlightRecord`] of its own messages. What a reader holds at once is the
//! index and a chunk or two (a chunk is one simulated second), whatever the flight's length.

use super::*;

/// A set of ticks, one bit each: a day's flight at 1 kHz takes 11 MB.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TickSet {
    words: Vec<u64>,
}

impl TickSet {
    pub fn insert(&mut self, tick: u64) {
        let word = (tick / 64) as usize;
        if word >= self.words.len() {
            self.words.resize(word + 1, 0);
        }
        self.words[word] |= 1 << (tick % 64);
    }

    /// The greatest tick in the set.
    pub fn last(&self) -> Option<u64> {
        let (word, bits) = self.words.iter().enumerate().rev().find(|(_, w)| **w != 0)?;
        Some(word as u64 * 64 + 63 - u64::from(bits.leading_zeros()))
    }

    pub fn contains(&self, tick: u64) -> bool {
        self.words.get((tick / 64) as usize).is_some_and(|w| w & (1 << (tick % 64)) != 0)
    }

    /// Leave out every tick after `last` (all of them when None).
    pub fn keep_up_to(&mut self, last: Option<u64>) {
        let Some(last) = last else {
            self.words.clear();
            return;
        };
        let word = (last / 64) as usize;
        if word < self.words.len() {
            self.words.truncate(word + 1);
            let bits = last % 64 + 1;
            if bits < 64 {
                self.words[word] &= (1u64 << bits) - 1;
            }
        }
    }
}

/// Which ticks a log holds, per topic, as a reader that streams it needs to know before it
/// starts: where its ledger or its truth has a hole, and where each topic ends.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Coverage {
    /// Ticks with a ledger row.
    pub ledger: TickSet,
    /// Ticks with a truth message.
    pub truth: TickSet,
    /// Ticks whose ledger row holds the truth's digest in its place.
    pub truth_digest: TickSet,
    /// Some ledger row holds a digest (of the truth, or of the estimate and commands).
    pub digests: bool,
    /// The last tick of a message of each of [`TOPICS`]' per-tick topics (sensors, truth,
    /// estimate, command, ledger), in that order.
    pub last: [Option<u64>; 5],
}

impl Coverage {
    pub(super) fn keep_up_to(&mut self, last_tick: Option<u64>) {
        self.ledger.keep_up_to(last_tick);
        self.truth.keep_up_to(last_tick);
        self.truth_digest.keep_up_to(last_tick);
        for last in &mut self.last {
            *last = last.zip(last_tick).map(|(l, t)| l.min(t));
        }
    }

    /// The log holds tick `tick`'s truth, as a message or as its digest.
    pub fn holds_truth(&self, tick: u64) -> bool {
        self.truth.contains(tick) || self.truth_digest.contains(tick)
    }

    /// The last tick of which the log holds the truth, as a message or a digest.
    pub fn last_truth(&self) -> Option<u64> {
        let digested = self.truth_digest.last();
        self.last[TRUTH].max(digested)
    }
}

/// Where a chunk is in the file, and the least tick of its messages (None when it holds none
/// of a per-tick topic): a reader going through the ticks in order has all of tick k once it
/// has read every chunk whose least tick is k or less.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkSpan {
    pub offset: u64,
    pub length: u64,
    pub least_tick: Option<u64>,
}

/// A flight log checked whole ([`index`]), with what is small of it kept.
#[derive(Debug)]
pub struct LogIndex {
    pub path: PathBuf,
    /// The events, the metadata, the attachments, the topics and their counts, which ticks
    /// each topic holds and where a partial log ends, as [`read`] gives them; its per-tick
    /// topics (sensors, truth, estimate, command, ledger) are empty: [`Chunks`] reads them.
    pub facts: FlightRecord,
    pub chunks: Vec<ChunkSpan>,
    /// The file checked, kept open so that the chunks read later are read from it.
    file: File,
}

/// Check the flight log at `path` whole, as [`read`] does (the same refusals, the same damage),
/// keeping only what [`LogIndex`] holds.
pub fn index(path: &Path) -> Result<LogIndex, FlightLogError> {
    let (file, len) = open(path)?;
    let walked = Reading::new(path, Bytes::File { file: &file, len }, false).walk()?;
    Ok(LogIndex { path: path.to_path_buf(), facts: walked.record, chunks: walked.spans, file })
}

impl LogIndex {
    /// The chunks of the log, read again one at a time.
    pub fn chunks(&self) -> Result<Chunks, FlightLogError> {
        let file = self.file.try_clone().map_err(|source| FlightLogError::Open { path: self.path.display().to_string(), source })?;
        Ok(Chunks {
            path: self.path.clone(),
            file,
            spans: self.chunks.clone(),
            next: 0,
            decoder: Decoder::new(true),
            last_tick: self.facts.partial.as_ref().map(|p| p.last_tick),
            record: Vec::new(),
        })
    }
}

/// The chunks of a log in file order, each decoded into a [`FlightRecord`] of its messages (its
/// CRC checked again: the file is the one [`index`] checked, read through the same descriptor).
/// Of a partial log, the messages of ticks after its last whole one are left out, as [`read`]
/// leaves them out.
pub struct Chunks {
    path: PathBuf,
    file: File,
    spans: Vec<ChunkSpan>,
    next: usize,
    decoder: Decoder,
    last_tick: Option<Option<u64>>,
    record: Vec<u8>,
}

impl Chunks {
    /// The next chunk's messages and where it is, or None after the last.
    pub fn next_chunk(&mut self) -> Result<Option<(ChunkSpan, FlightRecord)>, FlightLogError> {
        let Some(&span) = self.spans.get(self.next) else { return Ok(None) };
        self.next += 1;
        self.record.resize(span.length as usize, 0);
        std::os::unix::fs::FileExt::read_exact_at(&self.file, &mut self.record, span.offset)
            .map_err(|source| FlightLogError::Open { path: self.path.display().to_string(), source })?;
        let decoder = &mut self.decoder;
        each_chunk_record(&self.path, span.offset as usize, &self.record, |_, record| decoder.take(record))?;
        let mut messages = std::mem::take(&mut self.decoder.into);
        // What ticks the flight holds is the index's to know; a chunk's record says nothing of it.
        self.decoder.coverage = Coverage::default();
        if let Some(last_tick) = self.last_tick {
            messages.keep_up_to(last_tick);
        }
        Ok(Some((span, messages)))
    }
}

impl Iterator for Chunks {
    type Item = Result<(ChunkSpan, FlightRecord), FlightLogError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_chunk().transpose()
    }
}
