//! The progress boards: how far each role has come (the plant's tick, what each controller
//! published and answered), readable at any moment by the supervisor without a message.

use super::*;

/// The plant's board: the tick it is at (set at every wake).
pub(super) const TICK_KEY: u64 = 0;
/// The plant's board: the ticks whose sensors it has published (k + 1 once `sensors[k]` is out).
pub(super) const PUBLISHED_KEY: u64 = 1;
/// A role's board: the ticks it has answered (k + 1 once its output of tick k is out).
pub(super) const ANSWERED_KEY: u64 = 0;

/// The board `board` of the run: `tick` (the plant's), `progress/observer`,
/// `progress/controller-N`.
pub(super) fn board_name(run_id: &str, board: &str) -> Result<iceoryx2::prelude::ServiceName, IpcError> {
    let name = format!("kestrel/{run_id}/{board}");
    iceoryx2::prelude::ServiceName::new(&name).map_err(|e| IpcError::new(format!("service name {name}"), format!("{e:?}")))
}

pub(super) fn board_error(context: &str) -> impl FnOnce(&dyn Debug) -> IpcError + '_ {
    move |detail| IpcError::new(context, format!("{detail:?}"))
}

/// The board of a role's progress: the observer's, or controller generation `generation`'s.
pub fn progress_board(role: ProgressOf) -> String {
    match role {
        ProgressOf::Observer => "progress/observer".to_string(),
        ProgressOf::Controller(generation) => format!("progress/controller-{generation}"),
    }
}

/// Whose progress a board holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgressOf {
    /// The observer: the estimates it has published.
    Observer,
    /// Controller generation N: the commands it has published.
    Controller(u64),
}

/// A blackboard of `u64` entries that the supervisor creates and reads, and one role writes (a
/// plain memory store, no syscall: the supervisor sees where every role is without reading a
/// stream). The supervisor reads them to stamp a death with the plant's tick, and in lockstep
/// to name the role a stalled flight waits for (docs/architecture.md §7).
pub struct BoardReader {
    pub(super) entries: Vec<iceoryx2::port::reader::EntryHandle<KestrelService, u64, u64>>,
    pub(super) _reader: Reader<KestrelService, u64>,
    pub(super) factory: BoardFactory,
}

impl Debug for BoardReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BoardReader").field("answered", &self.answered()).field("written", &self.written()).finish()
    }
}

/// The blackboard `board` of the run, which the supervisor created; `None` where there is none
/// (a role on another host, whose supervisor is not here; a flight not yet started or ended).
fn open_board(node: &Node, board: &str) -> Result<Option<BoardFactory>, IpcError> {
    match node.iceoryx2().service_builder(&board_name(node.run_id(), board)?).blackboard_opener::<u64>().open() {
        Ok(factory) => Ok(Some(factory)),
        Err(iceoryx2::service::builder::blackboard::BlackboardOpenError::DoesNotExist) => Ok(None),
        Err(e) => Err(board_error("open a progress board")(&e)),
    }
}

type BoardFactory = iceoryx2::service::port_factory::blackboard::PortFactory<KestrelService, u64>;

impl BoardReader {
    pub(super) fn create(node: &Node, board: &str, keys: &[u64]) -> Result<Self, IpcError> {
        let mut creator = node.iceoryx2().service_builder(&board_name(node.run_id(), board)?).blackboard_creator::<u64>();
        for &key in keys {
            creator = creator.add::<u64>(key, 0);
        }
        Self::reading(creator.create().map_err(|e| board_error("create a progress board")(&e))?, keys)
    }

    /// Open `board`, which the supervisor created, as another reader; `None` where there is
    /// none (the flight has not made it yet, or has ended).
    pub(super) fn open(node: &Node, board: &str, keys: &[u64]) -> Result<Option<Self>, IpcError> {
        open_board(node, board)?.map(|factory| Self::reading(factory, keys)).transpose()
    }

    fn reading(factory: BoardFactory, keys: &[u64]) -> Result<Self, IpcError> {
        let reader = factory.reader_builder().create().map_err(|e| board_error("reader of a progress board")(&e))?;
        let entries = keys
            .iter()
            .map(|key| reader.entry::<u64>(key).map_err(|e| board_error("entry of a progress board")(&e)))
            .collect::<Result<_, _>>()?;
        Ok(Self { entries, _reader: reader, factory })
    }

    /// A role's progress board (the supervisor makes it before it starts the role).
    pub fn create_progress(node: &Node, of: ProgressOf) -> Result<Self, IpcError> {
        Self::create(node, &progress_board(of), &[ANSWERED_KEY])
    }

    /// The ticks the role has answered (0 before the first).
    pub fn answered(&self) -> u64 {
        *self.entries[0].get()
    }

    /// Whether a role holds the board's writing end: a role on another host holds none here.
    pub fn written(&self) -> bool {
        use iceoryx2::service::port_factory::PortFactory;
        self.factory.dynamic_config().number_of_writers() > 0
    }
}

/// The plant's current tick as the supervisor reads it, and the ticks whose sensors it has
/// published: a blackboard the plant updates at every wake and publish, so that the supervisor
/// can stamp a death with the tick it happened at without reading the plant's stream.
pub struct TickReader {
    pub(super) board: BoardReader,
}

impl TickReader {
    /// Create the run's tick board (the supervisor does, before the plant starts).
    pub fn create(node: &Node) -> Result<Self, IpcError> {
        Ok(Self { board: BoardReader::create(node, "tick", &[TICK_KEY, PUBLISHED_KEY])? })
    }

    /// The tick board of a running flight, read beside the supervisor (a program watching the
    /// flight, or a test waiting for its clock to start); `None` while the supervisor has not
    /// made it.
    pub fn open(node: &Node) -> Result<Option<Self>, IpcError> {
        Ok(BoardReader::open(node, "tick", &[TICK_KEY, PUBLISHED_KEY])?.map(|board| Self { board }))
    }

    /// The plant's tick now (0 before the clock starts).
    pub fn tick(&self) -> u64 {
        *self.board.entries[0].get()
    }

    /// The ticks whose sensors the plant has published.
    pub fn published(&self) -> u64 {
        *self.board.entries[1].get()
    }
}

/// A role's end of a board.
pub(super) struct BoardWriter {
    pub(super) entries: Vec<iceoryx2::port::writer::EntryHandleMut<KestrelService, u64, u64>>,
    pub(super) _writer: Writer<KestrelService, u64>,
}

impl BoardWriter {
    /// Open `board`, which the supervisor created; `None` where there is none (a role on
    /// another host, whose supervisor is not here).
    pub(super) fn open(node: &Node, board: &str, keys: &[u64]) -> Result<Option<Self>, IpcError> {
        let Some(factory) = open_board(node, board)? else { return Ok(None) };
        let writer = factory.writer_builder().create().map_err(|e| board_error("writer of a progress board")(&e))?;
        let entries = keys
            .iter()
            .map(|key| writer.entry::<u64>(key).map_err(|e| board_error("entry of a progress board")(&e)))
            .collect::<Result<_, _>>()?;
        Ok(Some(Self { entries, _writer: writer }))
    }

    pub(super) fn set(&self, index: usize, value: u64) {
        self.entries[index].update_with_copy(value);
    }
}

/// The plant's end of the tick board.
pub struct TickWriter {
    pub(super) board: BoardWriter,
}

impl TickWriter {
    /// Open the run's tick board, which the supervisor created.
    pub fn open(node: &Node) -> Result<Self, IpcError> {
        let board = BoardWriter::open(node, "tick", &[TICK_KEY, PUBLISHED_KEY])?
            .ok_or_else(|| IpcError::new("open the tick board", "the supervisor has not made it"))?;
        Ok(Self { board })
    }

    /// The plant is at `tick`.
    pub fn set(&self, tick: u64) {
        self.board.set(0, tick);
    }

    /// `sensors[tick]` is out.
    pub fn published(&self, tick: u64) {
        self.board.set(1, tick + 1);
    }
}

/// A role's end of its progress board: where the supervisor sees it answer.
pub struct ProgressWriter {
    pub(super) board: Option<BoardWriter>,
}

impl ProgressWriter {
    /// Open the board of `of`, if the supervisor made one on this host.
    pub fn open(node: &Node, of: ProgressOf) -> Result<Self, IpcError> {
        Ok(Self { board: BoardWriter::open(node, &progress_board(of), &[ANSWERED_KEY])? })
    }

    /// The role's output of `tick` is out.
    pub fn answered(&self, tick: u64) {
        if let Some(board) = &self.board {
            board.set(0, tick + 1);
        }
    }
}
