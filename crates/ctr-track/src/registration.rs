//! Registration of the tracker's camera frame (left camera) to the robot base frame from known point pairs.
//!
//! Pairs are tip positions measured by the tracker in the camera frame together with the same positions in the
//! robot base frame (e.g. the tip at known joint configurations through forward kinematics, or a pointer at
//! fiducials). The rigid transform `base_from_camera` is OpenCV's least-squares (Umeyama) `estimateAffine3D` with
//! the scale fixed to 1 and reflections excluded. The residuals (metres) are reported and stored in the file.

use crate::error::{CvContext, TrackError};
use crate::geometry::{Rigid, mat_to_vec_f64};
use opencv::calib3d;
use opencv::core::{self, Mat, Point3d, Vector};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One camera/base correspondence, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPair {
    /// The point in the camera (left camera) frame.
    pub camera_m: [f64; 3],
    /// The same point in the robot base frame.
    pub base_m: [f64; 3],
}

/// The registration file (what `ctr-track register` writes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Registration {
    /// RMS distance between the transformed camera points and the base points, metres.
    pub rms_residual_m: f64,
    /// Largest such distance, metres.
    pub max_residual_m: f64,
    /// Number of point pairs used.
    pub pairs: u32,
    /// `p_base = rotation * p_camera + translation_m`.
    pub base_from_camera: Rigid,
}

impl Registration {
    /// Checks the file's consistency; `file` names it in errors.
    pub fn validate(&self, file: &str) -> Result<(), TrackError> {
        self.base_from_camera
            .validate("base_from_camera")
            .map_err(|e| match e {
                TrackError::InvalidConfig {
                    field,
                    value,
                    constraint,
                } => TrackError::InvalidFile {
                    file: file.to_owned(),
                    field,
                    value,
                    constraint,
                },
                other => other,
            })?;
        for (name, v) in [
            ("rms_residual_m", self.rms_residual_m),
            ("max_residual_m", self.max_residual_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TrackError::InvalidFile {
                    file: file.to_owned(),
                    field: name.to_owned(),
                    value: v.to_string(),
                    constraint: "finite and >= 0",
                });
            }
        }
        Ok(())
    }

    /// Writes the registration as TOML, with the equivalent `[tip_receiver]` lines of `ctr_ctrp` as comments (for
    /// a tracker that sends camera-frame positions and lets the receiver transform them).
    pub fn save(&self, path: &Path) -> Result<(), TrackError> {
        let body = toml::to_string(self).map_err(|e| TrackError::Parse {
            file: path.display().to_string(),
            message: format!("cannot serialise the registration: {e}"),
        })?;
        let r = &self.base_from_camera.rotation;
        let t = &self.base_from_camera.translation_m;
        let text = format!(
            "# ctr-track registration: robot base frame from camera (left camera) frame, metres.\n\
             # Equivalent receiver settings (ctr_ctrp TipReceiverConfig) if the tracker sends camera-frame positions:\n\
             #   tracker_to_base_rotation = {r:?}\n\
             #   tracker_to_base_translation_m = {t:?}\n{body}"
        );
        std::fs::write(path, text).map_err(|source| TrackError::Io {
            action: "writing",
            path: path.to_owned(),
            source,
        })
    }

    /// Parses and validates TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, TrackError> {
        let r: Registration = toml::from_str(text).map_err(|e| TrackError::Parse {
            file: file.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        r.validate(file)?;
        Ok(r)
    }

    /// Reads and validates a registration file.
    pub fn load(path: &Path) -> Result<Self, TrackError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
            action: "reading",
            path: path.to_owned(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}

/// Estimates `base_from_camera` from at least 3 non-collinear pairs. Errors: too few pairs, non-finite values,
/// (nearly) collinear points (the rotation about their line is undetermined), OpenCV failures. Allocates.
pub fn register(pairs: &[PointPair]) -> Result<Registration, TrackError> {
    if pairs.len() < 3 {
        return Err(TrackError::Registration {
            detail: format!(
                "{} point pairs given; at least 3 non-collinear pairs are needed",
                pairs.len()
            ),
        });
    }
    for (i, p) in pairs.iter().enumerate() {
        if p.camera_m
            .iter()
            .chain(p.base_m.iter())
            .any(|v| !v.is_finite())
        {
            return Err(TrackError::Registration {
                detail: format!("pair {i} has a non-finite coordinate: {p:?}"),
            });
        }
    }
    // Spread of the points: the second singular value of the centred camera points (cv::SVD) must not vanish.
    let n = pairs.len();
    let mean = (0..3)
        .map(|k| pairs.iter().map(|p| p.camera_m[k]).sum::<f64>() / n as f64)
        .collect::<Vec<_>>();
    let centred: Vec<[f64; 3]> = pairs
        .iter()
        .map(|p| {
            [
                p.camera_m[0] - mean[0],
                p.camera_m[1] - mean[1],
                p.camera_m[2] - mean[2],
            ]
        })
        .collect();
    let m = Mat::from_slice_2d(&centred).cv("building the point matrix")?;
    let mut w = Mat::default();
    core::SVD::compute_def(&m, &mut w).cv("checking the point spread")?;
    let sv = mat_to_vec_f64(&w, "singular values")?;
    let spread = sv.get(1).copied().unwrap_or(0.0) / (n as f64).sqrt();
    if spread < 1e-3 {
        return Err(TrackError::Registration {
            detail: format!(
                "the camera points are (nearly) collinear (second principal spread {:.3} mm); use points that \
                 span a plane or a volume of at least a few millimetres",
                spread * 1e3
            ),
        });
    }
    let src: Vector<Point3d> = pairs
        .iter()
        .map(|p| Point3d::new(p.camera_m[0], p.camera_m[1], p.camera_m[2]))
        .collect();
    let dst: Vector<Point3d> = pairs
        .iter()
        .map(|p| Point3d::new(p.base_m[0], p.base_m[1], p.base_m[2]))
        .collect();
    let t = calib3d::estimate_affine_3d_1(&src, &dst, None, true)
        .cv("estimating the rigid transform")?;
    let v = mat_to_vec_f64(&t, "rigid transform")?;
    if v.len() != 12 {
        return Err(TrackError::Registration {
            detail: format!(
                "OpenCV returned a {}-element transform (expected 3x4)",
                v.len()
            ),
        });
    }
    let base_from_camera = Rigid {
        rotation: [[v[0], v[1], v[2]], [v[4], v[5], v[6]], [v[8], v[9], v[10]]],
        translation_m: [v[3], v[7], v[11]],
    };
    base_from_camera
        .validate("base_from_camera")
        .map_err(|e| TrackError::Registration {
            detail: format!("degenerate result: {e}"),
        })?;
    let d: Vec<f64> = pairs
        .iter()
        .map(|p| {
            let q = base_from_camera.apply(p.camera_m);
            (0..3)
                .map(|k| (q[k] - p.base_m[k]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
    let max = d.iter().copied().fold(0.0, f64::max);
    Ok(Registration {
        rms_residual_m: rms,
        max_residual_m: max,
        pairs: n as u32,
        base_from_camera,
    })
}

/// Reads point pairs from a CSV with the header `camera_x_m,camera_y_m,camera_z_m,base_x_m,base_y_m,base_z_m` (any
/// column order, other columns ignored, `#` comments). Errors name file, line and column.
pub fn read_pairs_csv(path: &Path) -> Result<Vec<PointPair>, TrackError> {
    let file = path.display().to_string();
    let csv_err = |line: u64, detail: String| TrackError::Csv {
        file: file.clone(),
        line,
        detail,
    };
    let mut rd = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_path(path)
        .map_err(|e| csv_err(0, e.to_string()))?;
    let headers = rd.headers().map_err(|e| csv_err(1, e.to_string()))?.clone();
    const COLS: [&str; 6] = [
        "camera_x_m",
        "camera_y_m",
        "camera_z_m",
        "base_x_m",
        "base_y_m",
        "base_z_m",
    ];
    let idx: Vec<usize> =
        COLS.iter()
            .map(|c| {
                headers.iter().position(|h| h == *c).ok_or_else(|| {
                    csv_err(1, format!("missing column {c} (need {})", COLS.join(",")))
                })
            })
            .collect::<Result<_, _>>()?;
    let mut out = Vec::new();
    for rec in rd.records() {
        let rec = rec.map_err(|e| csv_err(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let mut v = [0.0; 6];
        for (k, &i) in idx.iter().enumerate() {
            let s = rec.get(i).unwrap_or("");
            v[k] = s
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    csv_err(line, format!("{} = {s:?} is not a finite number", COLS[k]))
                })?;
        }
        out.push(PointPair {
            camera_m: [v[0], v[1], v[2]],
            base_m: [v[3], v[4], v[5]],
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn truth() -> Rigid {
        let r = nalgebra::Rotation3::from_euler_angles(1.2, -0.4, 2.0);
        Rigid::from_parts(r.matrix(), &nalgebra::Vector3::new(0.02, -0.27, 0.18))
    }

    #[test]
    fn recovers_a_known_transform_from_noisy_pairs() {
        let t = truth();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pairs: Vec<PointPair> = (0..20)
            .map(|_| {
                let c = [
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.03..0.03),
                    rng.random_range(0.25..0.3),
                ];
                let mut b = t.apply(c);
                for v in &mut b {
                    *v += rng.random_range(-1e-4..1e-4);
                }
                PointPair {
                    camera_m: c,
                    base_m: b,
                }
            })
            .collect();
        let reg = register(&pairs).unwrap();
        assert!(
            reg.base_from_camera.rotation_angle_to(&t) < 2e-3,
            "rotation error"
        );
        assert!((reg.base_from_camera.t() - t.t()).norm() < 5e-4);
        assert!(
            reg.rms_residual_m < 1.2e-4 && reg.rms_residual_m > 1e-5,
            "{}",
            reg.rms_residual_m
        );
        assert!(reg.max_residual_m >= reg.rms_residual_m);
        assert_eq!(reg.pairs, 20);
    }

    #[test]
    fn degenerate_inputs_are_explained() {
        let e = register(&[]).unwrap_err().to_string();
        assert!(
            e.contains("0 point pairs") && e.contains("at least 3"),
            "{e}"
        );
        let line: Vec<PointPair> = (0..5)
            .map(|i| {
                let c = [0.01 * f64::from(i), 0.0, 0.3];
                PointPair {
                    camera_m: c,
                    base_m: truth().apply(c),
                }
            })
            .collect();
        let e = register(&line).unwrap_err().to_string();
        assert!(e.contains("collinear"), "{e}");
        let mut bad = line.clone();
        bad[0].base_m[2] = f64::NAN;
        assert!(register(&bad).unwrap_err().to_string().contains("pair 0"));
    }

    #[test]
    fn csv_errors_name_line_and_column() {
        let dir = std::env::temp_dir().join(format!("ctr-track-reg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("pairs.csv");
        std::fs::write(
            &p,
            "camera_x_m,camera_y_m,camera_z_m,base_x_m,base_y_m,base_z_m\n0,0,0.3,0,0,0.1\n0,x,0.3,0,0,0.1\n",
        )
        .unwrap();
        let e = read_pairs_csv(&p).unwrap_err().to_string();
        assert!(e.contains("pairs.csv:3") && e.contains("camera_y_m"), "{e}");
        std::fs::write(&p, "camera_x_m,camera_y_m\n0,0\n").unwrap();
        let e = read_pairs_csv(&p).unwrap_err().to_string();
        assert!(e.contains("missing column camera_z_m"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn file_round_trip() {
        let reg = Registration {
            rms_residual_m: 1e-4,
            max_residual_m: 2e-4,
            pairs: 6,
            base_from_camera: truth(),
        };
        let dir = std::env::temp_dir().join(format!("ctr-track-regf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("reg.toml");
        reg.save(&p).unwrap();
        assert_eq!(Registration::load(&p).unwrap(), reg);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains("tracker_to_base_rotation"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
