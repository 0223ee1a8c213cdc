//! End-to-end: the `ctr-control fk` batch on the shipped sample files.
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ctr-control"))
}

#[test]
fn fk_keeps_every_row_and_marks_bad_ones() {
    let dir = std::env::temp_dir().join(format!("ctr-fk-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("loads.csv");
    let root = env!("CARGO_MANIFEST_DIR");
    let st = bin()
        .args([
            "fk",
            "--robot",
            &format!("{root}/config/robots/khadem2020.toml"),
        ])
        .args([
            "--input",
            &format!("{root}/config/samples/khadem2020_loads.csv"),
        ])
        .args(["--output", out.to_str().unwrap(), "--backbone-step", "0.01"])
        .status()
        .unwrap();
    assert!(st.success());
    let mut rdr = csv::Reader::from_path(&out).unwrap();
    let h = rdr.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 6, "no row is dropped");
    let status: Vec<&str> = rows.iter().map(|r| &r[col("status")]).collect();
    assert_eq!(
        status,
        [
            "converged",
            "converged",
            "converged",
            "invalid_input",
            "invalid_input",
            "converged"
        ]
    );
    assert!(rows[3][col("reason")].contains("beta_1 <= beta_2"));
    assert!(rows[4][col("reason")].contains("theta2"));
    // the unloaded row against the library
    let robot = ctr_model::Robot::khadem2020();
    let eq = ctr_model::solve(
        &robot,
        &Default::default(),
        &[-0.25, -0.2, -0.1, 0.3, -0.5, 1.0],
        None,
    )
    .unwrap();
    let x: f64 = rows[0][col("x")].parse().unwrap();
    assert!((x - eq.tip.position.x).abs() < 1e-9);
    // a load moves the tip
    let x1: f64 = rows[1][col("x")].parse().unwrap();
    assert!((x1 - x).abs() > 1e-4);
    let bb = std::fs::read_to_string(dir.join("loads.backbone.csv")).unwrap();
    assert!(bb.lines().count() > 20);
    // a header that does not fit the robot is refused with a message
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "beta1,beta2,theta1,theta2\n0,0,0,0\n").unwrap();
    let o = bin()
        .args([
            "fk",
            "--robot",
            &format!("{root}/config/robots/khadem2020.toml"),
        ])
        .args([
            "--input",
            bad.to_str().unwrap(),
            "--output",
            dir.join("x.csv").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("header must be"));
}

#[test]
fn tip_send_replays_a_csv_as_datagrams() {
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(std::time::Duration::from_secs(5)))
        .unwrap();
    let addr = sock.local_addr().unwrap();
    let dir = std::env::temp_dir().join(format!("ctr-tip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("tip.csv");
    std::fs::write(
        &csv,
        "time_s,x_m,y_m,z_m\n0.0,0.01,0.02,0.10\n0.01,0.011,0.02,0.10\n0.02,nan,nan,nan\n",
    )
    .unwrap();
    let st = bin()
        .args([
            "tip-send",
            "--csv",
            csv.to_str().unwrap(),
            "--to",
            &addr.to_string(),
            "--time-scale",
            "0",
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    for _ in 0..3 {
        let (len, _) = sock.recv_from(&mut buf).unwrap();
        got.push(ctr_hw::udp::TipDatagram::decode(&buf[..len]).unwrap());
    }
    assert_eq!(got[0].position_m, [0.01, 0.02, 0.10]);
    assert_eq!(got[1].sequence, got[0].sequence + 1);
}
