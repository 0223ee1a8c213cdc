//! OpenIGTLink against an independent implementation, `pyigtl` (pinned in
//! tests/peer/requirements.txt; scripts/test installs it): a software-in-the-loop run fed through
//! a pyigtl server (tests/peer/igtl_relay.py relays the simulated tracker's stream, as PLUS
//! serves a tracked tool) tracks as well as the CTRP-fed run and stops the robot when that
//! server dies; a pyigtl client reads what `ctr-control tip-send --igtl` serves.
//!
//! The SIL runs are real-time runs of a few seconds; they run one at a time (a lock). No test
//! asserts on timing.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;

mod peer_common;
use peer_common::{free_port, python, require, root};

static SERIAL: Mutex<()> = Mutex::new(());

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ctr-igtl-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

struct Out {
    code: i32,
    stdout: String,
    stderr: String,
}

/// A SIL run of config/sim-pc.toml with `extra` arguments.
fn sil(extra: &[&str], name: &str) -> (Out, serde_json::Value) {
    let js = tmp(&format!("{name}.json"));
    let o = Command::new(env!("CARGO_BIN_EXE_ctr-control"))
        .current_dir(root())
        .env("RUST_LOG", "info")
        .args(["run", "--config", "config/sim-pc.toml", "--sim", "--quiet"])
        .arg("--log")
        .arg(tmp(&format!("{name}.csv")))
        .arg("--summary-json")
        .arg(&js)
        .args(extra)
        .output()
        .unwrap();
    let out = Out {
        code: o.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    };
    let v = std::fs::read_to_string(&js)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    (out, v)
}

/// The relay, killed on drop (stdin closed first: it stops and reports).
struct Relay {
    child: Child,
}

impl Relay {
    fn start(source: u16, serve: u16, serve_s: f64) -> Relay {
        let mut child = Command::new(python())
            .arg(root().join("tests/peer/igtl_relay.py"))
            .args(["--source-port", &source.to_string()])
            .args(["--serve-port", &serve.to_string()])
            .args(["--serve-s", &serve_s.to_string()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.as_mut().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert_eq!(line.trim(), "ready", "the relay did not start: {line:?}");
        Relay { child }
    }

    /// Stops the relay; what it relayed.
    fn finish(mut self) -> u64 {
        drop(self.child.stdin.take());
        let mut text = String::new();
        use std::io::Read;
        self.child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut text)
            .unwrap();
        let _ = self.child.wait();
        let v: serde_json::Value = text
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str(l).ok())
            .unwrap_or_else(|| panic!("no report from the relay: {text:?}"));
        v["relayed"].as_u64().unwrap()
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn assert_drives_safe(o: &Out) {
    assert!(
        o.stderr
            .contains("every drive de-energised (power stage off, statusword checked per node)")
            && o.stderr
                .contains("SIL check: every simulated drive has its power stage off"),
        "a drive was not confirmed off:\n{}",
        o.stderr
    );
}

/// The same 10 s of the paper circle, the same simulated tracker (30 Hz, 20 um noise, 10 ms
/// latency, 2 % dropouts, the same seed), once as CTRP datagrams and once through pyigtl's
/// server: the true-tip RMSE of the OpenIGTLink run is within 10 % of the CTRP run's.
#[test]
fn a_sil_run_fed_by_a_pyigtl_server_tracks_as_well_as_the_ctrp_fed_run() {
    require("pyigtl");
    let _g = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let (a, va) = sil(&["--duration", "10"], "ctrp");
    assert_eq!(a.code, 0, "{}\n{}", a.stdout, a.stderr);
    let (ps, pr) = (free_port(), free_port());
    let relay = Relay::start(ps, pr, 0.0);
    let (b, vb) = sil(
        &[
            "--duration",
            "10",
            "--tracker-kind",
            "igtl",
            "--sil-igtl-bind",
            &format!("127.0.0.1:{ps}"),
            "--tracker-server",
            &format!("127.0.0.1:{pr}"),
        ],
        "igtl",
    );
    let relayed = relay.finish();
    assert_eq!(b.code, 0, "{}\n{}", b.stdout, b.stderr);
    assert_drives_safe(&b);
    assert!(
        b.stderr.contains("OpenIGTLink tracker connected"),
        "{}",
        b.stderr
    );
    let rmse = |v: &serde_json::Value| v["summary"]["rmse_mm"].as_f64().unwrap();
    let (ra, rb) = (rmse(&va), rmse(&vb));
    eprintln!("true-tip RMSE: CTRP {ra:.4} mm, OpenIGTLink through pyigtl {rb:.4} mm");
    // The two runs are made at different moments of a shared machine's load: the OpenIGTLink
    // run may be worse by 10 % or 0.05 mm (a third of the SIL test's bound), whichever is more
    assert!(
        rb - ra <= (0.1 * ra).max(0.05) && rb < 0.3,
        "true-tip RMSE {rb:.4} mm over OpenIGTLink (pyigtl), {ra:.4} mm over CTRP"
    );
    // no hold but those of a tracker sample more than its limit old (a stalled relay)
    let holds = vb["summary"]["holds"].as_u64().unwrap();
    assert_eq!(
        holds.saturating_sub(vb["tracker_holds"].as_u64().unwrap()),
        0,
        "{}",
        b.stdout
    );
    assert_eq!(vb["failed_steps"].as_u64(), Some(0), "{}", b.stdout);
    // about 30 Hz x 10 s x 98 %, every one the relay sent accepted, but for those a stalled
    // relay or receiver delivered later than the stale limit (timing, not the transport)
    let t = &vb["tracker"];
    let accepted = t["accepted"].as_u64().unwrap();
    let stale = t["rejected"]["Stale"].as_u64().unwrap();
    assert!(
        (250..=320).contains(&(accepted + stale)) && accepted + stale + 3 >= relayed,
        "accepted {accepted} of {relayed} relayed: {t}"
    );
    assert_eq!(t["rejected_total"].as_u64(), Some(stale), "{t}");
    assert_eq!(t["sessions"].as_u64(), Some(1), "{t}");
}

/// The pyigtl server stops 3 s into the run: the client's link goes down ("closed by the
/// server", then refused reconnections), the tracker is stale, then lost: quick stop, every
/// drive de-energised, exit 3, the cause in the log.
#[test]
fn the_robot_stops_when_the_pyigtl_server_dies() {
    require("pyigtl");
    let _g = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let (ps, pr) = (free_port(), free_port());
    let relay = Relay::start(ps, pr, 3.0);
    let (o, v) = sil(
        &[
            "--duration",
            "20",
            "--tracker-kind",
            "igtl",
            "--sil-igtl-bind",
            &format!("127.0.0.1:{ps}"),
            "--tracker-server",
            &format!("127.0.0.1:{pr}"),
        ],
        "igtl-dies",
    );
    let relayed = relay.finish();
    assert!(relayed > 50, "{relayed}");
    assert_eq!(o.code, 3, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(&o);
    let lost = o
        .stderr
        .lines()
        .find(|l| l.contains("tracker lost"))
        .unwrap_or_else(|| panic!("no tracker-lost line:\n{}", o.stderr));
    assert!(
        lost.contains(&format!("127.0.0.1:{pr}"))
            && (lost.contains("closed the connection") || lost.contains("cannot connect")),
        "the cause is not in the tracker-lost line: {lost}"
    );
    assert!(
        o.stderr
            .contains("the server closed the connection; reconnecting"),
        "{}",
        o.stderr
    );
    // it stopped a few seconds in, not at the end of the 20 s
    let samples = v["samples"].as_u64().unwrap_or(0);
    assert!((200..1000).contains(&samples), "{samples}");
}

/// `tip-send --igtl` serves a CSV as TRANSFORM messages: pyigtl's client reads the rows' positions
/// in millimetres (identity rotation), the timestamps 50 ms apart, and nothing for the row
/// without a measurement.
#[test]
fn tip_send_igtl_is_read_by_a_pyigtl_client() {
    require("pyigtl");
    let csv = tmp("tips.csv");
    let mut f = std::fs::File::create(&csv).unwrap();
    writeln!(f, "time_s,x_m,y_m,z_m").unwrap();
    let rows: Vec<(f64, Option<[f64; 3]>)> = (0..20)
        .map(|k| {
            let t = 0.05 * f64::from(k);
            let p = (k != 7).then(|| [0.001 * f64::from(k), -0.0025, 0.15 + 1e-5 * f64::from(k)]);
            (t, p)
        })
        .collect();
    for (t, p) in &rows {
        match p {
            Some(p) => writeln!(f, "{t},{},{},{}", p[0], p[1], p[2]).unwrap(),
            None => writeln!(f, "{t},nan,nan,nan").unwrap(),
        }
    }
    drop(f);
    let mut send = Command::new(env!("CARGO_BIN_EXE_ctr-control"))
        .args(["tip-send", "--csv"])
        .arg(&csv)
        .args(["--igtl", "127.0.0.1:0", "--wait-client-s", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(send.stdout.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port: u16 = line
        .trim()
        .rsplit_once(':')
        .and_then(|(_, p)| p.parse().ok())
        .unwrap_or_else(|| panic!("no address printed: {line:?}"));
    let read = Command::new(python())
        .arg(root().join("tests/peer/igtl_read.py"))
        .args(["--port", &port.to_string(), "--count", "19"])
        .output()
        .unwrap();
    let st = send.wait().unwrap();
    let mut err = String::new();
    use std::io::Read;
    send.stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(st.success(), "{err}");
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    let msgs: Vec<serde_json::Value> = String::from_utf8_lossy(&read.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // pyigtl keeps the newest message per device: a reader late by a frame may miss one
    assert!(msgs.len() >= 17, "{} of 19 read: {msgs:?}", msgs.len());
    // each message is the row k whose x is k mm; its timestamp is 50 ms per row after the first
    // one read's
    let mut first: Option<(usize, f64)> = None;
    for m in &msgs {
        assert_eq!(
            (m["type"].as_str(), m["device"].as_str()),
            (Some("TRANSFORM"), Some("TipToTracker")),
            "{m}"
        );
        let mat = &m["matrix"];
        let k = mat[0][3].as_f64().unwrap().round() as usize;
        let p = rows[k]
            .1
            .unwrap_or_else(|| panic!("row {k} has no measurement but was sent: {m}"));
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert_eq!(mat[i][j].as_f64(), Some(want), "{m}");
            }
            let mm = mat[i][3].as_f64().unwrap();
            assert!(
                (mm - p[i] * 1e3).abs() < 1e-4,
                "{mm} mm against {} m: {m}",
                p[i]
            );
        }
        let ts = m["timestamp"].as_f64().unwrap();
        let (k0, t0) = *first.get_or_insert((k, ts));
        let dt = ts - t0;
        assert!(
            (dt - 0.05 * (k as f64 - k0 as f64)).abs() < 1e-5,
            "row {k} at +{dt} s after row {k0}"
        );
    }
    assert!(err.contains("OpenIGTLink TRANSFORM messages"), "{err}");
}
