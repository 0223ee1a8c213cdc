//! Where the desired tip comes from: the scenario's trajectory, or a CSV of timed tip waypoints.

use std::path::Path;

use anyhow::{Context, Result, bail};
use nalgebra::Vector3;

/// The reference of a run.
#[derive(Debug, Clone)]
pub enum Reference {
    /// The scenario's trajectory (placed at its origin).
    Scenario,
    /// Timed waypoints, linearly interpolated.
    Waypoints(Waypoints),
}

/// Timed tip waypoints in the robot base frame (m), strictly increasing times from 0; before the
/// first and after the last the end points are held.
#[derive(Debug, Clone, PartialEq)]
pub struct Waypoints {
    t: Vec<f64>,
    p: Vec<Vector3<f64>>,
}

impl Waypoints {
    /// Builds from times and points. Errors name the row of the first bad value.
    ///
    /// # Errors
    /// No rows, non-finite values, times not strictly increasing or the first time not 0.
    pub fn new(t: Vec<f64>, p: Vec<Vector3<f64>>) -> Result<Waypoints> {
        if t.is_empty() || t.len() != p.len() {
            bail!("a reference needs at least one waypoint");
        }
        for (i, (ti, pi)) in t.iter().zip(&p).enumerate() {
            if !ti.is_finite() || pi.iter().any(|v| !v.is_finite()) {
                bail!("waypoint {} (t = {ti}): values must be finite", i + 1);
            }
            if i == 0 && ti.abs() > 1e-12 {
                bail!("waypoint 1: t_s = {ti}, the first waypoint must be at t_s = 0");
            }
            if i > 0 && *ti <= t[i - 1] {
                bail!(
                    "waypoint {} (t = {ti}): times must increase strictly (previous {})",
                    i + 1,
                    t[i - 1]
                );
            }
        }
        Ok(Waypoints { t, p })
    }

    /// Time of the last waypoint (s).
    pub fn duration(&self) -> f64 {
        *self.t.last().unwrap_or(&0.0)
    }

    /// The position at `t` (linear between waypoints). Does not allocate.
    pub fn position(&self, t: f64) -> Vector3<f64> {
        let n = self.t.len();
        // (a NaN time also gives the first waypoint)
        if t.is_nan() || t <= self.t[0] {
            return self.p[0];
        }
        if t >= self.t[n - 1] {
            return self.p[n - 1];
        }
        let k = self.t.partition_point(|&x| x <= t);
        let (t0, t1) = (self.t[k - 1], self.t[k]);
        let a = (t - t0) / (t1 - t0);
        self.p[k - 1] + (self.p[k] - self.p[k - 1]) * a
    }
}

impl Reference {
    /// Reads a waypoint CSV with the header `t_s,x_m,y_m,z_m` (or `time_s,x_m,y_m,z_m`, as
    /// `tip-send` reads; robot base frame, metres);
    /// `#` starts a comment line.
    ///
    /// # Errors
    /// Missing file, a wrong header, a value that is no number (file, line and column named),
    /// and the checks of [`Waypoints::new`].
    pub fn from_csv(path: &Path) -> Result<Reference> {
        let mut r = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .trim(csv::Trim::All)
            .from_path(path)
            .with_context(|| format!("reading the reference CSV {}", path.display()))?;
        let header = r
            .headers()
            .with_context(|| format!("reading the header of {}", path.display()))?
            .clone();
        // `time_s` (the header of `tip-send`'s CSVs) is the same column as `t_s`
        let want = ["t_s", "x_m", "y_m", "z_m"];
        let same = |a: &str, b: &str| a == b || (b == "t_s" && ctr_hw::udp::is_time_column(a));
        if header.len() != 4 || header.iter().zip(want).any(|(a, b)| !same(a, b)) {
            bail!(
                "{}: header must be `t_s,x_m,y_m,z_m` (or `time_s,...`), found `{}`",
                path.display(),
                header.iter().collect::<Vec<_>>().join(",")
            );
        }
        let (mut t, mut p) = (Vec::new(), Vec::new());
        for rec in r.records() {
            let rec = rec.with_context(|| format!("reading {}", path.display()))?;
            let line = rec.position().map_or(0, |p| p.line());
            let mut v = [0.0; 4];
            for (c, x) in v.iter_mut().enumerate() {
                let s = rec.get(c).unwrap_or("");
                *x = s.parse().map_err(|_| {
                    anyhow::anyhow!(
                        "{} line {line}, column {}: {s:?} is not a number",
                        path.display(),
                        want[c]
                    )
                })?;
            }
            t.push(v[0]);
            p.push(Vector3::new(v[1], v[2], v[3]));
        }
        let w = Waypoints::new(t, p).with_context(|| format!("reference {}", path.display()))?;
        Ok(Reference::Waypoints(w))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_and_holds() {
        let w = Waypoints::new(
            vec![0.0, 1.0, 3.0],
            vec![Vector3::zeros(), Vector3::x(), Vector3::new(1.0, 2.0, 0.0)],
        )
        .unwrap();
        assert_eq!(w.position(-1.0), Vector3::zeros());
        assert!((w.position(0.5) - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-12);
        assert!((w.position(2.0) - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
        assert_eq!(w.position(10.0), Vector3::new(1.0, 2.0, 0.0));
        assert_eq!(w.duration(), 3.0);
    }

    #[test]
    fn reads_t_s_and_time_s_headers_alike() {
        let dir = std::env::temp_dir().join(format!("ctr-ref-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let body = "0.0,0,0,0.1\n1.0,0.001,0,0.1\n";
        for head in ["t_s,x_m,y_m,z_m", "time_s,x_m,y_m,z_m"] {
            let p = dir.join("ref.csv");
            std::fs::write(&p, format!("{head}\n{body}")).unwrap();
            let Reference::Waypoints(w) = Reference::from_csv(&p).unwrap() else {
                panic!("{head}: not waypoints");
            };
            assert_eq!(w.duration(), 1.0, "{head}");
            assert!((w.position(0.5) - Vector3::new(0.0005, 0.0, 0.1)).norm() < 1e-12);
        }
        let p = dir.join("bad.csv");
        std::fs::write(&p, format!("t,x_m,y_m,z_m\n{body}")).unwrap();
        let e = format!("{:#}", Reference::from_csv(&p).unwrap_err());
        assert!(
            e.contains("bad.csv") && e.contains("`t_s,x_m,y_m,z_m`"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn rejects_bad_waypoints() {
        let z = Vector3::zeros();
        assert!(Waypoints::new(vec![], vec![]).is_err());
        assert!(Waypoints::new(vec![0.0, 0.0], vec![z, z]).is_err());
        assert!(Waypoints::new(vec![0.5], vec![z]).is_err());
        let e = Waypoints::new(vec![0.0, 1.0], vec![z, Vector3::new(f64::NAN, 0.0, 0.0)]);
        assert!(e.unwrap_err().to_string().contains("waypoint 2"));
    }
}
