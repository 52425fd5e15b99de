//! Two "hosts" on one machine for the tests of flights across hosts (docs/architecture.md §13,
//! issue 16 point 5): two network namespaces joined by a veth pair with addresses of a private
//! range that exist only inside them, each with a host name of its own (a UTS namespace), and the
//! second with a mount namespace of its own whose `/dev/shm` is a private tmpfs and whose
//! iceoryx2 base is a directory of its own (`TMPDIR`, `XDG_RUNTIME_DIR`): nothing reaches one
//! host from the other except over the link. [`Hosts`] removes everything when dropped — also
//! when the test fails — and every pair has names of its own, so tests may run in parallel.

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Mutex;

/// The plant's host's address on the link.
pub const A_ADDRESS: &str = "10.213.0.1";
/// The other host's.
pub const B_ADDRESS: &str = "10.213.0.2";
/// The plant's host name.
pub const A_NAME: &str = "kestrel-a";
/// The other host's name.
pub const B_NAME: &str = "kestrel-b";

static PAIRS: AtomicU32 = AtomicU32::new(0);

/// A pair of network namespaces, `a` (the plant's host) and `b` (the other), linked by a veth
/// pair: A_ADDRESS/30 in `a`, B_ADDRESS/30 in `b`.
pub struct Hosts {
    pub a: String,
    pub b: String,
    veth_a: String,
    /// The other host's own directory: its TMPDIR and HOME, and its XDG_RUNTIME_DIR under it.
    pub b_dir: PathBuf,
    /// Processes started in the namespaces, each the leader of a process group of its own:
    /// killed, group and all, when the pair is dropped.
    groups: Mutex<Vec<u32>>,
}

fn ip(args: &[&str]) {
    let output = Command::new("ip").args(args).output().unwrap_or_else(|e| panic!("ip {}: {e} (is iproute2 installed?)", args.join(" ")));
    assert!(output.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&output.stderr));
}

impl Hosts {
    /// Make the pair. Needs root: without it the test fails here, loudly, never passes.
    pub fn new() -> Hosts {
        // SAFETY: geteuid has no preconditions.
        let euid = unsafe { libc::geteuid() };
        assert_eq!(euid, 0, "this test makes network namespaces (ip netns) and mounts a tmpfs: it must run as root (CI does)");
        let n = PAIRS.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}{n}", std::process::id() % 100_000);
        let (a, b) = (format!("k16-{tag}-a"), format!("k16-{tag}-b"));
        // Interface names: at most 15 bytes.
        let (veth_a, veth_b) = (format!("ka{tag}"), format!("kb{tag}"));
        // Short: the iceoryx2 base under it must leave room for a socket path (108 bytes), or
        // Kestrel falls back to $HOME's, which the hosts would share.
        let b_dir = std::env::temp_dir().join(format!("k16-{tag}"));
        let hosts = Hosts { a: a.clone(), b: b.clone(), veth_a: veth_a.clone(), b_dir: b_dir.clone(), groups: Mutex::new(Vec::new()) };
        // From here on, Drop removes whatever was made.
        ip(&["netns", "add", &a]);
        ip(&["netns", "add", &b]);
        ip(&["link", "add", &veth_a, "netns", &a, "type", "veth", "peer", "name", &veth_b, "netns", &b]);
        for (ns, dev, address) in [(&a, &veth_a, A_ADDRESS), (&b, &veth_b, B_ADDRESS)] {
            ip(&["-n", ns, "addr", "add", &format!("{address}/30"), "dev", dev]);
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        let xdg = b_dir.join("xdg");
        std::fs::create_dir_all(&xdg).expect("the other host's directory");
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&b_dir, std::fs::Permissions::from_mode(0o700)).expect("private");
        std::fs::set_permissions(&xdg, std::fs::Permissions::from_mode(0o700)).expect("private");
        hosts
    }

    /// `tcp/A_ADDRESS:PORT`.
    pub fn a_endpoint(port: u16) -> String {
        format!("tcp/{A_ADDRESS}:{port}")
    }

    /// `program ARGS` on the plant's host: its network namespace and host name; the machine's
    /// shared memory (the test's own, so that the test can check what the run left there).
    pub fn on_a(&self, program: &str) -> Command {
        let mut command = Command::new("ip");
        command.args([
            "netns",
            "exec",
            &self.a,
            "unshare",
            "--uts",
            "sh",
            "-c",
            &format!("hostname {A_NAME} && exec \"$@\""),
            "sh",
            program,
        ]);
        command.process_group(0);
        command
    }

    /// `program ARGS` on the other host: its network namespace, host name, a private tmpfs on
    /// `/dev/shm` and a directory of its own for TMPDIR and the iceoryx2 base. After the program
    /// ends, what its `/dev/shm` still holds is listed in `b_dir/shm-left` (it must be empty).
    pub fn on_b(&self, program: &str) -> Command {
        let left = self.b_dir.join("shm-left");
        let script = format!(
            "hostname {B_NAME} && mount -t tmpfs -o mode=1777,size=512m kestrel-b-shm /dev/shm && \"$@\"; status=$?; ls -A /dev/shm > {}; exit $status",
            left.display()
        );
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", &self.b, "unshare", "--mount", "--propagation", "private", "--uts", "sh", "-c", &script, "sh", program])
            .env("TMPDIR", &self.b_dir)
            .env("HOME", &self.b_dir)
            .env("XDG_RUNTIME_DIR", self.b_dir.join("xdg"));
        command.process_group(0);
        command
    }

    /// Spawn `command` (made by [`Hosts::on_a`] or [`Hosts::on_b`]), its group killed at the end.
    pub fn spawn(&self, command: &mut Command, stdout: Stdio, stderr: Stdio) -> Child {
        let child = command.stdin(Stdio::null()).stdout(stdout).stderr(stderr).spawn().expect("a command in a namespace starts");
        self.track(child.id());
        child
    }

    /// Kill the process group led by `pid` when the pair is dropped.
    pub fn track(&self, pid: u32) {
        self.groups.lock().expect("groups").push(pid);
    }

    /// What the other host's `/dev/shm` held when its program ended.
    pub fn b_shm_left(&self) -> String {
        std::fs::read_to_string(self.b_dir.join("shm-left")).unwrap_or_else(|e| format!("(not listed: {e})"))
    }

    /// A TCP relay on the other host, listening on its loopback at `port`, that carries each
    /// connection to `to` (over the link) and back, every byte at least `delay` late in each direction:
    /// the link's added delay, made in user space because the kernels this runs on have no
    /// `sch_netem` (docs/architecture.md §13). Its threads live in the other host's network
    /// namespace (`setns`, which a thread's children inherit) and end with their connections.
    pub fn delayed_relay(&self, port: u16, to: std::net::SocketAddr, delay: std::time::Duration) {
        let netns = std::fs::File::open(format!("/run/netns/{}", self.b)).expect("the other host's network namespace");
        let (ready_tx, ready) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::os::fd::AsRawFd;
            // SAFETY: setns with a namespace descriptor; it moves this thread only.
            assert_eq!(unsafe { libc::setns(netns.as_raw_fd(), libc::CLONE_NEWNET) }, 0, "setns: {}", std::io::Error::last_os_error());
            let listener = std::net::TcpListener::bind(("127.0.0.1", port)).expect("the relay listens");
            ready_tx.send(()).expect("the test waits");
            for inbound in listener.incoming().flatten() {
                let Ok(outbound) = std::net::TcpStream::connect(to) else { continue };
                for (from, into) in [(&inbound, &outbound), (&outbound, &inbound)] {
                    let (from, into) = (from.try_clone().expect("a socket"), into.try_clone().expect("a socket"));
                    delayed_copy(from, into, delay);
                }
            }
        });
        ready.recv().expect("the relay started");
    }

    /// Cut the link (both directions): the veth goes down on the plant's side.
    pub fn partition(&self) {
        ip(&["-n", &self.a, "link", "set", &self.veth_a, "down"]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for pid in self.groups.lock().map(|g| g.clone()).unwrap_or_default() {
            // SAFETY: kill with a process group id and a valid signal.
            unsafe { libc::kill(-(pid as i32), libc::SIGKILL) };
        }
        // Let the killed processes go before their namespaces do.
        std::thread::sleep(std::time::Duration::from_millis(100));
        // Deleting a namespace deletes the veth end in it, and with it the pair.
        for ns in [&self.a, &self.b] {
            let _ = Command::new("ip").args(["netns", "del", ns]).output();
        }
        let _ = std::fs::remove_dir_all(&self.b_dir);
    }
}

/// Copy `from` to `into`, each chunk written at least `delay` after it was read (two threads: one reads
/// and stamps, one waits and writes, so that a slow write never delays a read's stamp).
fn delayed_copy(mut from: std::net::TcpStream, mut into: std::net::TcpStream, delay: std::time::Duration) {
    use std::io::{Read, Write};
    let _ = from.set_nodelay(true);
    let _ = into.set_nodelay(true);
    let (chunks, arriving) = std::sync::mpsc::channel::<(std::time::Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buffer = vec![0u8; 65536];
        while let Ok(n) = from.read(&mut buffer) {
            if n == 0 || chunks.send((std::time::Instant::now() + delay, buffer[..n].to_vec())).is_err() {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        // SAFETY: prctl on this thread with an integer argument. A timer slack of 1 ns: the
        // normal scheduler's 50 µs would add a quarter to each 0.2 ms sleep.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        for (due, chunk) in arriving {
            // At least `delay`: a sleep wakes late, never early (spinning instead would take a
            // core of the two from the flight).
            std::thread::sleep(due.saturating_duration_since(std::time::Instant::now()));
            if into.write_all(&chunk).is_err() {
                break;
            }
        }
        let _ = into.shutdown(std::net::Shutdown::Write);
    });
}
