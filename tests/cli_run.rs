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

/// Every run that got moving ends with every drive de-energised: the driver read a power-off
/// statusword from every node, and the simulated drives' own CiA 402 state says so too.
fn assert_drives_safe(o: &Out) {
    assert!(
        o.stderr
            .contains("every drive de-energised (power stage off, statusword checked per node)"),
        "the driver did not confirm every drive off:\n{}",
        o.stderr
    );
    assert!(
        o.stderr
            .contains("SIL check: every simulated drive has its power stage off"),
        "a simulated drive was left powered:\n{}",
        o.stderr
    );
    assert!(!o.stderr.contains("NOT confirmed"), "{}", o.stderr);
}

fn summary(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The paper-circle scenario, 10 ms real-time-iteration NMPC, in-process simulated CSP drives,
/// 30 Hz tracker with 20 um noise, 10 ms latency and 2 % dropouts. The MPC alone (ctr-control
/// sim, 150 ms, converged) reaches RMSE 0.0073 mm on the whole circle; this loop 0.10 mm over
/// 40 s on an idle machine when the tip samples were only moved to the sample's joints by the
/// model (without that 0.15 mm); ctr-mpc's estimator now does that and filters them. Here the first 12 s are run, with `--viz` and `--mcap` on, and the true-tip RMSE must stay
/// below 0.3 mm: the margin covers the tracker's noise and dropouts, and deadline misses on a
/// loaded 2-core machine.
#[test]
fn sil_tracks_paper_circle_at_10_ms() {
    let js = tmp("circle10.json");
    let mcap = tmp("circle10.mcap");
    // with the live view and the MCAP log on: the loop's properties hold with them
    let o = sil(
        &[
            "--duration",
            "12",
            "--summary-json",
            js.to_str().unwrap(),
            "--latency-report",
            "--viz",
            "127.0.0.1:0",
            "--mcap",
            mcap.to_str().unwrap(),
        ],
        "circle10",
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(&o);
    let v = summary(&js);
    let rmse = v["summary"]["rmse_mm"].as_f64().unwrap();
    assert!(rmse < 0.3, "RMSE {rmse} mm\n{}", o.stdout);
    // the measurement trigger: a sample at every datagram, and one sample period after the last
    // sample without one, so at least about one per 10 ms
    assert_eq!(v["trigger"].as_str(), Some("measurement"), "{v}");
    let samples = v["samples"].as_u64().unwrap();
    let triggered = v["triggered_samples"].as_u64().unwrap();
    assert!(
        samples >= 1100 && triggered < samples,
        "{samples} {triggered}"
    );
    // The drives lag the plan: a planned first step outside the rate box around the new
    // measurement used to end in a safe hold on about one sample in five (242 of 1200).
    // (A tracker hold, a sample more than its limit old after a stalled thread, is timing on a
    // loaded machine, not this.)
    let holds = v["summary"]["holds"].as_u64().unwrap();
    assert_eq!(
        holds.saturating_sub(v["tracker_holds"].as_u64().unwrap()),
        0,
        "{}",
        o.stdout
    );
    assert_eq!(v["failed_steps"].as_u64(), Some(0), "{}", o.stdout);
    assert!(
        o.stdout.contains("latency datagram arrival") && o.stdout.contains("SYNC interval"),
        "{}",
        o.stdout
    );
    // the path in parts: every datagram's instants in order (arrival, sample start, command
    // posted, last frame of its SYNC cycle), so no part is negative and none is longer than the
    // whole; one figure per datagram used (30 Hz tracker, 2 % dropouts, 12 s)
    let l = &v["latency_ms"];
    let n = l["n"].as_u64().unwrap();
    assert!((300..=370).contains(&n), "{l}");
    // every datagram used started its own sample (give or take one that came in just as a
    // sample without one began, and so was used by it)
    assert!(
        triggered.abs_diff(n) <= n / 20,
        "triggered {triggered}, datagrams {n}"
    );
    // the I/O thread waits for commands until just before each SYNC: most go out with the
    // first SYNC after their post, the rest (posted inside its guard time) with the second (a
    // thread that took commands only between cycles would carry most on the second)
    let carried = &v["commands_carried_after_syncs"];
    let carried: Vec<u64> = (0..2).map(|i| carried[i].as_u64().unwrap()).collect();
    assert!(carried[0] > carried[1], "{carried:?}");
    // each sample posts one command: carried, or replaced by the next before a SYNC took it
    // (the last may still be waiting when the run ends)
    let accounted = carried[0] + carried[1] + v["commands_superseded"].as_u64().unwrap();
    assert!(
        (samples - 1..=samples).contains(&accounted),
        "{accounted} {samples}"
    );
    assert!(l["min"].as_f64().unwrap() >= 0.0, "{l}");
    for part in [
        "arrival_to_feedback_start",
        "feedback_start_to_posted",
        "posted_to_frame_sent",
    ] {
        let p = &l["parts"][part];
        let (min, max) = (p["min"].as_f64().unwrap(), p["max"].as_f64().unwrap());
        assert!(min >= 0.0, "{part} out of order: {l}");
        assert!(max <= l["max"].as_f64().unwrap() + 1e-9, "{part}: {l}");
        assert!(
            p["p50"].as_f64().unwrap() <= p["p99"].as_f64().unwrap(),
            "{l}"
        );
    }
    assert!(
        o.stdout.contains("feedback start -> command posted"),
        "{}",
        o.stdout
    );
    // The SYNC statistics: one interval per cycle after the first, judged against 1 ms. No
    // bound on the jitter nor on the SYNCs left out here: on a loaded 2-core machine (CI runs
    // the tests in parallel with a debug build) a cycle can come many periods late. What holds
    // under any load is the accounting of the absolute schedule (ctr-hw's SyncProducer): a
    // SYNC is never sent before its grid point, a call less than a period late stays on the
    // grid, and a call a period or more late sends one SYNC, counts the grid points it passed
    // as missed and restarts the grid a period later. Summed over the run, the span from the
    // first SYNC to the last (mean x intervals) then lies between (intervals + missed - 1) and
    // (intervals + 2 missed + 1) periods, up to the time between the producer's clock reading
    // and the send at the two ends (a slack of two periods plus the largest deviation). A
    // wake computed relative to the last SYNC sent adds its own cycle time to every interval
    // and counts nothing missed (it drifted by 2.2 %, 260 ms over these 12 s): it breaks the
    // upper bound; a producer that overcounts missed SYNCs breaks the lower one.
    let y = &v["sync_interval_ms"];
    assert_eq!(y["period"].as_f64(), Some(1.0), "{y}");
    let intervals = y["intervals"].as_u64().unwrap() as f64;
    let missed = y["missed"].as_u64().unwrap() as f64;
    let span = y["mean"].as_f64().unwrap() * intervals;
    let slack = 2.0 + y["max_deviation"].as_f64().unwrap();
    assert!(
        span > intervals + missed - 1.0 - slack && span < intervals + 2.0 * missed + 1.0 + slack,
        "SYNC span {span} ms against {intervals} intervals and {missed} missed: {y}"
    );
    // the run lasted its 12 s on the wall clock (the measurement trigger ends on it)
    assert!((10_000.0..14_000.0).contains(&span), "{y}");
    assert!(y["std"].as_f64().unwrap().is_finite() && y["long_intervals"].as_u64().is_some());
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
    assert_eq!(csv.lines().count() as u64, samples + 1);
    // every row reached the view (its queue never filled), as many as the CSV has
    let viz = &v["viz"];
    assert_eq!(viz["samples_offered"].as_u64(), Some(samples), "{viz}");
    assert_eq!(viz["samples_dropped"].as_u64(), Some(0), "{viz}");
    assert_eq!(
        viz["messages"]["/joint_states"].as_u64(),
        Some(samples),
        "{viz}"
    );
    assert!(std::fs::metadata(&mcap).unwrap().len() > 100_000);
}

/// The paper's timing (150 ms, SQP to convergence within the 0.1 s deadline, on the fixed sample
/// grid) through the socketcand hub on 127.0.0.1, so every frame goes through the CAN text path,
/// on PPM drives as config/robot-pc.toml runs them.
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
            "--trigger",
            "period",
            "--duration",
            "12",
            "--summary-json",
            js.to_str().unwrap(),
        ],
        "circle150",
    );
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(&o);
    let v = summary(&js);
    let rmse = v["summary"]["rmse_mm"].as_f64().unwrap();
    assert!(rmse < 0.5, "RMSE {rmse} mm\n{}", o.stdout);
    // the grid: exactly one sample per 150 ms, none started by a datagram
    assert_eq!(v["trigger"].as_str(), Some("period"), "{v}");
    assert_eq!(v["samples"].as_u64(), Some(80), "{v}");
    assert_eq!(v["triggered_samples"].as_u64(), Some(0), "{v}");
}

fn fault(spec: &str, name: &str) -> Out {
    sil(&["--duration", "4", "--inject", spec], name)
}

/// The controlwords sent to each node (RPDO1, COB-ID 0x200 + node) in a candump trace, with
/// their times.
fn controlwords(trace: &str) -> Vec<Vec<(f64, u16)>> {
    let mut per = vec![Vec::new(); 7];
    for l in trace.lines() {
        let mut it = l.split_whitespace();
        let (Some(t), Some(_), Some(f)) = (it.next(), it.next(), it.next()) else {
            panic!("bad trace line {l:?}");
        };
        let t: f64 = t.trim_matches(|c| c == '(' || c == ')').parse().unwrap();
        let (id, data) = f.split_once('#').unwrap();
        let id = u16::from_str_radix(id, 16).unwrap();
        if (0x201..=0x206).contains(&id) && data.len() >= 4 {
            let lo = u8::from_str_radix(&data[0..2], 16).unwrap();
            let hi = u8::from_str_radix(&data[2..4], 16).unwrap();
            per[usize::from(id - 0x200)].push((t, u16::from_le_bytes([lo, hi])));
        }
    }
    per
}

struct EndCase {
    inject: Option<&'static str>,
    code: i32,
    log: &'static str,
    /// The node whose drive faulted (it gets disable voltage from Fault, not a quick stop).
    faulted: Option<usize>,
}

const END_CASES: &[EndCase] = &[
    EndCase {
        inject: None,
        code: 0,
        log: "run completed: disabling the drives",
        faulted: None,
    },
    EndCase {
        inject: Some("drive-fault@1:3"),
        code: 3,
        log: "node 3",
        faulted: Some(3),
    },
    EndCase {
        inject: Some("heartbeat-loss@1:2"),
        code: 3,
        log: "heartbeat lost",
        faulted: None,
    },
    EndCase {
        inject: Some("drive-reboot@1:5"),
        code: 3,
        log: "unexpected boot-up",
        faulted: None,
    },
    EndCase {
        inject: Some("tracker-silence@1+5"),
        code: 3,
        log: "tracker lost: quick stop",
        faulted: None,
    },
    EndCase {
        inject: Some("nan-reference@1"),
        code: 3,
        log: "reference not finite",
        faulted: None,
    },
    EndCase {
        inject: Some("controller-panic@1"),
        code: 3,
        log: "the controller thread panicked",
        faulted: None,
    },
    EndCase {
        inject: Some("io-panic@1"),
        code: 3,
        log: "Panicked",
        faulted: None,
    },
    EndCase {
        inject: Some("transport-error@1"),
        code: 3,
        log: "injected transport error",
        faulted: None,
    },
];

/// Checks the end state of all six nodes in the summary JSON and the order of the frames on
/// the wire: for a quick-stop end, each node gets quick stop (0x0002) over several cycles (the
/// ramp), then disable voltage (0x0000) to the end, and never an enable after the first quick
/// stop; for an orderly end, disable voltage without a quick stop.
fn check_end(what: &str, js: &Path, trace: &Path, quick: bool, faulted: Option<usize>) {
    let v = summary(js);
    let nodes = v["drives_end"]
        .as_array()
        .unwrap_or_else(|| panic!("{what}: {v}"));
    assert_eq!(nodes.len(), 6, "{what}");
    for n in nodes {
        assert_eq!(n["power_off"], true, "{what}: {n}");
        let node = n["node"].as_u64().unwrap() as usize;
        let want = if Some(node) == faulted {
            "Fault"
        } else {
            "SwitchOnDisabled"
        };
        assert_eq!(n["state"], want, "{what}: {n}");
    }
    let per = controlwords(&std::fs::read_to_string(trace).unwrap());
    for (node, cws) in per.iter().enumerate().skip(1) {
        let words: Vec<u16> = cws.iter().map(|c| c.1).collect();
        assert!(!cws.is_empty(), "{what}: node {node}: no controlwords");
        assert_eq!(words.last(), Some(&0x0000), "{what}: node {node}");
        let first_qs = words.iter().position(|&c| c == 0x0002);
        if !quick {
            assert_eq!(
                first_qs, None,
                "{what}: node {node}: quick stop in an orderly end"
            );
            continue;
        }
        if Some(node) == faulted {
            // Quick stop until its statusword shows Fault, then disable voltage; never an enable.
            let k = words.iter().rposition(|&c| c & 0x0F == 0x0F).unwrap_or(0);
            assert!(
                words[k + 1..].iter().all(|&c| c == 0 || c == 0x0002),
                "{what}: node {node}: {:04X?}",
                &words[k..]
            );
            continue;
        }
        let k = first_qs.unwrap_or_else(|| panic!("{what}: node {node}: no quick stop"));
        let off = k + words[k..].iter().position(|&c| c == 0x0000).unwrap();
        assert!(
            words[k..off].iter().all(|&c| c == 0x0002) && off - k >= 3,
            "{what}: node {node}: the ramp is {} cycles: {:04X?}",
            off - k,
            &words[k.saturating_sub(2)..]
        );
        assert!(
            words[off..].iter().all(|&c| c == 0x0000),
            "{what}: node {node}: not disabled to the end"
        );
        assert!(cws[off].0 > cws[k].0, "{what}: node {node}");
    }
}

fn end_matrix(transport: &str) {
    for c in END_CASES {
        let name = format!(
            "end-{transport}-{}",
            c.inject
                .unwrap_or("completed")
                .replace(['@', ':', '+'], "_")
        );
        let js = tmp(&format!("{name}.json"));
        let trace = tmp(&format!("{name}.log"));
        let mut args = vec![
            "--sil-transport",
            transport,
            "--duration",
            "2.5",
            "--summary-json",
            js.to_str().unwrap(),
            "--sil-can-trace",
            trace.to_str().unwrap(),
        ];
        if let Some(i) = c.inject {
            args.extend(["--inject", i]);
        }
        let o = sil(&args, &name);
        assert_eq!(o.code, c.code, "{name}:\n{}\n{}", o.stdout, o.stderr);
        assert!(
            o.stderr.contains(c.log),
            "{name}: no {:?}:\n{}",
            c.log,
            o.stderr
        );
        assert_drives_safe(&o);
        check_end(&name, &js, &trace, c.code != 0, c.faulted);
    }
}

/// Every end of a run (completed, each fault reaction, a panic in either thread, a transport
/// error that passes) against the in-process simulated drives.
#[test]
fn every_end_de_energises_every_drive_in_process() {
    end_matrix("in-process");
}

/// The same over the socketcand hub (CAN text over TCP on 127.0.0.1).
#[test]
fn every_end_de_energises_every_drive_over_socketcand() {
    end_matrix("socketcand");
}

#[test]
fn malformed_datagrams_are_rejected_and_the_loop_holds_then_resumes() {
    let o = fault("malformed-datagrams@1.5+0.6", "malformed");
    assert_eq!(o.code, 0, "{}", o.stderr);
    assert!(o.stderr.contains("tracker stale: holding"), "{}", o.stderr);
    assert!(o.stderr.contains("tracker fresh again"), "{}", o.stderr);
    // (config/sim-pc.toml is keyed: a corrupted datagram fails its tag, not a CRC)
    for r in ["Auth", "Magic", "Size"] {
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

/// Starts a SIL run, waits for the log line `after`, sends `signal`, and returns the exit code,
/// the log, and the summary JSON and CAN trace paths.
fn signalled(
    config: &Path,
    transport: &str,
    signal: &str,
    after: &str,
    name: &str,
) -> (Option<i32>, String, PathBuf, PathBuf) {
    let _g = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let log = tmp(&format!("{name}.csv"));
    let js = tmp(&format!("{name}.json"));
    let trace = tmp(&format!("{name}.log"));
    let mut child = bin()
        .args(["run", "--config"])
        .arg(config)
        .args([
            "--sim",
            "--quiet",
            "--duration",
            "30",
            "--sil-transport",
            transport,
            "--log",
        ])
        .arg(&log)
        .arg("--summary-json")
        .arg(&js)
        .arg("--sil-can-trace")
        .arg(&trace)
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
        if l.contains(after) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no {after:?}:\n{text}"
        );
    }
    let st = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    for l in lines {
        text.push_str(&l.unwrap());
        text.push('\n');
    }
    (child.wait().unwrap().code(), text, js, trace)
}

/// SIGINT and SIGTERM while moving, over both transports: exit 4, quick stop, every drive off.
#[test]
fn signals_quick_stop_de_energise_and_exit_4() {
    let config = Path::new("config/sim-pc.toml");
    for transport in ["in-process", "socketcand"] {
        for sig in ["INT", "TERM"] {
            let name = format!("sig{sig}-{transport}");
            let (code, text, js, trace) =
                signalled(config, transport, sig, "start-up checks passed", &name);
            assert_eq!(code, Some(4), "{name}: {text}");
            assert!(text.contains("interrupted: quick stop"), "{name}: {text}");
            let o = Out {
                code: 4,
                stdout: String::new(),
                stderr: text,
            };
            assert_drives_safe(&o);
            check_end(&name, &js, &trace, true, None);
        }
    }
}

/// SIGINT during start-up after the drives were enabled (the tracker is slow to start): exit 4
/// (not 1, a refusal), and the enabled drives are quick-stopped and disabled.
#[test]
fn sigint_during_start_up_after_the_enable_de_energises_and_exits_4() {
    let cfg = variant(
        "slow-tracker",
        |r| r.replace("[sil]\n", "[sil]\ntracker_start_delay_ms = 20000\n"),
        |h| h,
    );
    let (code, text, _, _) = signalled(
        &cfg,
        "in-process",
        "INT",
        "drives configured and enabled",
        "sig-startup",
    );
    assert_eq!(code, Some(4), "{text}");
    assert!(text.contains("interrupted during start-up"), "{text}");
    assert!(
        text.contains("start-up aborted after the enable: drives quick-stopped and disabled"),
        "{text}"
    );
    assert!(
        text.contains("every drive de-energised (power stage off, statusword checked per node)"),
        "{text}"
    );
    assert!(!text.contains("refused"), "{text}");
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

/// A real bus that cannot carry the SYNC schedule is refused at the check; the simulated drives
/// only warn (they have no bus timing); a period the bus carries passes.
#[test]
fn a_sync_schedule_the_bus_cannot_carry_is_refused() {
    let on_can = |ms: u32| {
        move |h: String| {
            h.replacen("sync_period_ms = 1 ", &format!("sync_period_ms = {ms} "), 1)
                .replacen("kind = \"sim\"", "kind = \"socketcan\"\nname = \"can0\"", 1)
        }
    };
    let check = |cfg: &Path| {
        let o = bin()
            .args(["run", "--check", "--config"])
            .arg(cfg)
            .output()
            .unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    // 1 ms: 1.435 ms of frames per SYNC for six drives at 1 Mbit/s
    let (code, err) = check(&variant("busload1", |s| s, on_can(1)));
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("more than the period (143 % load)") && err.contains(">= 3"),
        "{err}"
    );
    // 2 ms: carried, with a warning; 10 ms: quiet
    let (code, err) = check(&variant("busload2", |s| s, on_can(2)));
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("72 % of the bus"), "{err}");
    let (code, err) = check(&variant("busload10", |s| s, on_can(10)));
    assert_eq!(code, Some(0), "{err}");
    assert!(!err.contains("of the bus"), "{err}");
    // the simulated drives at 1 ms: a warning that names what a real bus needs
    let (code, err) = check(&variant("busloadsim", |s| s, |h| h));
    assert_eq!(code, Some(0), "{err}");
    assert!(
        err.contains("have no bus timing") && err.contains("143 %"),
        "{err}"
    );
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
        |h| {
            h.replacen(
                "position_min_m_or_rad = -0.51",
                "position_min_m_or_rad = -0.40",
                1,
            )
        },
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
        |h| {
            h.replacen(
                "max_speed_m_or_rad_per_s = 0.02 ",
                "max_speed_m_or_rad_per_s = 0.005 ",
                1,
            )
        },
    );
    refused(&slow, "below the robot's rate limit");
    let period = variant(
        "period",
        |s| s.replace("sample_time_s = 0.01 ", "sample_time_s = 0.0105 "),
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
/// RMSE below the 0.3 mm bound of the 12 s run (a 5 mm steer gives 2.4 mm). (Not judged against
/// the undisturbed run's: the two are made at different moments of a shared machine's load.)
fn assert_unaffected(o: &Out, v: &serde_json::Value) {
    assert_eq!(o.code, 0, "{}\n{}", o.stdout, o.stderr);
    assert_drives_safe(o);
    assert!(!o.stderr.contains("tracker lost"), "{}", o.stderr);
    let (code, base, _) = undisturbed();
    assert_eq!(*code, 0);
    let rmse = v["summary"]["rmse_mm"].as_f64().unwrap();
    assert!(
        rmse < 0.3,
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
    // an adopted 10 s offset would make every later datagram stale (about 75 in 2.5 s); a few
    // genuine ones can be late on a loaded machine
    assert!(rejected(&v, "Stale") <= 3, "{v}");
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
