//! Rigid transforms and pinhole camera models, with conversions to OpenCV's representations.
//!
//! A [`Rigid`] named `b_from_a` maps a point from frame `a` to frame `b`: `p_b = R p_a + t`. Rotations are stored
//! row-major, translations in metres. Cameras follow OpenCV: x right, y down, z forward (along the optical axis),
//! pixel coordinates with the origin at the centre of the top-left pixel.

use crate::error::{CvContext, TrackError};
use nalgebra::{Matrix3, Vector3};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// A rigid transform `p_b = rotation * p_a + translation_m` (rotation row-major, translation in metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rigid {
    /// Rotation matrix, row-major (orthonormal, determinant +1).
    pub rotation: [[f64; 3]; 3],
    /// Translation in metres.
    pub translation_m: [f64; 3],
}

impl Default for Rigid {
    fn default() -> Self {
        Rigid::IDENTITY
    }
}

impl Rigid {
    /// The identity transform.
    pub const IDENTITY: Rigid = Rigid {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_m: [0.0; 3],
    };

    /// From a nalgebra rotation matrix and translation.
    pub fn from_parts(r: &Matrix3<f64>, t: &Vector3<f64>) -> Self {
        let mut rotation = [[0.0; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = r[(i, j)];
            }
        }
        Rigid {
            rotation,
            translation_m: [t[0], t[1], t[2]],
        }
    }

    /// The rotation as a nalgebra matrix.
    pub fn r(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.rotation[i][j])
    }

    /// The translation as a nalgebra vector (metres).
    pub fn t(&self) -> Vector3<f64> {
        Vector3::from(self.translation_m)
    }

    /// Applies the transform to a point (metres).
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let q = self.r() * Vector3::from(p) + self.t();
        [q[0], q[1], q[2]]
    }

    /// The inverse transform (`a_from_b` of a `b_from_a`).
    pub fn inverse(&self) -> Rigid {
        let rt = self.r().transpose();
        Rigid::from_parts(&rt, &(-(rt * self.t())))
    }

    /// Composition `self * other`: first `other` (`b_from_a`), then `self` (`c_from_b`), giving `c_from_a`.
    pub fn compose(&self, other: &Rigid) -> Rigid {
        Rigid::from_parts(&(self.r() * other.r()), &(self.r() * other.t() + self.t()))
    }

    /// Rotation angle of `self^-1 * other` in radians (0 for equal rotations).
    pub fn rotation_angle_to(&self, other: &Rigid) -> f64 {
        let d = self.r().transpose() * other.r();
        ((d.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
    }

    /// Checks finiteness and orthonormality (within 1e-6) with determinant +1; `field` names it in errors.
    pub fn validate(&self, field: &str) -> Result<(), TrackError> {
        let all = self
            .rotation
            .iter()
            .flatten()
            .chain(self.translation_m.iter());
        if all.clone().any(|v| !v.is_finite()) {
            return Err(TrackError::config(
                field,
                format!("{self:?}"),
                "finite numbers",
            ));
        }
        let r = self.r();
        let err = (r * r.transpose() - Matrix3::identity()).abs().max();
        if err > 1e-6 || r.determinant() < 0.0 {
            return Err(TrackError::config(
                format!("{field}.rotation"),
                format!("{:?}", self.rotation),
                "an orthonormal rotation matrix with determinant +1 (within 1e-6)",
            ));
        }
        Ok(())
    }

    /// The rotation as an OpenCV Rodrigues vector (3x1 `CV_64F`) and the translation as a 3x1 `CV_64F` Mat.
    /// Allocates.
    pub fn to_rvec_tvec(&self) -> Result<(Mat, Mat), TrackError> {
        let r = Mat::from_slice_2d(&self.rotation).cv("building a rotation matrix")?;
        let mut rvec = Mat::default();
        opencv::calib3d::rodrigues_def(&r, &mut rvec).cv("converting a rotation to Rodrigues")?;
        let tvec = Mat::from_slice_2d(&[
            [self.translation_m[0]],
            [self.translation_m[1]],
            [self.translation_m[2]],
        ])
        .cv("building a translation vector")?;
        Ok((rvec, tvec))
    }

    /// From an OpenCV rotation (3x3 matrix or 3-element Rodrigues vector, `CV_64F`) and a 3-element translation.
    pub fn from_cv(rotation: &Mat, translation: &Mat) -> Result<Rigid, TrackError> {
        let r = if rotation.rows() == 3 && rotation.cols() == 3 {
            rotation.clone()
        } else {
            let mut r = Mat::default();
            opencv::calib3d::rodrigues_def(rotation, &mut r)
                .cv("converting Rodrigues to a rotation")?;
            r
        };
        let rm = mat_to_vec_f64(&r, "rotation")?;
        let tm = mat_to_vec_f64(translation, "translation")?;
        if rm.len() != 9 || tm.len() != 3 {
            return Err(TrackError::Calibration {
                detail: format!(
                    "OpenCV returned a {}-element rotation and a {}-element translation (expected 9 and 3)",
                    rm.len(),
                    tm.len()
                ),
            });
        }
        let mut rotation = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                rotation[i][j] = rm[3 * i + j];
            }
        }
        Ok(Rigid {
            rotation,
            translation_m: [tm[0], tm[1], tm[2]],
        })
    }
}

/// A pinhole camera with OpenCV's 5-coefficient distortion model `(k1, k2, p1, p2, k3)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraModel {
    /// Intrinsic matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` in pixels.
    pub camera_matrix: [[f64; 3]; 3],
    /// Distortion coefficients `[k1, k2, p1, p2, k3]` (dimensionless).
    pub distortion: [f64; 5],
}

impl CameraModel {
    /// A camera with focal lengths `fx`, `fy`, principal point `cx`, `cy` (pixels) and distortion.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, distortion: [f64; 5]) -> Self {
        CameraModel {
            camera_matrix: [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]],
            distortion,
        }
    }

    /// Focal length in x, pixels.
    pub fn fx(&self) -> f64 {
        self.camera_matrix[0][0]
    }
    /// Focal length in y, pixels.
    pub fn fy(&self) -> f64 {
        self.camera_matrix[1][1]
    }
    /// Principal point x, pixels.
    pub fn cx(&self) -> f64 {
        self.camera_matrix[0][2]
    }
    /// Principal point y, pixels.
    pub fn cy(&self) -> f64 {
        self.camera_matrix[1][2]
    }

    /// Checks that the model is usable for an image of `width` x `height` pixels; `field` names it in errors.
    pub fn validate(&self, field: &str, width: u32, height: u32) -> Result<(), TrackError> {
        let k = &self.camera_matrix;
        if k.iter()
            .flatten()
            .chain(self.distortion.iter())
            .any(|v| !v.is_finite())
        {
            return Err(TrackError::config(
                field,
                format!("{self:?}"),
                "finite numbers",
            ));
        }
        if !(self.fx() > 0.0 && self.fy() > 0.0) {
            return Err(TrackError::config(
                format!("{field}.camera_matrix"),
                format!("fx {} fy {}", self.fx(), self.fy()),
                "fx > 0 and fy > 0 pixels",
            ));
        }
        let (w, h) = (f64::from(width), f64::from(height));
        if !(0.0..=w).contains(&self.cx()) || !(0.0..=h).contains(&self.cy()) {
            return Err(TrackError::config(
                format!("{field}.camera_matrix"),
                format!("cx {} cy {}", self.cx(), self.cy()),
                "a principal point inside the image",
            ));
        }
        if k[0][1] != 0.0 || k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
            return Err(TrackError::config(
                format!("{field}.camera_matrix"),
                format!("{k:?}"),
                "of the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
            ));
        }
        Ok(())
    }

    /// The intrinsic matrix as a 3x3 `CV_64F` Mat. Allocates.
    pub fn k_mat(&self) -> Result<Mat, TrackError> {
        Mat::from_slice_2d(&self.camera_matrix).cv("building a camera matrix")
    }

    /// The distortion coefficients as a 1x5 `CV_64F` Mat. Allocates.
    pub fn d_mat(&self) -> Result<Mat, TrackError> {
        Mat::from_slice_2d(&[self.distortion]).cv("building distortion coefficients")
    }

    /// From OpenCV's camera matrix (3x3) and distortion (4, 5 or more coefficients; the first 5 are kept, missing
    /// ones are 0).
    pub fn from_cv(k: &Mat, d: &Mat) -> Result<CameraModel, TrackError> {
        let kv = mat_to_vec_f64(k, "camera matrix")?;
        let dv = mat_to_vec_f64(d, "distortion")?;
        if kv.len() != 9 {
            return Err(TrackError::Calibration {
                detail: format!("camera matrix has {} elements (expected 9)", kv.len()),
            });
        }
        let mut camera_matrix = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                camera_matrix[i][j] = kv[3 * i + j];
            }
        }
        let mut distortion = [0.0; 5];
        for (slot, v) in distortion.iter_mut().zip(dv.iter()) {
            *slot = *v;
        }
        Ok(CameraModel {
            camera_matrix,
            distortion,
        })
    }

    /// Projects world points into this camera with OpenCV's `projectPoints` (distortion applied); the camera sees
    /// the world through `camera_from_world`. Returns pixel coordinates. Allocates.
    pub fn project(
        &self,
        camera_from_world: &Rigid,
        points_world_m: &[[f64; 3]],
    ) -> Result<Vec<[f64; 2]>, TrackError> {
        if points_world_m.is_empty() {
            return Ok(Vec::new());
        }
        let obj: Vector<opencv::core::Point3d> = points_world_m
            .iter()
            .map(|p| opencv::core::Point3d::new(p[0], p[1], p[2]))
            .collect();
        let (rvec, tvec) = camera_from_world.to_rvec_tvec()?;
        let mut img: Vector<opencv::core::Point2d> = Vector::new();
        opencv::calib3d::project_points_def(
            &obj,
            &rvec,
            &tvec,
            &self.k_mat()?,
            &self.d_mat()?,
            &mut img,
        )
        .cv("projecting points")?;
        Ok(img.iter().map(|p| [p.x, p.y]).collect())
    }
}

/// Copies any single-channel `CV_64F` or `CV_32F` Mat (any shape, continuous or not) to a Vec, row by row.
/// Errors name `what` for other types. Allocates.
pub fn mat_to_vec_f64(m: &Mat, what: &str) -> Result<Vec<f64>, TrackError> {
    let mut out = Vec::with_capacity(m.total());
    let typ = m.typ();
    if m.empty() {
        return Ok(out);
    }
    let mut m64 = Mat::default();
    let src: &Mat = if typ == opencv::core::CV_64FC1 {
        m
    } else if typ == opencv::core::CV_32FC1 {
        m.convert_to_def(&mut m64, opencv::core::CV_64F)
            .cv("converting to f64")?;
        &m64
    } else {
        return Err(TrackError::Calibration {
            detail: format!(
                "{what}: unexpected OpenCV matrix type {typ} (expected CV_64FC1 or CV_32FC1)"
            ),
        });
    };
    for r in 0..src.rows() {
        out.extend_from_slice(src.at_row::<f64>(r).cv(what)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Rigid {
        let r = nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        Rigid::from_parts(r.matrix(), &Vector3::new(0.01, -0.2, 0.35))
    }

    #[test]
    fn inverse_and_compose_round_trip() {
        let a = sample();
        let p = [0.05, 0.02, -0.1];
        let q = a.inverse().apply(a.apply(p));
        for i in 0..3 {
            assert!((q[i] - p[i]).abs() < 1e-12);
        }
        let id = a.compose(&a.inverse());
        assert!(id.rotation_angle_to(&Rigid::IDENTITY) < 1e-9);
        assert!(id.t().norm() < 1e-12);
    }

    #[test]
    fn rodrigues_round_trip_through_opencv() {
        let a = sample();
        let (rv, tv) = a.to_rvec_tvec().unwrap();
        let b = Rigid::from_cv(&rv, &tv).unwrap();
        assert!(a.rotation_angle_to(&b) < 1e-9);
        assert!((a.t() - b.t()).norm() < 1e-12);
    }

    #[test]
    fn validate_rejects_non_rotations() {
        sample().validate("x").unwrap();
        let mut r = sample();
        r.rotation[0][0] += 0.01;
        let e = r.validate("registration").unwrap_err().to_string();
        assert!(
            e.contains("registration.rotation") && e.contains("orthonormal"),
            "{e}"
        );
        let mut m = Rigid::IDENTITY;
        m.rotation[2][2] = -1.0;
        assert!(m.validate("m").is_err(), "a reflection is not a rotation");
        let mut n = Rigid::IDENTITY;
        n.translation_m[1] = f64::NAN;
        assert!(n.validate("n").unwrap_err().to_string().contains("finite"));
    }

    #[test]
    fn projection_of_the_optical_axis_is_the_principal_point() {
        let cam = CameraModel::new(1400.0, 1400.0, 955.0, 545.0, [0.05, -0.1, 0.0, 0.0, 0.0]);
        let px = cam
            .project(&Rigid::IDENTITY, &[[0.0, 0.0, 0.3], [0.03, 0.0, 0.3]])
            .unwrap();
        assert!((px[0][0] - 955.0).abs() < 1e-9 && (px[0][1] - 545.0).abs() < 1e-9);
        // x = fx * (X/Z) * (1 + k1 r^2 + k2 r^4) + cx with r = 0.1
        let r2: f64 = 0.01;
        let want = 1400.0 * 0.1 * (1.0 + 0.05 * r2 - 0.1 * r2 * r2) + 955.0;
        assert!((px[1][0] - want).abs() < 1e-9, "{} vs {want}", px[1][0]);
    }

    #[test]
    fn camera_validation_names_the_field() {
        let cam = CameraModel::new(1400.0, 1400.0, 955.0, 545.0, [0.0; 5]);
        cam.validate("left", 1920, 1080).unwrap();
        let bad = CameraModel::new(-1.0, 1400.0, 955.0, 545.0, [0.0; 5]);
        let e = bad.validate("left", 1920, 1080).unwrap_err().to_string();
        assert!(
            e.contains("left.camera_matrix") && e.contains("fx > 0"),
            "{e}"
        );
        let off = CameraModel::new(1400.0, 1400.0, 2955.0, 545.0, [0.0; 5]);
        assert!(
            off.validate("right", 1920, 1080)
                .unwrap_err()
                .to_string()
                .contains("principal point")
        );
    }
}
