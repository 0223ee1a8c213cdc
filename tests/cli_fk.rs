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

fn robot_path() -> String {
    format!(
        "{}/config/robots/khadem2020.toml",
        env!("CARGO_MANIFEST_DIR")
    )
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ctr-fk-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `fk` on `input` (written to a file) with `extra` arguments; returns the output and
/// its rows (header first) when it was written.
fn fk(
    name: &str,
    input: &str,
    extra: &[&str],
) -> (std::process::Output, Option<Vec<csv::StringRecord>>) {
    let dir = tmp(name);
    let (inp, out) = (dir.join("in.csv"), dir.join("out.csv"));
    std::fs::write(&inp, input).unwrap();
    let _ = std::fs::remove_file(&out);
    let o = bin()
        .args(["fk", "--robot", &robot_path()])
        .args(["--input", inp.to_str().unwrap()])
        .args(["--output", out.to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap();
    let rows = out.exists().then(|| {
        let mut rdr = csv::ReaderBuilder::new()
            .has_headers(false)
            .from_path(&out)
            .unwrap();
        rdr.records().map(|r| r.unwrap()).collect()
    });
    (o, rows)
}

const Q_HEADER: &str = "beta1,beta2,beta3,theta1,theta2,theta3";
const W_HEADER: &str = "beta1,beta2,beta3,theta1,theta2,theta3,fx,fy,fz,mx,my,mz";

#[test]
fn huge_tip_forces_get_a_reason_and_no_nan() {
    let input = format!(
        "{W_HEADER}\n\
         -0.25,-0.2,-0.1,0.3,-0.5,1.0,0,0,0,0,0,0\n\
         -0.25,-0.2,-0.1,0.3,-0.5,1.0,100,0,0,0,0,0\n\
         -0.25,-0.2,-0.1,0.3,-0.5,1.0,1e300,0,0,0,0,0\n\
         -0.25,-0.2,-0.1,0.3,-0.5,1.0,0,0,0,0,0,0\n"
    );
    let (o, rows) = fk("force", &input, &["--cold"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = rows.unwrap();
    let h = &rows[0];
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    assert_eq!(rows.len(), 5);
    for r in &rows[1..] {
        let status = &r[col("status")];
        assert!(
            status == "converged" || !r[col("reason")].is_empty(),
            "a {status} row without a reason: {r:?}"
        );
        for (c, v) in h
            .iter()
            .zip(r.iter())
            .skip(col("x"))
            .take(col("status") - col("x"))
        {
            assert!(
                v.is_empty() || v.parse::<f64>().is_ok_and(f64::is_finite),
                "column {c} = `{v}` in {r:?}"
            );
        }
    }
    assert_eq!(&rows[1][col("status")], "converged");
    assert_ne!(&rows[2][col("status")], "converged");
    assert_ne!(&rows[3][col("status")], "converged");
    assert_eq!(&rows[4][col("status")], "converged");
}

#[test]
fn tiny_backbone_steps_are_refused_before_writing() {
    let input = format!("{Q_HEADER}\n-0.25,-0.2,-0.1,0.3,-0.5,1.0\n");
    let (o, rows) = fk("step", &input, &["--backbone-step", "1e-300"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("--backbone-step") && err.contains("100000") && err.contains(">= 5.340e-6 m"),
        "{err}"
    );
    assert!(rows.is_none(), "nothing is written");
    // the smallest allowed step is accepted
    let (o, rows) = fk("step-ok", &input, &["--backbone-step", "5.35e-6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(rows.unwrap().len(), 2);
}

#[test]
fn bad_values_are_reported_on_their_line_of_the_file() {
    // line 1 header, 2 a row, 3 and 4 blank, 5 the bad value
    let input =
        format!("{Q_HEADER}\n-0.25,-0.2,-0.1,0.3,-0.5,1.0\n\n\n-0.25,-0.2,-0.1,0.3,oops,1.0\n");
    let (o, rows) = fk("lines", &input, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = rows.unwrap();
    let reason = rows[2].iter().next_back().unwrap().to_string();
    assert!(
        reason.starts_with("line 5:") && reason.contains("theta2"),
        "{reason}"
    );
}

#[test]
fn robot_value_errors_name_the_file_and_line() {
    let dir = tmp("robot");
    let text = std::fs::read_to_string(robot_path()).unwrap();
    let bad = text.replacen("youngs_modulus_pa = 68.6e9", "youngs_modulus_pa = 68.6", 1);
    let line = bad
        .lines()
        .position(|l| l.starts_with("youngs_modulus_pa = 68.6"))
        .unwrap()
        + 1;
    let robot = dir.join("robot.toml");
    std::fs::write(&robot, bad).unwrap();
    let input = dir.join("in.csv");
    std::fs::write(&input, format!("{Q_HEADER}\n-0.25,-0.2,-0.1,0,0,0\n")).unwrap();
    let o = bin()
        .args(["fk", "--robot", robot.to_str().unwrap()])
        .args(["--input", input.to_str().unwrap()])
        .args(["--output", dir.join("out.csv").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains(&format!("{}, line {line}, column 21", robot.display()))
            && err.contains("tube 2 (middle)")
            && err.contains("youngs_modulus_pa"),
        "{err}"
    );
}

#[test]
fn rows_outside_the_joint_limits_are_marked_with_the_limit() {
    let input = format!(
        "{Q_HEADER}\n\
         -0.31,-0.26,-0.2,0,0,0\n\
         -0.45,-0.37,-0.30,0,0,0\n\
         -0.31,-0.26,-0.255,0,0,0\n\
         -0.15,-0.1,-0.001,0,0,0\n\
         -0.31,-0.26,-0.2,0,0,0\n"
    );
    let (o, rows) = fk("limits", &input, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("3 outside_limits"), "{err}");
    let rows = rows.unwrap();
    let h = &rows[0];
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let status: Vec<&str> = rows[1..].iter().map(|r| &r[col("status")]).collect();
    assert_eq!(
        status,
        [
            "converged",
            "outside_limits",
            "outside_limits",
            "outside_limits",
            "converged"
        ]
    );
    let reason = |k: usize| rows[k][col("reason")].to_string();
    assert!(reason(1).is_empty());
    assert!(
        reason(2).contains("min_base_m[3]") && reason(2).contains("solved all the same"),
        "{}",
        reason(2)
    );
    assert!(reason(3).contains("collar_gap_m"), "{}", reason(3));
    assert!(reason(4).contains("entry_margin_m"), "{}", reason(4));
    // still solved: the tip is there
    assert!(rows[2][col("x")].parse::<f64>().is_ok());
}
