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

/// Runs `fk` on `input` (written to a file in a folder of its own) with `extra` arguments,
/// after removing what an earlier run left; returns the process output and the output path
/// (its backbone file is `out.with_extension("backbone.csv")`).
fn run_fk(name: &str, input: &str, extra: &[&str]) -> (std::process::Output, std::path::PathBuf) {
    let dir = tmp(name);
    let (inp, out) = (dir.join("in.csv"), dir.join("out.csv"));
    std::fs::write(&inp, input).unwrap();
    let _ = std::fs::remove_file(&out);
    let _ = std::fs::remove_file(out.with_extension("backbone.csv"));
    let o = bin()
        .args(["fk", "--robot", &robot_path()])
        .args(["--input", inp.to_str().unwrap()])
        .args(["--output", out.to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap();
    (o, out)
}

/// Runs `fk` on `input` (written to a file) with `extra` arguments; returns the output and
/// its rows (header first) when it was written.
fn fk(
    name: &str,
    input: &str,
    extra: &[&str],
) -> (std::process::Output, Option<Vec<csv::StringRecord>>) {
    let (o, out) = run_fk(name, input, extra);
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

/// A CSV (with wrench columns) of `m` random configurations of the Table I robot, seeded, a
/// tip load on every fourth row; then short paths (small steps, followed along the path) from
/// random starts, some with a ramping tip force, with an unreadable row and a row outside the
/// joint limits inside some of them.
fn random_input(seed: u64, m: usize) -> String {
    use rand::{Rng, SeedableRng};
    let robot = ctr_model::Robot::khadem2020();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let draw = |rng: &mut rand_chacha::ChaCha8Rng| {
        ctr_model::sample::random_valid_q(&robot, || rng.random::<f64>()).unwrap()
    };
    let row = |q: &[f64], w: [f64; 6]| {
        q[..6]
            .iter()
            .chain(&w)
            .map(|v| format!("{v:.6}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut lines = vec![W_HEADER.to_string()];
    for k in 0..m {
        let q = draw(&mut rng);
        let w = if k % 4 == 1 {
            [0.1 * rng.random::<f64>(), -0.05, 0.02, 0.0, 0.001, 0.0]
        } else {
            [0.0; 6]
        };
        lines.push(row(&q, w));
    }
    for p in 0..12 {
        let start = draw(&mut rng);
        let loaded = p % 3 == 0;
        for s in 0..rng.random_range(2..15) {
            let mut q = start;
            let t = f64::from(s);
            q[3] += 0.04 * t;
            q[4] -= 0.03 * t;
            q[5] += 0.02 * t;
            let f = if loaded { 0.01 * t } else { 0.0 };
            if s == 1 && p % 4 == 1 {
                lines.push("-0.25,-0.2,-0.1,0.3,oops,1.0,0,0,0,0,0,0".to_string());
            }
            if s == 1 && p % 4 == 2 {
                lines.push(row(&[-0.45, -0.37, -0.30, 0.0, 0.0, 0.0], [0.0; 6]));
            }
            lines.push(row(&q, [f, 0.0, 0.0, 0.0, 0.0, 0.0]));
        }
    }
    lines.join("\n") + "\n"
}

/// Runs `fk` on `input` and returns the output file and the backbone file (when asked for
/// with `--backbone-step`), failing the test when `fk` fails.
fn fk_bytes(name: &str, input: &str, extra: &[&str]) -> (Vec<u8>, Option<Vec<u8>>) {
    let (o, out) = run_fk(name, input, extra);
    let bb = out.with_extension("backbone.csv");
    assert!(
        o.status.success(),
        "fk {extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    (std::fs::read(&out).unwrap(), std::fs::read(&bb).ok())
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let root = env!("CARGO_MANIFEST_DIR");
    let sample = std::fs::read_to_string(format!("{root}/config/samples/khadem2020_path.csv"))
        .expect("the sample path");
    let random = random_input(16, 200);
    for (name, input) in [("sample", &sample), ("random", &random)] {
        for mode in [&[][..], &["--cold"][..], &["--backbone-step", "0.02"][..]] {
            let run = |extra: &[&str]| {
                let args: Vec<&str> = mode.iter().chain(extra).copied().collect();
                fk_bytes(&format!("threads-{name}"), input, &args)
            };
            let (one, one_bb) = run(&["--threads", "1"]);
            assert!(one.len() > 1000 && one_bb.is_some() == mode.len().eq(&2));
            // more threads; and batches of 7 rows, so that paths go on across batches
            for extra in [
                &["--threads", "2"][..],
                &["--threads", "3"][..],
                &["--threads", "2", "--batch-rows", "7"][..],
                &["--threads", "1", "--batch-rows", "1"][..],
            ] {
                let (out, bb) = run(extra);
                assert!(
                    out == one,
                    "{name} {mode:?} {extra:?}: the output differs from one thread's"
                );
                assert!(
                    bb == one_bb,
                    "{name} {mode:?} {extra:?}: the backbone differs from one thread's"
                );
            }
        }
    }
    // the random input has what the comparison should cover: loads, bad rows, followed rows
    let (o, rows) = fk("threads-check", &random, &["--threads", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = rows.unwrap();
    let h = &rows[0];
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let count = |status: &str| {
        rows[1..]
            .iter()
            .filter(|r| &r[col("status")] == status)
            .count()
    };
    assert!(count("converged") > 200, "{}", count("converged"));
    assert!(
        count("invalid_input") >= 3 && count("outside_limits") >= 3,
        "{} invalid, {} outside the limits",
        count("invalid_input"),
        count("outside_limits")
    );
    assert!(
        rows[1..]
            .iter()
            .any(|r| r[col("fx")].parse::<f64>().unwrap() > 0.0)
    );
}

#[test]
fn threads_must_be_a_positive_whole_number() {
    let input = format!("{Q_HEADER}\n-0.25,-0.2,-0.1,0.3,-0.5,1.0\n");
    for bad in ["0", "abc", "-1", "1.5", "100000"] {
        let arg = format!("--threads={bad}");
        let (o, rows) = fk("threads-bad", &input, &[&arg]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "--threads {bad}: {err}");
        assert!(
            err.contains("--threads")
                && err.contains(&format!(
                    "expected a number of worker threads from 1 to 1024, got `{bad}`"
                )),
            "--threads {bad}: {err}"
        );
        assert!(rows.is_none(), "--threads {bad}: nothing is written");
    }
    let (o, rows) = fk("threads-ok", &input, &["--threads", "1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert_eq!(rows.unwrap().len(), 2);
    assert!(
        err.contains("1 converged") && err.contains("1 thread)"),
        "{err}"
    );
}
