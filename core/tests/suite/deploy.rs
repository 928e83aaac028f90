//! `scripts/deploy` against a real ssh server on the loopback address: Debian's sshd started
//! by the test with its own host key, user key and configuration; the deploy installs into a
//! temporary folder, writes the systemd user unit beside it, and starts, reports, logs and
//! stops the service through `mimicctl` (this machine's PID 1 is not systemd). The deployed
//! binary is this build's `mimic`, run against the mock LoLA and a live MVN stream address, so
//! the service stays up until it is stopped.

#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    reason = "test code: a failed setup fails the test"
)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tool(path: &str) -> PathBuf {
    let p = PathBuf::from(path);
    assert!(
        p.exists(),
        "{path} is missing: install Debian's openssh-server and openssh-client (scripts/test does)"
    );
    p
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// An sshd on 127.0.0.1 that admits the current user with one key, killed on drop.
struct Sshd {
    child: Child,
    port: u16,
    key: PathBuf,
    _dir: tempfile_dir::TempDir,
}

impl Drop for Sshd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn keygen(path: &Path) {
    let ok = Command::new(tool("/usr/bin/ssh-keygen"))
        .args(["-q", "-t", "ed25519", "-N", "", "-f"])
        .arg(path)
        .status()
        .unwrap()
        .success();
    assert!(ok, "ssh-keygen {}", path.display());
}

fn start_sshd() -> Sshd {
    let dir = tempfile_dir::TempDir::new("mimic-sshd");
    let d = dir.path();
    keygen(&d.join("host_key"));
    keygen(&d.join("user_key"));
    std::fs::copy(d.join("user_key.pub"), d.join("authorized_keys")).unwrap();
    // sshd's privilege separation directory.
    std::fs::create_dir_all("/run/sshd").unwrap();
    let port = free_tcp_port();
    let config = format!(
        "Port {port}\nListenAddress 127.0.0.1\nHostKey {host}\nAuthorizedKeysFile {keys}\n\
         PasswordAuthentication no\nKbdInteractiveAuthentication no\nPermitRootLogin yes\n\
         UsePAM no\nStrictModes no\nPidFile {pid}\n",
        host = d.join("host_key").display(),
        keys = d.join("authorized_keys").display(),
        pid = d.join("sshd.pid").display(),
    );
    std::fs::write(d.join("sshd_config"), config).unwrap();
    let child = Command::new(tool("/usr/sbin/sshd"))
        .args(["-D", "-e", "-f"])
        .arg(d.join("sshd_config"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let sshd = Sshd {
        child,
        port,
        key: d.join("user_key"),
        _dir: dir,
    };
    // Wait until it accepts connections.
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < Duration::from_secs(10), "sshd did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    sshd
}

fn user() -> String {
    let out = Command::new("id").arg("-un").output().unwrap();
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// `scripts/deploy 127.0.0.1 ARGS…` through `sshd`, installing under `remote`.
fn deploy(sshd: &Sshd, remote: &Path, args: &[&str]) -> Output {
    let out = Command::new(repo().join("scripts/deploy"))
        .arg("127.0.0.1")
        .args(args)
        .env("NAO_USER", user())
        .env("SSH_PORT", sshd.port.to_string())
        .env(
            "SSH_OPTS",
            format!(
                "-i {} -o StrictHostKeyChecking=no -o UserKnownHostsFile=/dev/null -o LogLevel=ERROR",
                sshd.key.display()
            ),
        )
        .env("MIMIC_BIN", env!("CARGO_BIN_EXE_mimic"))
        .env("MIMIC_REMOTE_DIR", remote.join("mimic"))
        .env("MIMIC_UNIT_DIR", remote.join("units"))
        .output()
        .unwrap();
    assert!(
        out.status.success() || args.first() == Some(&"status"),
        "deploy {args:?}: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Whether process `pid` runs (exists and is not a zombie).
fn alive(pid: &str) -> bool {
    std::fs::read_to_string(format!("/proc/{}/stat", pid.trim()))
        .is_ok_and(|s| s.split_whitespace().nth(2) != Some("Z"))
}

fn text(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn deploy_installs_starts_logs_and_stops_the_service_over_ssh() {
    let sshd = start_sshd();
    let remote = tempfile_dir::TempDir::new("mimic-robot-home");
    let udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = udp.local_addr().unwrap().port();
    drop(udp);
    let udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let remote_port = udp.local_addr().unwrap().port();
    drop(udp);
    let installed = deploy(
        &sshd,
        remote.path(),
        &[
            "install",
            "--robot",
            "mock",
            "--port",
            &port.to_string(),
            "--from",
            "127.0.0.2",
            "--mode",
            "direct",
            "--workbench",
            "127.0.0.1",
            "--remote-port",
            &remote_port.to_string(),
        ],
    );
    assert!(text(&installed).contains("installed on 127.0.0.1"));
    let home = remote.path().join("mimic");
    // What the robot gets: the binary, the models, the LoLA layer, the NAO model, the unit.
    for f in [
        "bin/mimic",
        "models/walking.json",
        "models/standing.json",
        "models/squatting.json",
        "params/lola.toml",
        "nao/naoV50.urdf",
        "run",
        "mimicctl",
        "mimic.env",
    ] {
        assert!(home.join(f).is_file(), "{f} not installed");
    }
    let env = std::fs::read_to_string(home.join("mimic.env")).unwrap();
    assert!(
        env.contains(&format!("MIMIC_SOURCE=mvn://0.0.0.0:{port}?from=127.0.0.2")),
        "{env}"
    );
    assert!(
        env.contains(&format!(
            "MIMIC_REMOTE=0.0.0.0:{remote_port}?from=127.0.0.1"
        )),
        "{env}"
    );
    assert!(env.contains("MIMIC_RECONNECT_S=10"), "{env}");
    let unit = std::fs::read_to_string(remote.path().join("units/mimic.service")).unwrap();
    assert!(
        unit.contains(&format!("ExecStart={}/run", home.display())),
        "{unit}"
    );
    assert!(unit.contains("KillSignal=SIGINT"), "{unit}");

    // Not running yet; start; it runs and logs.
    assert!(text(&deploy(&sshd, remote.path(), &["status"])).contains("not running"));
    assert!(text(&deploy(&sshd, remote.path(), &["start"])).contains("mimic started"));
    let t0 = Instant::now();
    loop {
        let status = text(&deploy(&sshd, remote.path(), &["status"]));
        assert!(status.contains("is running"), "{status}");
        if t0.elapsed() > Duration::from_secs(2) {
            break;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    // The service's remote channel answers the workbench's address with telemetry.
    assert_eq!(
        remote_telemetry(remote_port, Duration::from_secs(10)),
        Some(mimic_core::runtime::Mode::Direct),
        "no telemetry from the service's remote channel"
    );
    // A second start does not start a second robot loop.
    assert!(text(&deploy(&sshd, remote.path(), &["start"])).contains("is running"));
    let pid = std::fs::read_to_string(home.join("mimic.pid")).unwrap();
    assert!(alive(&pid), "pid {pid}");
    // Stop: the process is gone, the log is readable through the deploy command.
    assert!(text(&deploy(&sshd, remote.path(), &["stop"])).contains("mimic stopped"));
    assert!(!alive(&pid), "pid {pid}");
    assert!(text(&deploy(&sshd, remote.path(), &["status"])).contains("not running"));
    std::fs::write(home.join("mimic.log"), "line one\nline two\n").unwrap();
    let log = text(&deploy(&sshd, remote.path(), &["log", "1"]));
    assert_eq!(log.trim(), "line two");
    // Installing again over a running service stops it first.
    deploy(&sshd, remote.path(), &["start"]);
    let pid = std::fs::read_to_string(home.join("mimic.pid")).unwrap();
    let session = repo().join("sessions/demo");
    deploy(
        &sshd,
        remote.path(),
        &[
            "install",
            "--robot",
            "mock",
            "--port",
            &port.to_string(),
            "--workbench",
            "127.0.0.1",
            "--remote-port",
            &remote_port.to_string(),
            "--session",
            session.to_str().unwrap(),
        ],
    );
    assert!(!alive(&pid), "pid {pid}");
    // With a session: it is packed beside the service (its models with it), and the service
    // runs in the session's mode (predict; no --mode given).
    let packed = mimic_core::session::SessionFile::load(&home.join("session")).unwrap();
    assert_eq!(packed.model_paths(&home.join("session")).len(), 3);
    assert!(packed
        .model_paths(&home.join("session"))
        .iter()
        .all(|m| m.is_file()));
    let env = std::fs::read_to_string(home.join("mimic.env")).unwrap();
    assert!(env.contains("MIMIC_SESSION=session"), "{env}");
    deploy(&sshd, remote.path(), &["start"]);
    assert_eq!(
        remote_telemetry(remote_port, Duration::from_secs(10)),
        Some(mimic_core::runtime::Mode::Predict),
        "{}",
        text(&deploy(&sshd, remote.path(), &["log", "20"]))
    );
    deploy(&sshd, remote.path(), &["stop"]);
}

/// Says hello to a remote channel on the loopback address until a telemetry datagram
/// arrives (its tick's mode) or `within` has passed (`None`).
fn remote_telemetry(port: u16, within: Duration) -> Option<mimic_core::runtime::Mode> {
    use mimic_core::runtime::remote::{decode, encode, RemoteMessage};
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut hello = Vec::new();
    encode(&RemoteMessage::Hello, &mut hello).unwrap();
    let mut buf = vec![0u8; 65536];
    let t0 = Instant::now();
    while t0.elapsed() < within {
        let _ = socket.send_to(&hello, ("127.0.0.1", port));
        if let Ok((n, _)) = socket.recv_from(&mut buf) {
            if let Ok(RemoteMessage::Telemetry(t)) = decode(&buf[..n]) {
                return Some(t.output.mode);
            }
        }
    }
    None
}

/// A tiny temporary directory (removed on drop) without another dependency.
mod tempfile_dir {
    use std::path::{Path, PathBuf};

    pub struct TempDir(PathBuf);

    impl TempDir {
        pub fn new(prefix: &str) -> Self {
            static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
            let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let p = std::env::temp_dir().join(format!("{prefix}-{}-{n}", std::process::id()));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }

        pub fn path(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}
