//! Helpers of the Python peer tests: find Python, check the pinned packages (fail, never skip), run a peer script
//! bounded in time.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The Python interpreter (`CTR_PYTHON` or `python3`).
pub fn python() -> String {
    std::env::var("CTR_PYTHON").unwrap_or_else(|_| "python3".to_owned())
}

/// The peer folder.
pub fn peer_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("peer")
}

const INSTALL: &str = "install them with: pip install -r crates/ctr-hw/peer/requirements.txt \
                       (or set CTR_PYTHON to an interpreter that has them)";

/// Panics with an install hint unless python-canopen and python-can import with the pinned versions.
pub fn require_python_packages() {
    let req = std::fs::read_to_string(peer_dir().join("requirements.txt"))
        .expect("peer/requirements.txt");
    let out = Command::new(python())
        .args(["-c", "import canopen, can; print(canopen.__version__); print(can.__version__)"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}; the peer tests need Python 3 with canopen and python-can; {INSTALL}", python()));
    if !out.status.success() {
        panic!(
            "the Python peer packages are missing ({}): {INSTALL}",
            String::from_utf8_lossy(&out.stderr)
                .trim()
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut lines = text.lines();
    let (co, pc) = (lines.next().unwrap_or(""), lines.next().unwrap_or(""));
    for (name, have) in [("canopen", co), ("python-can", pc)] {
        let want = req
            .lines()
            .find_map(|l| l.strip_prefix(&format!("{name}==")))
            .unwrap_or_else(|| panic!("{name} is not pinned in requirements.txt"));
        assert_eq!(
            have,
            want.trim(),
            "{name} {have} installed but {want} pinned; {INSTALL}"
        );
    }
}

/// A running peer script, killed on drop.
pub struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
    stderr: mpsc::Receiver<String>,
}

impl Peer {
    /// Starts `script` (in peer/) with `args`.
    pub fn start(script: &str, args: &[String]) -> Peer {
        let mut child = Command::new(python())
            .arg(peer_dir().join(script))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}; {INSTALL}", python()));
        let (tx, lines) = mpsc::channel();
        let out = child.stdout.take().expect("stdout");
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        let (etx, stderr) = mpsc::channel();
        let err = child.stderr.take().expect("stderr");
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(Result::ok) {
                let _ = etx.send(l);
            }
        });
        let stdin = child.stdin.take();
        Peer {
            child,
            stdin,
            lines,
            stderr,
        }
    }

    fn stderr_text(&self) -> String {
        self.stderr.try_iter().collect::<Vec<_>>().join("\n")
    }

    /// Waits for a stdout line starting with `prefix`; panics (with the peer's stderr) on timeout or exit.
    pub fn wait_line(&mut self, prefix: &str, timeout: Duration) -> String {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self
                .lines
                .recv_timeout(left.min(Duration::from_millis(100)))
            {
                Ok(l) if l.starts_with(prefix) => return l,
                Ok(_) => {}
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if let Ok(Some(st)) = self.child.try_wait() {
                        std::thread::sleep(Duration::from_millis(100));
                        let err = self.stderr_text();
                        if err.contains("MISSING_PYTHON_PACKAGES") {
                            panic!("{err}");
                        }
                        panic!("peer exited ({st}) before printing {prefix:?}:\n{err}");
                    }
                    if left.is_zero() {
                        panic!(
                            "peer did not print {prefix:?} within {timeout:?}:\n{}",
                            self.stderr_text()
                        );
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    std::thread::sleep(Duration::from_millis(200));
                    panic!(
                        "peer closed stdout before {prefix:?}:\n{}",
                        self.stderr_text()
                    );
                }
            }
        }
    }

    /// Sends one command line to the peer's stdin and waits for its answer line (starting with `prefix`).
    pub fn command(&mut self, cmd: &str, prefix: &str, timeout: Duration) -> String {
        let s = self.stdin.as_mut().expect("peer stdin open");
        s.write_all(format!("{cmd}\n").as_bytes())
            .expect("write to the peer");
        s.flush().expect("flush the peer's stdin");
        self.wait_line(prefix, timeout)
    }

    /// Closes stdin (asks the peer to exit) and waits up to `timeout` for it.
    pub fn finish(mut self, timeout: Duration) {
        if let Some(mut s) = self.stdin.take() {
            let _ = s.write_all(b"\n");
        }
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        drop(self.stdin.take());
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}
