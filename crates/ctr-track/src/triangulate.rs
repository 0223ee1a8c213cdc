//! Triangulation of one marker seen by both cameras, with its reprojection residual.
//!
//! The two distorted centroids are undistorted to normalised coordinates (`undistortPoints`), triangulated with
//! `triangulatePoints` (projection matrices `[I | 0]` and `[R | t]` of the left-camera frame), and the 3D point is
//! reprojected into both images with `projectPoints` (distortion applied). The residual is the RMS over the four
//! pixel coordinates; it is also expressed in metres at the point's depth (`residual_px * Z / f`, averaged over
//! both cameras), which is the datagram's quality field. The epipolar distance is the distance of each undistorted
//! centroid from the epipolar line of the other (`E = [t]x R` in normalised coordinates, scaled by the camera's
//! focal length to pixels), the mean of the two: a pair of centroids `d` pixels apart across the epipolar lines
//! has an epipolar distance of about `d` pixels, while its RMS residual over the four coordinates is only about
//! `d / (2 sqrt 2)`.

use crate::calibration::StereoCalibration;
use crate::error::{CvContext, TrackError};
use crate::geometry::{CameraModel, Rigid, mat_to_vec_f64};
use opencv::calib3d;
use opencv::core::{Mat, Point2d, Point3d, Vector};

/// A triangulated marker position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangulation {
    /// Position in the left-camera frame, metres.
    pub position_m: [f64; 3],
    /// RMS reprojection residual over both images, pixels.
    pub residual_px: f64,
    /// The residual expressed at the point's depth, metres.
    pub residual_m: f64,
    /// Mean distance of the two undistorted centroids from each other's epipolar line, pixels.
    pub epipolar_px: f64,
    /// Reprojection of the point into the left and right images, pixels.
    pub reprojected_px: [[f64; 2]; 2],
}

/// Why two centroids could not be triangulated.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum TriangulationFailure {
    /// The homogeneous solution is at infinity (parallel rays).
    AtInfinity,
    /// The point lies behind one of the cameras (depth in metres in the left and right camera frames).
    BehindCamera {
        /// Depth in the left camera frame, metres.
        left_z_m: f64,
        /// Depth in the right camera frame, metres.
        right_z_m: f64,
    },
}

/// The calibrated pair in the form triangulation needs, built once from a [`StereoCalibration`].
#[derive(Debug)]
pub struct StereoRig {
    left: CameraModel,
    right: CameraModel,
    right_from_left: Rigid,
    k: [Mat; 2],
    d: [Mat; 2],
    p: [Mat; 2],
    rt: [(Mat, Mat); 2],
    size: (u32, u32),
    /// The essential matrix `[t]x R` of `right_from_left` (normalised coordinates).
    essential: nalgebra::Matrix3<f64>,
}

impl StereoRig {
    /// Builds the rig. Errors: an invalid calibration, OpenCV failures.
    pub fn new(cal: &StereoCalibration) -> Result<Self, TrackError> {
        cal.validate("<calibration>")?;
        let r = &cal.right_from_left;
        let p0 = Mat::from_slice_2d(&[
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ])
        .cv("building a projection matrix")?;
        let rows: Vec<[f64; 4]> = (0..3)
            .map(|i| {
                [
                    r.rotation[i][0],
                    r.rotation[i][1],
                    r.rotation[i][2],
                    r.translation_m[i],
                ]
            })
            .collect();
        let p1 = Mat::from_slice_2d(&rows).cv("building a projection matrix")?;
        Ok(StereoRig {
            left: cal.left,
            right: cal.right,
            right_from_left: *r,
            k: [cal.left.k_mat()?, cal.right.k_mat()?],
            d: [cal.left.d_mat()?, cal.right.d_mat()?],
            p: [p0, p1],
            rt: [Rigid::IDENTITY.to_rvec_tvec()?, r.to_rvec_tvec()?],
            size: (cal.image_width_px, cal.image_height_px),
            essential: r.t().cross_matrix() * r.r(),
        })
    }

    /// Image size the rig was calibrated for (width, height), pixels.
    pub fn image_size(&self) -> (u32, u32) {
        self.size
    }

    /// The left camera model.
    pub fn left(&self) -> &CameraModel {
        &self.left
    }

    /// The right camera model.
    pub fn right(&self) -> &CameraModel {
        &self.right
    }

    /// Pose of the right camera relative to the left.
    pub fn right_from_left(&self) -> &Rigid {
        &self.right_from_left
    }

    /// Projects left-camera-frame points into image `cam` (0 left, 1 right), distortion applied. Allocates.
    pub fn project(&self, cam: usize, points_m: &[[f64; 3]]) -> Result<Vec<[f64; 2]>, TrackError> {
        let obj: Vector<Point3d> = points_m
            .iter()
            .map(|p| Point3d::new(p[0], p[1], p[2]))
            .collect();
        let mut img: Vector<Point2d> = Vector::new();
        let (rv, tv) = &self.rt[cam];
        calib3d::project_points_def(&obj, rv, tv, &self.k[cam], &self.d[cam], &mut img)
            .cv("reprojecting the marker")?;
        Ok(img.iter().map(|p| [p.x, p.y]).collect())
    }

    /// Triangulates one pair of distorted pixel centroids. Returns the position in the left-camera frame and
    /// its residual, or why it failed geometrically. Errors: OpenCV failures. Allocates a few small Mats.
    pub fn triangulate(
        &self,
        left_px: [f64; 2],
        right_px: [f64; 2],
    ) -> Result<Result<Triangulation, TriangulationFailure>, TrackError> {
        let norm = [self.normalise(0, left_px)?, self.normalise(1, right_px)?];
        let Some(x) = self.point_normalised(norm)? else {
            return Ok(Err(TriangulationFailure::AtInfinity));
        };
        let epipolar_px = self.epipolar_px(norm);
        let xr = self.right_from_left.apply(x);
        if x[2] <= 0.0 || xr[2] <= 0.0 {
            return Ok(Err(TriangulationFailure::BehindCamera {
                left_z_m: x[2],
                right_z_m: xr[2],
            }));
        }
        let rl = self.project(0, &[x])?[0];
        let rr = self.project(1, &[x])?[0];
        let sq = (rl[0] - left_px[0]).powi(2)
            + (rl[1] - left_px[1]).powi(2)
            + (rr[0] - right_px[0]).powi(2)
            + (rr[1] - right_px[1]).powi(2);
        let residual_px = (sq / 4.0).sqrt();
        let m_per_px = 0.5 * (x[2] / self.left.fx() + xr[2] / self.right.fx());
        Ok(Ok(Triangulation {
            position_m: x,
            residual_px,
            residual_m: residual_px * m_per_px,
            epipolar_px,
            reprojected_px: [rl, rr],
        }))
    }

    /// Undistorted normalised coordinates of a distorted pixel of camera `cam`.
    fn normalise(&self, cam: usize, px: [f64; 2]) -> Result<[f64; 2], TrackError> {
        let src: Vector<Point2d> = Vector::from_iter([Point2d::new(px[0], px[1])]);
        let mut dst: Vector<Point2d> = Vector::new();
        calib3d::undistort_points_def(&src, &mut dst, &self.k[cam], &self.d[cam])
            .cv("undistorting a centroid")?;
        let q = dst.get(0).cv("reading an undistorted centroid")?;
        Ok([q.x, q.y])
    }

    /// The epipolar distance of a pair of normalised points, pixels (see the module documentation).
    fn epipolar_px(&self, norm: [[f64; 2]; 2]) -> f64 {
        let e = &self.essential;
        let l = nalgebra::Vector3::new(norm[0][0], norm[0][1], 1.0);
        let q = nalgebra::Vector3::new(norm[1][0], norm[1][1], 1.0);
        let line_r = e * l;
        let line_l = e.transpose() * q;
        let algebraic = q.dot(&line_r).abs();
        let f = |m: &CameraModel| 0.5 * (m.fx() + m.fy());
        let dr = algebraic / line_r[0].hypot(line_r[1]) * f(&self.right);
        let dl = algebraic / line_l[0].hypot(line_l[1]) * f(&self.left);
        let d = 0.5 * (dl + dr);
        if d.is_finite() { d } else { f64::INFINITY }
    }

    /// Undistorts and triangulates (no checks, no residual); `None` at infinity.
    fn point(&self, left_px: [f64; 2], right_px: [f64; 2]) -> Result<Option<[f64; 3]>, TrackError> {
        self.point_normalised([self.normalise(0, left_px)?, self.normalise(1, right_px)?])
    }

    /// Triangulates normalised coordinates; `None` at infinity.
    fn point_normalised(&self, norm: [[f64; 2]; 2]) -> Result<Option<[f64; 3]>, TrackError> {
        let a =
            Mat::from_slice_2d(&[[norm[0][0]], [norm[0][1]]]).cv("building triangulation input")?;
        let b =
            Mat::from_slice_2d(&[[norm[1][0]], [norm[1][1]]]).cv("building triangulation input")?;
        let mut x4 = Mat::default();
        calib3d::triangulate_points(&self.p[0], &self.p[1], &a, &b, &mut x4).cv("triangulating")?;
        let h = mat_to_vec_f64(&x4, "triangulated point")?;
        if h.len() != 4 || h[3].abs() < 1e-12 || h.iter().any(|v| !v.is_finite()) {
            return Ok(None);
        }
        Ok(Some([h[0] / h[3], h[1] / h[3], h[2] / h[3]]))
    }

    /// Position covariance (left-camera frame, m^2) for independent centroid noise of `sigma_px` on each of the
    /// four pixel coordinates: `sigma^2 J J^T` with the Jacobian of the triangulation by central differences
    /// (+-0.25 px). `None` when a perturbed pair does not triangulate. Allocates small Mats.
    pub fn covariance(
        &self,
        left_px: [f64; 2],
        right_px: [f64; 2],
        sigma_px: f64,
    ) -> Result<Option<[[f64; 3]; 3]>, TrackError> {
        self.covariance_per_camera(left_px, right_px, [sigma_px, sigma_px])
    }

    /// As [`StereoRig::covariance`] with a separate centroid sigma per camera (`[left, right]`, pixels), e.g.
    /// from [`crate::detect::MarkerDetection::centroid_sigma_px`].
    pub fn covariance_per_camera(
        &self,
        left_px: [f64; 2],
        right_px: [f64; 2],
        sigma_px: [f64; 2],
    ) -> Result<Option<[[f64; 3]; 3]>, TrackError> {
        const H: f64 = 0.25;
        let mut c = [[0.0; 3]; 3];
        for k in 0..4 {
            let shifted = |d: f64| {
                let (mut l, mut r) = (left_px, right_px);
                if k < 2 {
                    l[k] += d;
                } else {
                    r[k - 2] += d;
                }
                (l, r)
            };
            let (lp, rp) = shifted(H);
            let (lm, rm) = shifted(-H);
            let (Some(p), Some(m)) = (self.point(lp, rp)?, self.point(lm, rm)?) else {
                return Ok(None);
            };
            let j = [0, 1, 2].map(|i| (p[i] - m[i]) / (2.0 * H));
            for a in 0..3 {
                for b in 0..3 {
                    let s = sigma_px[k / 2];
                    c[a][b] += s * s * j[a] * j[b];
                }
            }
        }
        Ok(Some(c))
    }

    /// Metres per pixel at a left-camera-frame point (mean of both cameras' `Z / f`).
    pub fn metres_per_pixel(&self, p_m: [f64; 3]) -> f64 {
        let pr = self.right_from_left.apply(p_m);
        0.5 * (p_m[2] / self.left.fx() + pr[2] / self.right.fx())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cal() -> StereoCalibration {
        let rot = nalgebra::Rotation3::from_euler_angles(0.0, -0.15, 0.0);
        StereoCalibration {
            format_version: 1,
            image_width_px: 1920,
            image_height_px: 1080,
            rms_reprojection_px: 0.1,
            left_rms_px: 0.1,
            right_rms_px: 0.1,
            views: 10,
            pattern: "test".into(),
            per_view_rms_px: vec![],
            left: CameraModel::new(
                1380.0,
                1380.0,
                962.0,
                538.0,
                [0.06, -0.12, 0.0005, -0.0003, 0.0],
            ),
            right: CameraModel::new(
                1372.0,
                1375.0,
                955.0,
                545.0,
                [0.05, -0.1, -0.0002, 0.0004, 0.0],
            ),
            right_from_left: Rigid::from_parts(
                rot.matrix(),
                &nalgebra::Vector3::new(-0.08, 0.002, 0.012),
            ),
        }
    }

    #[test]
    fn exact_projections_triangulate_exactly() {
        let rig = StereoRig::new(&cal()).unwrap();
        for p in [[0.0, 0.0, 0.28], [0.05, -0.03, 0.26], [-0.06, 0.04, 0.3]] {
            let l = rig.project(0, &[p]).unwrap()[0];
            let r = rig.project(1, &[p]).unwrap()[0];
            let t = rig.triangulate(l, r).unwrap().unwrap();
            let e = (0..3)
                .map(|i| (t.position_m[i] - p[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(e < 1e-7, "error {e} m at {p:?}");
            assert!(t.residual_px < 1e-5, "{}", t.residual_px);
        }
    }

    #[test]
    fn inconsistent_centroids_give_a_large_residual() {
        let rig = StereoRig::new(&cal()).unwrap();
        let p = [0.01, 0.01, 0.28];
        let l = rig.project(0, &[p]).unwrap()[0];
        let mut r = rig.project(1, &[p]).unwrap()[0];
        r[1] += 12.0; // 12 px off the epipolar line
        let t = rig.triangulate(l, r).unwrap().unwrap();
        assert!(
            t.residual_px > 4.0 && t.residual_px < 8.0,
            "{}",
            t.residual_px
        );
        assert!(
            (t.epipolar_px - 12.0).abs() < 1.5,
            "the epipolar distance is the misalignment in pixels: {}",
            t.epipolar_px
        );
        let exact = rig
            .triangulate(l, rig.project(1, &[p]).unwrap()[0])
            .unwrap()
            .unwrap();
        assert!(exact.epipolar_px < 1e-6, "{}", exact.epipolar_px);
        let mpp = rig.metres_per_pixel(t.position_m);
        assert!((t.residual_m - t.residual_px * mpp).abs() < 1e-12);
        assert!((mpp - 0.28 / 1380.0).abs() < 2e-5, "{mpp}");
    }

    #[test]
    fn covariance_is_symmetric_depth_dominated_and_scales_with_sigma_squared() {
        let rig = StereoRig::new(&cal()).unwrap();
        let p = [0.01, -0.02, 0.28];
        let l = rig.project(0, &[p]).unwrap()[0];
        let r = rig.project(1, &[p]).unwrap()[0];
        let c = rig.covariance(l, r, 0.1).unwrap().unwrap();
        for a in 0..3 {
            assert!(c[a][a] > 0.0);
            for b in 0..3 {
                assert!((c[a][b] - c[b][a]).abs() < 1e-18);
                assert!(c[a][b].abs() <= (c[a][a] * c[b][b]).sqrt() * (1.0 + 1e-9));
            }
        }
        assert!(
            c[2][2] > c[0][0] && c[2][2] > c[1][1],
            "depth is the least certain: {c:?}"
        );
        // Lateral sigma is about sigma_px * Z / f / sqrt(2) (two cameras); depth about Z / B times more.
        let lateral = c[1][1].sqrt();
        assert!(
            (lateral / (0.1 * 0.28 / 1380.0) - 0.71).abs() < 0.2,
            "{lateral}"
        );
        let c2 = rig.covariance(l, r, 0.2).unwrap().unwrap();
        assert!((c2[2][2] / c[2][2] - 4.0).abs() < 1e-9);
    }

    #[test]
    fn points_behind_the_cameras_are_reported() {
        let rig = StereoRig::new(&cal()).unwrap();
        // Rays that diverge: the left ray goes right of the right camera's ray.
        let res = rig.triangulate([200.0, 540.0], [1800.0, 540.0]).unwrap();
        assert!(
            matches!(res, Err(TriangulationFailure::BehindCamera { .. })),
            "{res:?}"
        );
    }
}
