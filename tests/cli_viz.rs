//! The live view and the MCAP log against independent implementations (pinned in
//! tests/peer/requirements.txt; scripts/test installs them): the MCAP file of a `sim` run read
//! back by the `mcap` package (every channel) and by `rosbags` (the ROS 2 encoded channels),
//! with counts and values equal to the run's CSV; a WebSocket client (the `websockets` package,
//! subprotocol `foxglove.websocket.v1`) subscribed during a software-in-the-loop `run --viz`
//! receives the backbone and tip channels at their advertised rates, under the protocol's
//! specified name and under the Foxglove SDK's.
//!
//! No test asserts on absolute timing: rates are compared with what the server advertises,
//! within a wide band.

use std::path::PathBuf;
use std::process::{Command, Stdio};

mod peer_common;
use peer_common::{free_port, python, require, root};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ctr-viz-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn last_json(text: &str) -> serde_json::Value {
    text.lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no JSON in {text:?}"))
}

/// `sim --mcap`: the file holds every channel, one message per CSV row (the backbone at its
/// rate), the ROS 2 messages decode with rosbags to the CSV's values.
#[test]
fn sim_mcap_reads_back_in_mcap_and_rosbags_equal_to_the_csv() {
    require("mcap");
    require("rosbags");
    let out = tmp("sim");
    let mcap = out.join("circle.mcap");
    let o = Command::new(env!("CARGO_BIN_EXE_ctr-control"))
        .current_dir(root())
        .args([
            "sim",
            "config/scenarios/paper-circle.toml",
            "--controller",
            "mpc",
        ])
        .args(["--quiet", "--viz-backbone-hz", "5", "--out"])
        .arg(&out)
        .arg("--mcap")
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "csv"))
        .expect("the run's CSV");
    let c = Command::new(python())
        .arg(root().join("tests/peer/viz_check_mcap.py"))
        .arg(&mcap)
        .arg(&csv)
        .arg("5")
        .output()
        .unwrap();
    assert!(
        c.status.success(),
        "{}{}",
        String::from_utf8_lossy(&c.stdout),
        String::from_utf8_lossy(&c.stderr)
    );
    let v = last_json(&String::from_utf8_lossy(&c.stdout));
    let rows = v["rows"].as_u64().unwrap();
    assert!(rows > 100, "{v}");
    assert_eq!(v["rosbags_counts"]["/joint_states"], rows);
    assert!(
        v["counts"]["/mpc/predicted"].as_u64().unwrap() > rows / 2,
        "{v}"
    );
    assert!(v["values_checked"].as_u64().unwrap() >= rows * 15, "{v}");
}

/// `--viz`/`--mcap` refuse what they cannot do, before anything runs.
#[test]
fn viz_refusals() {
    let o = Command::new(env!("CARGO_BIN_EXE_ctr-control"))
        .current_dir(root())
        .args(["sim", "--compare", "--quiet", "--viz"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("one run"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let o = Command::new(env!("CARGO_BIN_EXE_ctr-control"))
        .current_dir(root())
        .args(["sim", "config/scenarios/steps.toml", "--quiet", "--viz"])
        .arg("999.1.1.1:99999")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("host:port"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A SIL `run --viz --mcap` with a WebSocket client subscribed: the backbone and the tips
/// arrive at their advertised rates, every tip decodes to a finite point in the base frame, no
/// sample is dropped, and the loop's run is as without the view (completed, no holds).
#[test]
fn sil_run_serves_the_view_to_a_websocket_client() {
    require("websockets");
    let port = free_port();
    let js = tmp("sil.json");
    let mcap = tmp("sil.mcap");
    let run = Command::new(env!("CARGO_BIN_EXE_ctr-control"))
        .current_dir(root())
        .args(["run", "--config", "config/sim-pc.toml", "--sim", "--quiet"])
        .args(["--duration", "8", "--log"])
        .arg(tmp("sil.csv"))
        .arg("--summary-json")
        .arg(&js)
        .arg("--viz")
        .arg(format!("127.0.0.1:{port}"))
        .arg("--mcap")
        .arg(&mcap)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let topics = [
        "/robot/backbone",
        "/tip/measured",
        "/tip/desired",
        "/tip/true",
    ];
    // two clients at once: the specification's subprotocol name and the SDK's
    let clients: Vec<_> = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
        .into_iter()
        .map(|name| {
            Command::new(python())
                .arg(root().join("tests/peer/viz_ws_client.py"))
                .args(["--subprotocol", name])
                .arg(format!("ws://127.0.0.1:{port}"))
                .arg("3")
                .args(topics)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outs: Vec<_> = clients
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    let r = run.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    for c in &outs {
        assert!(
            c.status.success(),
            "client: {}{}\nrun: {stderr}",
            String::from_utf8_lossy(&c.stdout),
            String::from_utf8_lossy(&c.stderr)
        );
    }
    assert_eq!(r.status.code(), Some(0), "{stderr}");
    for (c, name) in outs
        .iter()
        .zip(["foxglove.websocket.v1", "foxglove.sdk.v1"])
    {
        let v = last_json(&String::from_utf8_lossy(&c.stdout));
        assert_eq!(v["subprotocol"], name, "{v}");
        assert_eq!(v["server"], "ctr-control", "{v}");
        assert_eq!(v["bad_points"], 0, "{v}");
        for t in topics {
            let e = &v["topics"][t];
            let got = e["rate_hz"].as_f64().unwrap();
            let adv = e["advertised_rate_hz"].as_f64().unwrap();
            assert!(adv > 0.0, "{t}: no advertised rate: {v}");
            assert!(
                got > 0.6 * adv && got < 1.4 * adv,
                "{name} {t}: {got:.1} Hz received, {adv} Hz advertised: {v}"
            );
            assert!(e["count"].as_u64().unwrap() >= 20, "{t}: {v}");
        }
        assert_eq!(
            v["topics"]["/robot/backbone"]["schema_name"],
            "foxglove.SceneUpdate"
        );
        assert_eq!(
            v["topics"]["/tip/measured"]["schema_name"],
            "geometry_msgs/msg/PointStamped"
        );
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&js).unwrap()).unwrap();
    let viz = &s["viz"];
    assert!(viz["samples_published"].as_u64().unwrap() > 300, "{viz}");
    assert_eq!(viz["samples_dropped"], 0, "{viz}");
    assert_eq!(viz["samples_offered"], viz["samples_published"], "{viz}");
    assert_eq!(s["late_commands"], 0, "{s}");
    assert_eq!(s["exit_code"], 0, "{s}");
    assert!(std::fs::metadata(&mcap).unwrap().len() > 100_000);
}
