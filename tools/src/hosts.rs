//! Two "hosts" on one machine, for the tests of flights across hosts and `kestrel bench --remote`
//! (docs/architecture.md §13): two network namespaces joined by a veth pair with addresses of a private
//! range that exist only inside them, each with a host name of its own (a UTS namespace), and the
//! second with a mount namespace of its own whose `/dev/shm` is a private tmpfs and whose
//! iceoryx2 base is a directory of its own (`TMPDIR`, `XDG_RUNTIME_DIR`): nothing reaches one
//! host from the other except over the link. [`Hosts`] removes everything when dropped — also
//! when a test fails or the bench stops on an error — and every pair has names of its own, so
//! that pairs may exist side by side. The link can be degraded as a real one is: delayed (a
//! user-space [`Relay`], since the kernels this runs on have no `sch_netem`), lossy (an
//! nftables rule, [`Hosts::lose`]) or cut ([`Hosts::partition`]).

use anyhow::{anyhow, bail, Context};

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
    /// The other host's own directory: its TMPDIR, HOME and XDG_RUNTIME_DIR, so that its
    /// iceoryx2 base is `<b_dir>/kestrel`.
    pub b_dir: PathBuf,
    /// Processes started in the namespaces, each the leader of a process group of its own:
    /// killed, group and all, when the pair is dropped.
    groups: Mutex<Vec<u32>>,
}

/// Run `program ARGS`; its stderr is the error when it fails.
fn run(program: &str, args: &[&str], missing: &str) -> anyhow::Result<()> {
    let output = Command::new(program).args(args).output().with_context(|| format!("{program} {}: {missing}", args.join(" ")))?;
    if !output.status.success() {
        bail!("{program} {}: {}", args.join(" "), String::from_utf8_lossy(&output.stderr).trim());
    }
    Ok(())
}

fn ip(args: &[&str]) -> anyhow::Result<()> {
    run("ip", args, "cannot run it (is iproute2 installed?)")
}

impl Hosts {
    /// Make the pair. Needs root (network namespaces, a tmpfs): `why` says what for, in the error
    /// without it.
    pub fn new(why: &str) -> anyhow::Result<Hosts> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            bail!("{why} makes two network namespaces (ip netns) and mounts a tmpfs: run it as root");
        }
        let n = PAIRS.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}{n}", std::process::id() % 100_000);
        let (a, b) = (format!("k16-{tag}-a"), format!("k16-{tag}-b"));
        // Interface names: at most 15 bytes.
        let (veth_a, veth_b) = (format!("ka{tag}"), format!("kb{tag}"));
        // Short, and so in /tmp whatever TMPDIR says: the iceoryx2 base under it must leave room
        // for a socket path (108 bytes), or Kestrel passes it over for `/tmp/kestrel-$UID`,
        // which the hosts would share (and the other host's runs would leave behind).
        let b_dir = std::path::Path::new("/tmp").join(format!("k16-{tag}"));
        if !runtime::runs::fits(&b_dir.join("kestrel")) {
            bail!("the other host's directory {} is too long for iceoryx2's socket paths", b_dir.display());
        }
        let hosts = Hosts { a: a.clone(), b: b.clone(), veth_a: veth_a.clone(), b_dir: b_dir.clone(), groups: Mutex::new(Vec::new()) };
        // From here on, Drop removes whatever was made.
        ip(&["netns", "add", &a])?;
        ip(&["netns", "add", &b])?;
        ip(&["link", "add", &veth_a, "netns", &a, "type", "veth", "peer", "name", &veth_b, "netns", &b])?;
        for (ns, dev, address) in [(&a, &veth_a, A_ADDRESS), (&b, &veth_b, B_ADDRESS)] {
            ip(&["-n", ns, "addr", "add", &format!("{address}/30"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        // Made by this process, mode 0700 from the start: nothing another user made is trusted.
        use std::os::unix::fs::DirBuilderExt;
        let mut private = std::fs::DirBuilder::new();
        private.mode(0o700);
        private.create(&b_dir).with_context(|| format!("cannot create the other host's directory {}", b_dir.display()))?;
        Ok(hosts)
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
            .env("XDG_RUNTIME_DIR", &self.b_dir);
        command.process_group(0);
        command
    }

    /// Spawn `command` (made by [`Hosts::on_a`] or [`Hosts::on_b`]), its group killed at the end.
    pub fn spawn(&self, command: &mut Command, stdout: Stdio, stderr: Stdio) -> anyhow::Result<Child> {
        let child = command.stdin(Stdio::null()).stdout(stdout).stderr(stderr).spawn().context("cannot start a command in a namespace")?;
        self.track(child.id());
        Ok(child)
    }

    /// Kill the process group led by `pid` when the pair is dropped.
    pub fn track(&self, pid: u32) {
        if let Ok(mut groups) = self.groups.lock() {
            groups.push(pid);
        }
    }

    /// What the other host's `/dev/shm` held when its program ended.
    pub fn b_shm_left(&self) -> String {
        std::fs::read_to_string(self.b_dir.join("shm-left")).unwrap_or_else(|e| format!("(not listed: {e})"))
    }

    /// A TCP relay on the other host, listening on its loopback at `port`, that carries each
    /// connection to `to` (over the link) and back, every byte at least `delay` late in each
    /// direction: the link's added delay, made in user space because the kernels this runs on
    /// have no `sch_netem` (docs/architecture.md §13). It stops taking connections when dropped;
    /// a connection's threads end with it.
    pub fn delayed_relay(&self, port: u16, to: std::net::SocketAddr, delay: std::time::Duration) -> anyhow::Result<Relay> {
        let netns = std::fs::File::open(format!("/run/netns/{}", self.b)).context("cannot open the other host's network namespace")?;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopped = stop.clone();
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let accepting = std::thread::Builder::new()
            .name("link relay".into())
            .spawn(move || {
                use std::os::fd::AsRawFd;
                // SAFETY: setns with a namespace descriptor; it moves this thread only.
                if unsafe { libc::setns(netns.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
                    let _ = ready_tx.send(Err(anyhow!("setns: {}", std::io::Error::last_os_error())));
                    return;
                }
                let listener = match std::net::TcpListener::bind(("127.0.0.1", port)).and_then(|l| l.set_nonblocking(true).map(|()| l)) {
                    Ok(listener) => listener,
                    Err(e) => {
                        let _ = ready_tx.send(Err(anyhow!("the relay cannot listen on 127.0.0.1:{port}: {e}")));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok(()));
                while !stopped.load(Ordering::Relaxed) {
                    let inbound = match listener.accept() {
                        Ok((inbound, _)) => inbound,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                            std::thread::sleep(std::time::Duration::from_millis(20));
                            continue;
                        }
                        Err(_) => continue,
                    };
                    let Ok(outbound) = std::net::TcpStream::connect(to) else { continue };
                    if inbound.set_nonblocking(false).is_err() {
                        continue;
                    }
                    for (from, into) in [(&inbound, &outbound), (&outbound, &inbound)] {
                        if let (Ok(from), Ok(into)) = (from.try_clone(), into.try_clone()) {
                            delayed_copy(from, into, delay);
                        }
                    }
                }
            })
            .context("cannot start the relay's thread")?;
        ready.recv().map_err(|_| anyhow!("the relay's thread ended before it listened"))??;
        Ok(Relay { stop, accepting: Some(accepting) })
    }

    /// Lose `percent` of the packets the plant's host sends over the link, at random (an
    /// nftables rule in its namespace; `nft` from the nftables package). Again with 0: none.
    pub fn lose(&self, percent: u32) -> anyhow::Result<()> {
        if percent > 100 {
            bail!("a loss of {percent} %: expected 0 to 100");
        }
        let nft = |args: &[&str]| -> anyhow::Result<()> {
            let mut all = vec!["netns", "exec", &self.a, "nft"];
            all.extend(args);
            run("ip", &all, "cannot run it")
        };
        let _ = nft(&["delete", "table", "inet", "kestrel_loss"]);
        if percent > 0 {
            nft(&["add", "table", "inet", "kestrel_loss"]).context("nft failed: a lossy link needs nft, from Debian's nftables package")?;
            nft(&["add", "chain", "inet", "kestrel_loss", "out", "{ type filter hook output priority 0 ; }"])?;
            let rule = format!("oifname \"{}\" numgen random mod 100 < {percent} counter drop", self.veth_a);
            nft(&["add", "rule", "inet", "kestrel_loss", "out", &rule])?;
        }
        Ok(())
    }

    /// Packets [`Hosts::lose`] has dropped so far (its rule's counter).
    pub fn lost_packets(&self) -> anyhow::Result<u64> {
        let output = Command::new("ip")
            .args(["netns", "exec", &self.a, "nft", "list", "table", "inet", "kestrel_loss"])
            .output()
            .context("cannot run nft")?;
        let listing = String::from_utf8_lossy(&output.stdout);
        let packets = listing.split_whitespace().skip_while(|word| *word != "packets").nth(1);
        packets.and_then(|n| n.parse().ok()).ok_or_else(|| anyhow!("no loss rule's counter in: {}", listing.trim()))
    }

    /// Cut the link (both directions): the veth goes down on the plant's side.
    pub fn partition(&self) -> anyhow::Result<()> {
        ip(&["-n", &self.a, "link", "set", &self.veth_a, "down"])
    }

    /// Mend a [`Hosts::partition`]: the veth up again, its address as before.
    pub fn heal(&self) -> anyhow::Result<()> {
        ip(&["-n", &self.a, "link", "set", &self.veth_a, "up"])
    }
}

/// A running [`Hosts::delayed_relay`]: it stops taking connections when dropped.
pub struct Relay {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    accepting: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(accepting) = self.accepting.take() {
            let _ = accepting.join();
        }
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
    let _ = std::thread::Builder::new().name("relay read".into()).spawn(move || {
        let mut buffer = vec![0u8; 65536];
        while let Ok(n) = from.read(&mut buffer) {
            if n == 0 || chunks.send((std::time::Instant::now() + delay, buffer[..n].to_vec())).is_err() {
                break;
            }
        }
    });
    let _ = std::thread::Builder::new().name("relay write".into()).spawn(move || {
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
