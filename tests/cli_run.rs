//! End-to-end tests of `ctr-control run` in software-in-the-loop mode: the real loop (CAN frames
//! and PDOs to simulated EPOS4 drives, unit conversion, CTRP datagrams over UDP on 127.0.0.1,
//! the deadline clock) against the simulated robot and tracker, with fault injection, and the
//! configuration checks that refuse a run before anything moves.
//!
//! The SIL runs are real-time runs of a few seconds each; they run one at a time (a lock) so
//! that the 2-core CI machine is not oversubscribed. No test asserts on timing.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static SERIAL: Mutex<()> = Mutex::new(());

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ctr-control"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c.env("RUST_LOG", "info");
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ctr-run-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

struct Out {
    code: i32,
    stdout: String,
    stderr: String,
}

fn run(args: &[&str], log: &Path) -> Out {
    let _g = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let o = bin()
        .arg("run")
        .args(args)
        .arg("--quiet")
        .arg("--log")
        .arg(log)
        .output()
        .unwrap();
    Out {
        code: o.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
    }
}

fn sil(extra: &[&str], name: &str) -> Out {
    let log = tmp(&format!("{name}.csv"));
    let mut a = vec!["--config", "config/sim-pc.toml", "--sim"];
    a.extend_from_slice(extra);
    run(&a, &log)
}

/// Every run that got moving ends with the drives disabled: the driver's shutdown went through
/// and no simulated drive is left in Operation enabled.
fn assert_drives_safe(o: &Out) {
    assert!(
        o.stderr.contains("drives disabled, NMT pre-operational"),
        "no orderly shutdown:\n{}",
        o.stderr
    );
    assert!(
        o.stderr
            .contains("SIL check: no simulated drive is left enabled"),
        "a drive was left enabled:\n{}",
        o.stderr
    );
}

fn summary(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The paper-circle scenario, 10 ms real-time-iteration NMPC, in-process simulated CSP drives,
/// 30 Hz tracker with 20 um noise, 10 ms latency and 2 % dropouts. The MPC alone (ctr-control
/// sim, 150 ms, converged) reaches RMSE 0.0073 mm on the whole circle; this loop 0.10 mm over
/// 40 s on an idle machine (the tip samples are moved to the sample's joints by the model, see
/// `tipdelay`; without that 0.15 mm). Here the first 12 s are run and the true-tip RMSE must stay
/// below 0.3 mm: the margin covers the tracker's noise and dropouts, and deadline misses on a
/// loaded 2-core machine.
#[test]
fn sil_tracks_paper_circle_at_10_ms() {
    let js = tmp("circle10.json");
    let o = sil(
        &[
            "--duration",
            "12",
            "--summary-json",
            js.to_str().unwrap(),
            "--latency-report",
        ],
        "circle10",
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(&o);
    let v = summary(&js);
    let rmse = v["summary"]["rmse_mm"].as_f64().unwrap();
    assert!(rmse < 0.3, "RMSE {rmse} mm\n{}", o.stdout);
    assert_eq!(v["samples"].as_u64(), Some(1200));
    // The drives lag the plan: a planned first step outside the rate box around the new
    // measurement used to end in a safe hold on about one sample in five (242 of 1200).
    assert_eq!(v["summary"]["holds"].as_u64(), Some(0), "{}", o.stdout);
    assert_eq!(v["failed_steps"].as_u64(), Some(0), "{}", o.stdout);
    assert!(
        o.stdout.contains("latency datagram arrival"),
        "{}",
        o.stdout
    );
    let csv = std::fs::read_to_string(tmp("circle10.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for col in [
        "t_s",
        "x_m",
        "xd_m",
        "x_true_m",
        "beta1_meas_m",
        "theta3_cmd_rad",
        "solve_ms",
        "status",
        "iterations",
        "bc_residual_1_m",
        "deadline_slack_ms",
    ] {
        assert!(
            header.split(',').any(|h| h == col),
            "missing column {col}: {header}"
        );
    }
    assert_eq!(csv.lines().count(), 1201);
}

/// The paper's timing (150 ms, SQP to convergence within the 0.1 s deadline) through the
/// socketcand hub on 127.0.0.1, so every frame goes through the CAN text path, on PPM drives as
/// config/robot-pc.toml runs them.
#[test]
fn sil_tracks_paper_circle_at_150_ms_over_socketcand() {
    let js = tmp("circle150.json");
    let o = sil(
        &[
            "--sil-transport",
            "socketcand",
            "--drive-mode",
            "ppm",
            "--sample-time",
            "0.15",
            "--mode",
            "converged",
            "--duration",
            "12",
            "--summary-json",
            js.to_str().unwrap(),
        ],
        "circle150",
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(&o);
    let rmse = summary(&js)["summary"]["rmse_mm"].as_f64().unwrap();
    assert!(rmse < 0.5, "RMSE {rmse} mm\n{}", o.stdout);
}

fn fault(spec: &str, name: &str) -> Out {
    sil(&["--duration", "4", "--inject", spec], name)
}

#[test]
fn drive_fault_quick_stops_and_exits_3() {
    let o = fault("drive-fault@1.5:3", "fault");
    assert_eq!(o.code, 3, "{}", o.stderr);
    assert!(
        o.stderr.contains("drive stop: all axes quick-stopped"),
        "{}",
        o.stderr
    );
    assert!(o.stderr.contains("node 3"), "{}", o.stderr);
    assert_drives_safe(&o);
}

#[test]
fn heartbeat_loss_quick_stops_and_exits_3() {
    let o = fault("heartbeat-loss@1.5:2", "heartbeat");
    assert_eq!(o.code, 3, "{}", o.stderr);
    assert!(o.stderr.contains("heartbeat lost"), "{}", o.stderr);
    assert_drives_safe(&o);
}

#[test]
fn drive_reboot_quick_stops_and_exits_3() {
    let o = fault("drive-reboot@1.5:5", "reboot");
    assert_eq!(o.code, 3, "{}", o.stderr);
    assert!(o.stderr.contains("unexpected boot-up"), "{}", o.stderr);
    assert_drives_safe(&o);
}

#[test]
fn tracker_silence_holds_then_quick_stops() {
    let o = fault("tracker-silence@1.5+5", "silence");
    assert_eq!(o.code, 3, "{}", o.stderr);
    assert!(o.stderr.contains("tracker stale: holding"), "{}", o.stderr);
    assert!(
        o.stderr.contains("tracker lost: quick stop"),
        "{}",
        o.stderr
    );
    assert_drives_safe(&o);
}

#[test]
fn malformed_datagrams_are_rejected_and_the_loop_holds_then_resumes() {
    let o = fault("malformed-datagrams@1.5+0.6", "malformed");
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(o.stderr.contains("tracker stale: holding"), "{}", o.stderr);
    assert!(o.stderr.contains("tracker fresh again"), "{}", o.stderr);
    for r in ["Crc", "Magic", "Size"] {
        assert!(
            o.stdout.contains(&format!("{r}: ")),
            "{r} not counted:\n{}",
            o.stdout
        );
    }
    assert_drives_safe(&o);
}

#[test]
fn stale_datagrams_are_rejected_and_the_loop_holds_then_resumes() {
    let o = fault("stale-datagrams@1.5+0.3", "stale");
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(o.stderr.contains("tracker stale: holding"), "{}", o.stderr);
    assert!(o.stdout.contains("Stale: "), "{}", o.stdout);
    assert_drives_safe(&o);
}

#[test]
fn nan_in_the_reference_quick_stops_and_exits_3() {
    let o = fault("nan-reference@1.5", "nan");
    assert_eq!(o.code, 3, "{}", o.stderr);
    assert!(o.stderr.contains("reference not finite"), "{}", o.stderr);
    assert_drives_safe(&o);
}

#[test]
fn sigint_quick_stops_disables_and_exits_4() {
    let _g = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let log = tmp("sigint.csv");
    let mut child = bin()
        .args([
            "run",
            "--config",
            "config/sim-pc.toml",
            "--sim",
            "--quiet",
            "--duration",
            "30",
            "--log",
        ])
        .arg(&log)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let mut text = String::new();
    let t0 = Instant::now();
    for l in lines.by_ref() {
        let l = l.unwrap();
        text.push_str(&l);
        text.push('\n');
        if l.contains("start-up checks passed") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no start:\n{text}");
    }
    std::thread::sleep(Duration::from_millis(800));
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    for l in lines {
        text.push_str(&l.unwrap());
        text.push('\n');
    }
    let code = child.wait().unwrap().code();
    assert_eq!(code, Some(4), "{text}");
    assert!(text.contains("interrupted: quick stop"), "{text}");
    assert!(
        text.contains("drives disabled, NMT pre-operational"),
        "{text}"
    );
    assert!(
        text.contains("SIL check: no simulated drive is left enabled"),
        "{text}"
    );
}

fn refused(config: &Path, what: &str) {
    let log = tmp("refused.csv");
    let o = bin()
        .args(["run", "--config"])
        .arg(config)
        .args(["--sim", "--quiet", "--log"])
        .arg(&log)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(what), "expected {what:?} in:\n{err}");
    assert!(
        !err.contains("drives configured"),
        "something moved:\n{err}"
    );
}

/// Writes a variant of config/sim-pc.toml (and optionally of its hardware file) in a temp
/// folder, with paths pointing back at the repository's config folder.
fn variant(
    name: &str,
    edit_run: impl Fn(String) -> String,
    edit_hw: impl Fn(String) -> String,
) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let dir = tmp(name);
    std::fs::create_dir_all(&dir).unwrap();
    let hw = std::fs::read_to_string(root.join("hardware/sim-epos4.toml")).unwrap();
    std::fs::write(dir.join("hw.toml"), edit_hw(hw)).unwrap();
    let run = std::fs::read_to_string(root.join("sim-pc.toml")).unwrap();
    let run = run
        .replace(
            "scenarios/paper-circle.toml",
            root.join("scenarios/paper-circle.toml").to_str().unwrap(),
        )
        .replace(
            "hardware/sim-epos4.toml",
            dir.join("hw.toml").to_str().unwrap(),
        )
        .replace(
            "\"ctrp-sim.key\"",
            &format!("{:?}", root.join("ctrp-sim.key")),
        );
    let p = dir.join("run.toml");
    std::fs::write(&p, edit_run(run)).unwrap();
    p
}

#[test]
fn config_errors_are_refused_before_anything_moves() {
    refused(
        Path::new("config/does-not-exist.toml"),
        "does-not-exist.toml",
    );
    let unknown = variant(
        "unknown",
        |s| s.replace("[safety]", "[safety]\nbogus_field = 1"),
        |h| h,
    );
    refused(&unknown, "bogus_field");
    let narrow = variant(
        "narrow",
        |s| s,
        |h| h.replacen("position_min = -0.51", "position_min = -0.40", 1),
    );
    refused(
        &narrow,
        "the axis limits must contain the robot's joint limits",
    );
    let kind = variant(
        "kind",
        |s| {
            s.replacen(
                "axis = \"tube1_translation\"",
                "axis = \"tube1_rotation\"",
                1,
            )
        },
        |h| h,
    );
    refused(&kind, "needs a translation axis");
    let slow = variant(
        "slow",
        |s| s,
        |h| h.replacen("max_speed = 0.02 ", "max_speed = 0.005 ", 1),
    );
    refused(&slow, "below the robot's rate limit");
    let period = variant(
        "period",
        |s| s.replace("sample_time_s = 0.01 ", "sample_time_s = 0.015 "),
        |h| h,
    );
    refused(&period, "not a whole multiple");
    let bad_hw = variant(
        "badhw",
        |s| s,
        |h| h.replacen("node_id = 2", "node_id = 1", 1),
    );
    refused(&bad_hw, "node_id");
    // A key file that is not hex, and one that is missing (relative to the run file's folder).
    let key_file = |name: &'static str| {
        move |s: String| {
            s.lines()
                .map(|l| {
                    if l.starts_with("key_file") {
                        format!("key_file = {name:?}\n")
                    } else {
                        format!("{l}\n")
                    }
                })
                .collect::<String>()
        }
    };
    let bad_key = variant("badkey", key_file("bad.key"), |h| h);
    std::fs::write(bad_key.with_file_name("bad.key"), "# a key\nnot-hex\n").unwrap();
    refused(&bad_key, "line 2");
    let no_key = variant("nokey", key_file("missing.key"), |h| h);
    refused(&no_key, "missing.key");
    let csv = tmp("nan-ref.csv");
    std::fs::write(&csv, "t_s,x_m,y_m,z_m\n0,0,0,0.1\n1,nan,0,0.1\n").unwrap();
    let o = bin()
        .args([
            "run",
            "--config",
            "config/sim-pc.toml",
            "--sim",
            "--check",
            "--reference",
        ])
        .arg(&csv)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("waypoint 2"));
}

#[test]
fn shipped_configs_validate() {
    for cfg in ["config/robot-pc.toml", "config/sim-pc.toml"] {
        let o = bin()
            .args(["run", "--config", cfg, "--check"])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{cfg}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(String::from_utf8_lossy(&o.stdout).contains("is valid"));
    }
}

/// A 4 s SIL run with `--inject` faults and the summary JSON.
fn attacked(inject: &[&str], name: &str) -> (Out, serde_json::Value) {
    let js = tmp(&format!("{name}.json"));
    let mut a = vec!["--duration", "4", "--summary-json", js.to_str().unwrap()];
    for i in inject {
        a.extend_from_slice(&["--inject", i]);
    }
    let o = sil(&a, name);
    let v = summary(&js);
    (o, v)
}

/// The undisturbed 4 s run (once): its true-tip RMSE is the reference of the attack tests.
fn undisturbed() -> &'static (i32, f64, serde_json::Value) {
    static U: std::sync::OnceLock<(i32, f64, serde_json::Value)> = std::sync::OnceLock::new();
    U.get_or_init(|| {
        let (o, v) = attacked(&[], "undisturbed");
        let rmse = v["summary"]["rmse_mm"].as_f64().unwrap();
        (o.code, rmse, v)
    })
}

/// An attacked run must be unaffected: exit 0, drives safe, the tracker never lost, and a true-tip
/// RMSE within that of the undisturbed run (twice it plus 0.1 mm for the timing noise of a loaded
/// machine; a 5 mm steer gives 2.4 mm) and below the 0.3 mm bound of the 12 s run.
fn assert_unaffected(o: &Out, v: &serde_json::Value) {
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(o);
    assert!(!o.stderr.contains("tracker lost"), "{}", o.stderr);
    let (code, base, _) = undisturbed();
    assert_eq!(*code, 0);
    let rmse = v["summary"]["rmse_mm"].as_f64().unwrap();
    assert!(
        rmse < 0.3 && rmse < 2.0 * base + 0.1,
        "true-tip RMSE {rmse} mm against {base} mm undisturbed\n{}",
        o.stdout
    );
    assert_eq!(v["tracker"]["session_switches"].as_u64(), Some(0), "{v}");
}

fn rejected(v: &serde_json::Value, reason: &str) -> u64 {
    v["tracker"]["rejected"][reason].as_u64().unwrap()
}

/// The SIL runs authenticated (CTRP v2 with config/ctrp-sim.key) and its dropouts use sequence
/// numbers: the summary counts them as lost (2 % of about 150 frames).
#[test]
fn sil_is_authenticated_and_counts_dropouts_as_lost() {
    let (code, rmse, v) = undisturbed();
    assert_eq!(*code, 0, "{v}");
    assert!(*rmse < 0.3, "{rmse}");
    let t = &v["tracker"];
    assert!(t["accepted"].as_u64().unwrap() > 100, "{t}");
    for r in ["Unauthenticated", "UnknownKey", "Auth", "Session", "Future"] {
        assert_eq!(t["rejected"][r].as_u64(), Some(0), "{r}: {t}");
    }
    assert!(t["lost"].as_u64().unwrap() > 0, "no dropout counted: {t}");
    assert_eq!(t["sessions"].as_u64(), Some(1), "{t}");
}

/// One signed datagram of the tracker's session with sequence +100000, 1 m away: rejected
/// (workspace) without storing its sequence number; the genuine datagrams after it are accepted.
#[test]
fn attack_sequence_jump_far_away_leaves_the_run_unaffected() {
    let (o, v) = attacked(&["tip-sequence-jump@1.5"], "attack-seq");
    assert_unaffected(&o, &v);
    assert_eq!(rejected(&v, "Workspace"), 1, "{v}");
    assert_eq!(rejected(&v, "Sequence"), 0, "{v}");
    assert!(
        o.stderr.contains("tip datagram rejected") && o.stderr.contains("reason=Workspace"),
        "{}",
        o.stderr
    );
}

/// One signed datagram captured 10 s in the future: rejected, not adopted as the clock offset, so
/// the genuine datagrams are not stale.
#[test]
fn attack_capture_time_in_the_future_leaves_the_run_unaffected() {
    let (o, v) = attacked(&["tip-future-capture@1.5"], "attack-future");
    assert_unaffected(&o, &v);
    assert_eq!(rejected(&v, "Future"), 1, "{v}");
    assert_eq!(rejected(&v, "Stale"), 0, "{v}");
    assert!(o.stderr.contains("reason=Future"), "{}", o.stderr);
}

/// A second signed session at the true tip + 5 mm, 300 datagrams, while the tracker's own session
/// is alive: every one rejected (and logged, rate-limited), no session switch.
#[test]
fn attack_second_session_at_tip_plus_5_mm_is_rejected() {
    let (o, v) = attacked(&["tip-second-session@1.5"], "attack-session");
    assert_unaffected(&o, &v);
    assert_eq!(rejected(&v, "Session"), 300, "{v}");
    assert_eq!(v["tracker"]["sessions"].as_u64(), Some(1), "{v}");
    assert!(o.stderr.contains("reason=Session"), "{}", o.stderr);
    let notes = o
        .stderr
        .lines()
        .filter(|l| l.contains("tip datagram rejected"))
        .count();
    assert!((1..=5).contains(&notes), "{notes} notes: not rate-limited");
}

/// Unauthenticated (v1) datagrams at the true tip + 5 mm with sequence numbers ahead: rejected
/// by the keyed receiver.
#[test]
fn attack_unauthenticated_datagrams_are_rejected_when_keyed() {
    let (o, v) = attacked(&["tip-unauthenticated@1.5+1"], "attack-v1");
    assert_unaffected(&o, &v);
    assert!(rejected(&v, "Unauthenticated") >= 20, "{v}");
    assert!(o.stderr.contains("reason=Unauthenticated"), "{}", o.stderr);
}

/// `ctr-control tip-send --key-file --key-id` sends CTRP v2 that a receiver with the same key
/// accepts and one without it (or a v1 decoder) rejects.
#[test]
fn tip_send_signs_with_a_key_file() {
    use ctr_hw::udp::{RejectReason, TipDatagram, TipKey};
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let addr = sock.local_addr().unwrap();
    let csv = tmp("tip-keyed.csv");
    std::fs::write(
        &csv,
        "time_s,x_m,y_m,z_m\n0.0,0.01,0.02,0.10\n0.01,0.011,0.02,0.10\n",
    )
    .unwrap();
    let st = bin()
        .args([
            "tip-send",
            "--csv",
            csv.to_str().unwrap(),
            "--to",
            &addr.to_string(),
        ])
        .args([
            "--time-scale",
            "0",
            "--key-file",
            "config/ctrp-sim.key",
            "--key-id",
            "1",
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let key = TipKey::from_file(1, Path::new("config/ctrp-sim.key")).unwrap();
    let mut buf = [0u8; 256];
    for i in 0..2 {
        let (len, _) = sock.recv_from(&mut buf).unwrap();
        assert_eq!(len, 112);
        let d = TipDatagram::decode_with_key(&buf[..len], Some(&key)).unwrap();
        assert_eq!(d.position_m[2], 0.10, "datagram {i}");
        assert_eq!(
            TipDatagram::decode(&buf[..len]),
            Err(RejectReason::UnknownKey)
        );
    }
    let o = bin()
        .args([
            "tip-send",
            "--csv",
            csv.to_str().unwrap(),
            "--to",
            &addr.to_string(),
        ])
        .args(["--key-file", "config/missing.key"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.key"));
}
