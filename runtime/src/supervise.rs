//! What a supervisor needs to run child processes from one event loop that never blocks
//! (docs/architecture.md, "The supervisor"): [`ChildProcess`] (spawned with its stdout on a
//! non-blocking pipe, its exit seen through a pidfd, its lines read as [`RoleLine`]s and
//! anything else counted as garbage, reaped when it ends) and [`EventLoop`], which waits on
//! every child's output and exit, the signals it handles, any other file descriptor (an
//! iceoryx2 listener's) and a timeout, all at once, in one `poll`; a child's stop and continue
//! (SIGCHLD, then `waitid`) are events too.
//!
//! Nothing here waits on one source: a child that prints garbage without end, never becomes
//! ready, or exits at once costs the loop a bounded read and an event, and its caller deals
//! with it at its own deadline.

use std::io::{self, Read};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::os::unix::net::UnixStream;
use std::process::{Child, ChildStdout, Command, ExitStatus, Stdio};
use std::time::Instant;

use crate::role::RoleLine;

/// The longest line a child may print; the rest of a longer one is garbage.
pub const MAX_LINE: usize = 1 << 20;

/// Bytes read from one child per wake-up: a flood of output is served in slices, between which
/// the loop sees everything else.
const READ_SLICE: usize = 64 << 10;

/// A line from a child.
#[derive(Debug, Clone, PartialEq)]
pub enum ChildLine {
    /// A line of the role protocol.
    Role(RoleLine),
    /// Anything else (its first characters): counted, shown, never believed.
    Garbage(String),
}

/// A child process of the supervisor.
#[derive(Debug)]
pub struct ChildProcess {
    child: Child,
    pidfd: Option<OwnedFd>,
    stdout: Option<ChildStdout>,
    buffer: Vec<u8>,
    /// Inside a line longer than [`MAX_LINE`]: skip to its end.
    discarding: bool,
    garbage: u64,
    exit: Option<ExitStatus>,
    /// Stopped by a signal (SIGSTOP, a debugger) and not continued since.
    stopped: bool,
    /// When it was first sent SIGKILL.
    killed_at: Option<Instant>,
}

/// How long a process sent SIGKILL has to end before nobody waits for it any more. A process
/// frozen by the cgroup freezer takes a SIGKILL only when it is thawed: its supervisor must not
/// wait that long (it is reaped by init then, and its shared memory cleaned by the next flight).
pub const KILLED_EXIT_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

fn set_nonblocking(fd: RawFd) -> io::Result<()> {
    // SAFETY: fcntl on a descriptor this process owns, with integer arguments only.
    let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
    if flags < 0 || unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// A descriptor that becomes readable when process `pid` exits (close-on-exec, as the kernel
/// makes every pidfd). None where the kernel has no `pidfd_open` (before Linux 5.3): then the
/// loop checks exits on its timeout instead.
fn pidfd_open(pid: u32) -> Option<OwnedFd> {
    // SAFETY: pidfd_open takes a pid and flags and returns a new descriptor or -1.
    let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
    // SAFETY: a fresh descriptor that nothing else owns.
    (fd >= 0).then(|| unsafe { OwnedFd::from_raw_fd(fd as RawFd) })
}

impl ChildProcess {
    /// Start `command` with its stdout on a pipe, stdin closed and stderr shared with the
    /// supervisor (so that a role's error reaches the person running it), in a process group of
    /// its own (so that killing it kills what it started, and a terminal's Ctrl-C reaches only
    /// the supervisor, which stops the clock), and with SIGKILL as its parent-death signal (so
    /// that it dies with the supervisor, whatever program it is).
    pub fn spawn(command: &mut Command) -> io::Result<Self> {
        Self::spawn_keeping(command, &[])
    }

    /// [`Self::spawn`], with the descriptors `keep` (the caller's, open) inherited by the
    /// program at the same numbers: anonymous shared memory, eventfds and socket pairs that a
    /// parent hands its children without naming anything in a file system (`kestrel bench`'s
    /// machine floor).
    pub fn spawn_keeping(command: &mut Command, keep: &[RawFd]) -> io::Result<Self> {
        Self::spawn_on(command, keep, None)
    }

    /// [`Self::spawn_keeping`], the program starting on `cores` when given (else on the
    /// caller's, which a child inherits): a flight's start-up spreads its processes' starts over
    /// the cores the supervisor was given, not only the one its placement pinned it to.
    pub fn spawn_on(command: &mut Command, keep: &[RawFd], cores: Option<crate::placement::CoreSet>) -> io::Result<Self> {
        use std::os::unix::process::CommandExt;
        command.process_group(0);
        let keep = keep.to_vec();
        // SAFETY: between fork and exec only async-signal-safe calls: prctl, getppid,
        // close_range, fcntl, sched_setaffinity.
        unsafe {
            command.pre_exec(move || {
                if let Some(cores) = &cores {
                    cores.make_current()?;
                }
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL as libc::c_ulong, 0, 0, 0) != 0 {
                    return Err(io::Error::last_os_error());
                }
                // The supervisor may have died between fork and prctl.
                if libc::getppid() == 1 {
                    return Err(io::Error::other("the supervisor ended while starting this process"));
                }
                // No descriptor of the supervisor's reaches the program (its iceoryx2 files, its
                // sockets, its node's lock): each closes at exec. The standard streams stay.
                libc::syscall(libc::SYS_close_range, 3u32, u32::MAX, libc::CLOSE_RANGE_CLOEXEC);
                for &fd in &keep {
                    if libc::fcntl(fd, libc::F_SETFD, 0) != 0 {
                        return Err(io::Error::last_os_error());
                    }
                }
                Ok(())
            });
        }
        let mut child = command.stdin(Stdio::null()).stdout(Stdio::piped()).spawn()?;
        let stdout = child.stdout.take().expect("stdout is piped");
        set_nonblocking(stdout.as_raw_fd())?;
        let pidfd = pidfd_open(child.id());
        Ok(Self {
            child,
            pidfd,
            stdout: Some(stdout),
            buffer: Vec::new(),
            discarding: false,
            garbage: 0,
            exit: None,
            stopped: false,
            killed_at: None,
        })
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its exit status, once it has ended and been reaped.
    pub fn exit(&self) -> Option<ExitStatus> {
        self.exit
    }

    /// Whether its stdout is closed (every line it printed has been read).
    pub fn closed(&self) -> bool {
        self.stdout.is_none()
    }

    /// Whether it is stopped (by SIGSTOP or a debugger) and not continued since.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// Whether it stopped or continued since the last call: `Some(true)` stopped, `Some(false)`
    /// continued (`waitid` with `WSTOPPED | WCONTINUED`, which leaves its exit to be reaped).
    fn stop_change(&mut self) -> io::Result<Option<bool>> {
        if self.exit.is_some() {
            return Ok(None);
        }
        // SAFETY: an all-zero siginfo_t is a valid value for waitid to fill.
        let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
        let flags = libc::WSTOPPED | libc::WCONTINUED | libc::WNOHANG;
        // SAFETY: waitid on this child's pid, writing into `info`.
        if unsafe { libc::waitid(libc::P_PID, self.child.id(), &mut info, flags) } != 0 {
            let error = io::Error::last_os_error();
            // Already reaped elsewhere, or interrupted: nothing to report now.
            return match error.raw_os_error() {
                Some(libc::ECHILD) | Some(libc::EINTR) => Ok(None),
                _ => Err(error),
            };
        }
        // SAFETY: waitid filled `info` for a child (si_pid 0: nothing changed).
        if unsafe { info.si_pid() } == 0 {
            return Ok(None);
        }
        let change = match info.si_code {
            libc::CLD_STOPPED | libc::CLD_TRAPPED => Some(true),
            libc::CLD_CONTINUED => Some(false),
            _ => None,
        };
        if let Some(stopped) = change {
            self.stopped = stopped;
        }
        Ok(change)
    }

    /// Lines it printed that were not of the role protocol.
    pub fn garbage(&self) -> u64 {
        self.garbage
    }

    /// Send it and its process group SIGKILL (it is reaped when its exit is seen).
    pub fn kill(&mut self) {
        if self.exit.is_none() {
            // The process itself too, in case it left its group.
            let _ = self.child.kill();
            self.kill_group();
            self.killed_at.get_or_insert_with(Instant::now);
        }
    }

    /// When it must have ended, having been sent SIGKILL: past this it is frozen, and
    /// [`ChildProcess::abandon`] stops waiting for it.
    pub fn kill_overdue_at(&self) -> Option<Instant> {
        self.killed_at.filter(|_| self.exit.is_none()).map(|at| at + KILLED_EXIT_WAIT)
    }

    /// Stop waiting for a process that did not end on SIGKILL (frozen): it counts as killed
    /// (its status SIGKILL, its output closed) and is left to end when it is thawed.
    pub fn abandon(&mut self) {
        use std::os::unix::process::ExitStatusExt;
        if self.exit.is_none() {
            self.exit = Some(ExitStatus::from_raw(libc::SIGKILL));
            self.stdout = None;
            self.pidfd = None;
        }
    }

    /// SIGKILL whatever is left of its process group: after it ended, what it started and left
    /// behind goes with it.
    pub fn kill_group(&self) {
        // SAFETY: killpg with the group this child leads (its pid, not yet reaped or just
        // reaped, with nothing else in its group but what it started).
        unsafe { libc::killpg(self.child.id() as libc::pid_t, libc::SIGKILL) };
    }

    /// Stop reading its output (a process it left behind may hold the pipe open).
    pub fn close_output(&mut self) {
        self.stdout = None;
    }

    /// Send it `signal` (SIGSTOP, SIGCONT, ...), if it still runs.
    pub fn signal(&self, signal: i32) {
        if self.exit.is_none() {
            // SAFETY: kill with a child's pid (not yet reaped, so not reused) and a signal.
            unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
        }
    }

    /// Reap it if it has ended; its status.
    pub fn try_reap(&mut self) -> io::Result<Option<ExitStatus>> {
        if self.exit.is_none() {
            self.exit = self.child.try_wait()?;
        }
        Ok(self.exit)
    }

    /// Kill it if it still runs and wait for it: the end of every child, so that no zombie
    /// holds its resources.
    /// A process that does not end within [`KILLED_EXIT_WAIT`] (frozen) is left to init.
    pub fn kill_and_reap(&mut self) {
        if self.exit.is_none() {
            self.kill();
            let until = Instant::now() + KILLED_EXIT_WAIT;
            while self.exit.is_none() && Instant::now() < until {
                match self.child.try_wait() {
                    Ok(Some(status)) => self.exit = Some(status),
                    Ok(None) => std::thread::sleep(std::time::Duration::from_millis(5)),
                    Err(_) => break,
                }
            }
            if self.exit.is_none() {
                self.abandon();
            }
        }
    }

    /// Read what it printed, at most a slice; complete lines go to `out`. Returns whether its
    /// stdout closed.
    pub fn read_lines(&mut self, out: &mut Vec<ChildLine>) -> io::Result<bool> {
        let Some(mut stdout) = self.stdout.take() else { return Ok(true) };
        let mut chunk = [0u8; 8192];
        let mut read = 0;
        let mut closed = false;
        while read < READ_SLICE {
            match stdout.read(&mut chunk) {
                Ok(0) => {
                    closed = true;
                    break;
                }
                Ok(n) => {
                    read += n;
                    self.take(&chunk[..n], out);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    self.stdout = Some(stdout);
                    return Err(e);
                }
            }
        }
        if closed {
            if !self.buffer.is_empty() && !self.discarding {
                let rest = std::mem::take(&mut self.buffer);
                self.line(&rest, out);
            }
        } else {
            self.stdout = Some(stdout);
        }
        Ok(closed)
    }

    fn take(&mut self, mut bytes: &[u8], out: &mut Vec<ChildLine>) {
        while let Some(end) = bytes.iter().position(|b| *b == b'\n') {
            if self.discarding {
                self.discarding = false;
            } else {
                self.buffer.extend_from_slice(&bytes[..end]);
                let line = std::mem::take(&mut self.buffer);
                self.line(&line, out);
            }
            bytes = &bytes[end + 1..];
        }
        if !self.discarding {
            self.buffer.extend_from_slice(bytes);
            if self.buffer.len() > MAX_LINE {
                self.garbage += 1;
                out.push(ChildLine::Garbage(format!("a line of more than {MAX_LINE} bytes")));
                self.buffer.clear();
                self.discarding = true;
            }
        }
    }

    fn line(&mut self, bytes: &[u8], out: &mut Vec<ChildLine>) {
        let parsed = std::str::from_utf8(bytes).ok().and_then(|text| RoleLine::parse(text).ok());
        match parsed {
            Some(line) => out.push(ChildLine::Role(line)),
            None => {
                self.garbage += 1;
                let shown: String = String::from_utf8_lossy(&bytes[..bytes.len().min(60)]).chars().filter(|c| !c.is_control()).collect();
                out.push(ChildLine::Garbage(shown));
            }
        }
    }
}

impl Drop for ChildProcess {
    fn drop(&mut self) {
        self.kill_and_reap();
    }
}

/// Something the loop woke for.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// A child printed a line (index into the children given to [`EventLoop::wait`]).
    Line(usize, ChildLine),
    /// A child's stdout closed.
    Closed(usize),
    /// A child ended and was reaped.
    Exited(usize, ExitStatus),
    /// A child was stopped (SIGSTOP, SIGTSTP, a debugger).
    Stopped(usize),
    /// A stopped child was continued.
    Continued(usize),
    /// A handled signal arrived.
    Signal(i32),
    /// A watched descriptor is readable (its token from [`EventLoop::watch`]).
    Readable(usize),
}

/// One loop that waits on children, signals and descriptors at once.
pub struct EventLoop {
    signals: Vec<(i32, UnixStream, signal_hook::SigId)>,
    /// SIGCHLD, which the kernel sends when a child stops or continues: the loop looks at the
    /// children then (a pidfd tells only of their exit).
    child_signal: (UnixStream, signal_hook::SigId),
    watched: Vec<RawFd>,
}

impl EventLoop {
    /// A loop that handles `signals` (SIGINT, SIGTERM, ...): while it lives they no longer
    /// end the process but arrive as [`Event::Signal`].
    pub fn new(signals: &[i32]) -> io::Result<Self> {
        let mut handled = Vec::new();
        for &signal in signals {
            let (reader, writer) = UnixStream::pair()?;
            reader.set_nonblocking(true)?;
            writer.set_nonblocking(true)?;
            let id = signal_hook::low_level::pipe::register(signal, writer)?;
            handled.push((signal, reader, id));
        }
        let (reader, writer) = UnixStream::pair()?;
        reader.set_nonblocking(true)?;
        writer.set_nonblocking(true)?;
        let id = signal_hook::low_level::pipe::register(libc::SIGCHLD, writer)?;
        Ok(Self { signals: handled, child_signal: (reader, id), watched: Vec::new() })
    }

    /// Watch `fd` for readability; its events carry the returned token.
    pub fn watch(&mut self, fd: RawFd) -> usize {
        self.watched.push(fd);
        self.watched.len() - 1
    }

    /// Stop watching the descriptor of `token` (one that has closed, and would stay readable);
    /// the other tokens keep their meaning.
    pub fn unwatch(&mut self, token: usize) {
        if let Some(fd) = self.watched.get_mut(token) {
            // poll ignores a negative descriptor.
            *fd = -1;
        }
    }

    /// Wait until anything happens or `until` passes (None: no timeout), and return what did.
    /// Children that ended are reaped here.
    pub fn wait(&mut self, children: &mut [ChildProcess], until: Option<Instant>) -> io::Result<Vec<Event>> {
        // What each pollfd stands for: (signal index | watched token | child stdout | child exit).
        enum Source {
            Signal(usize),
            ChildSignal,
            Watched(usize),
            Stdout(usize),
            Exit,
        }
        let mut fds = Vec::new();
        let mut sources = Vec::new();
        let mut push = |fd: RawFd, source: Source| {
            fds.push(libc::pollfd { fd, events: libc::POLLIN, revents: 0 });
            sources.push(source);
        };
        for (i, (_, reader, _)) in self.signals.iter().enumerate() {
            push(reader.as_raw_fd(), Source::Signal(i));
        }
        push(self.child_signal.0.as_raw_fd(), Source::ChildSignal);
        for (i, fd) in self.watched.iter().enumerate() {
            push(*fd, Source::Watched(i));
        }
        let mut without_pidfd = false;
        for (i, child) in children.iter().enumerate() {
            if let Some(stdout) = &child.stdout {
                push(stdout.as_raw_fd(), Source::Stdout(i));
            }
            if child.exit.is_none() {
                match &child.pidfd {
                    Some(pidfd) => push(pidfd.as_raw_fd(), Source::Exit),
                    None => without_pidfd = true,
                }
            }
        }
        let mut timeout_ms = until.map_or(-1, |until| {
            let left = until.saturating_duration_since(Instant::now());
            // Round up: waking before the deadline only to wait again is waste.
            left.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32
        });
        if without_pidfd {
            timeout_ms = if timeout_ms < 0 { 20 } else { timeout_ms.min(20) };
        }
        // SAFETY: `fds` is a valid array of pollfd of its length.
        let ready = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, timeout_ms) };
        if ready < 0 {
            let error = io::Error::last_os_error();
            return if error.kind() == io::ErrorKind::Interrupted { Ok(Vec::new()) } else { Err(error) };
        }
        let mut events = Vec::new();
        for (pollfd, source) in fds.iter().zip(&sources) {
            if pollfd.revents == 0 {
                continue;
            }
            match *source {
                Source::Signal(i) => {
                    let (signal, reader, _) = &mut self.signals[i];
                    let mut bytes = [0u8; 64];
                    while matches!(reader.read(&mut bytes), Ok(n) if n > 0) {}
                    events.push(Event::Signal(*signal));
                }
                Source::ChildSignal => {
                    let mut bytes = [0u8; 64];
                    while matches!(self.child_signal.0.read(&mut bytes), Ok(n) if n > 0) {}
                    for (i, child) in children.iter_mut().enumerate() {
                        match child.stop_change()? {
                            Some(true) => events.push(Event::Stopped(i)),
                            Some(false) => events.push(Event::Continued(i)),
                            None => {}
                        }
                    }
                }
                Source::Watched(token) => events.push(Event::Readable(token)),
                Source::Stdout(i) => {
                    let mut lines = Vec::new();
                    let closed = children[i].read_lines(&mut lines)?;
                    events.extend(lines.into_iter().map(|line| Event::Line(i, line)));
                    if closed {
                        events.push(Event::Closed(i));
                    }
                }
                Source::Exit => {}
            }
        }
        // Exits last: a child's last lines come before its end.
        for (i, child) in children.iter_mut().enumerate() {
            if child.exit.is_none() {
                if let Some(status) = child.try_reap()? {
                    events.push(Event::Exited(i, status));
                }
            }
        }
        Ok(events)
    }
}

impl Drop for EventLoop {
    fn drop(&mut self) {
        for (_, _, id) in self.signals.drain(..) {
            signal_hook::low_level::unregister(id);
        }
        signal_hook::low_level::unregister(self.child_signal.1);
    }
}
