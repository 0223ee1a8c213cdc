//! Synthetic stereo scenes rendered with OpenCV from known cameras: the tests' ground truth and the
//! `ctr-track synth` demo data.
//!
//! World frame = robot base frame (metres): the robot inserts along +z, its tip moves 100-250 mm from the base.
//! [`paper_rig`] places two 1080p webcams like the paper's: about 0.28 m from the workspace (0.2 mm per pixel),
//! 80 mm apart along the insertion axis, toed in towards the workspace centre, with realistic intrinsics and lens
//! distortion. Everything is projected with `projectPoints` (distortion included):
//!
//! * a spherical marker is drawn as its exact silhouette (the projected circle of tangency of the viewing cone),
//!   anti-aliased by 8x supersampling (`fillPoly`, `resize` with `INTER_AREA`, `blendLinear`), with a shading
//!   spot and a specular highlight; the robot's tube is drawn as a grey polyline ending at the marker;
//! * calibration boards (circle grids or checkerboards) are drawn as projected polygons;
//! * then `GaussianBlur` (optics) and Gaussian noise from OpenCV's seeded `RNG` (sensor).
//!
//! Partial occlusion and distracting blobs are drawn in image space per camera.

use crate::calibration::pattern_points;
use crate::config::{CalibrationConfig, PatternKind};
use crate::error::{CvContext, TrackError};
use crate::geometry::{CameraModel, Rigid};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use opencv::core::{self, Mat, Point, Point2d, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A camera of a synthetic scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthCamera {
    /// Intrinsics and distortion.
    pub model: CameraModel,
    /// Pose: `p_camera = camera_from_world * p_world`.
    pub camera_from_world: Rigid,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl SynthCamera {
    /// Projects world points (metres) to pixels with distortion. Allocates.
    pub fn project(&self, points_world_m: &[[f64; 3]]) -> Result<Vec<[f64; 2]>, TrackError> {
        self.model.project(&self.camera_from_world, points_world_m)
    }

    /// Distance from the camera centre to a world point, metres.
    pub fn distance_to(&self, p_world_m: [f64; 3]) -> f64 {
        Vector3::from(self.camera_from_world.apply(p_world_m)).norm()
    }
}

/// A stereo pair of synthetic cameras (left is the tracker's camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthRig {
    /// Left camera.
    pub left: SynthCamera,
    /// Right camera.
    pub right: SynthCamera,
}

impl SynthRig {
    /// The true extrinsics `right_from_left`.
    pub fn right_from_left(&self) -> Rigid {
        self.right
            .camera_from_world
            .compose(&self.left.camera_from_world.inverse())
    }

    /// The true registration `base_from_camera` (world = robot base; camera = left camera).
    pub fn base_from_camera(&self) -> Rigid {
        self.left.camera_from_world.inverse()
    }

    /// The camera by side (0 left, 1 right).
    pub fn camera(&self, side: usize) -> &SynthCamera {
        if side == 0 { &self.left } else { &self.right }
    }
}

/// Centre of the paper-like workspace in the robot base frame, metres.
pub const WORKSPACE_CENTRE_M: [f64; 3] = [0.0, 0.0, 0.175];

fn look_at(
    eye: Vector3<f64>,
    target: Vector3<f64>,
    image_x_world: Vector3<f64>,
    roll_rad: f64,
) -> Rigid {
    let z = (target - eye).normalize();
    let x0 = (image_x_world - z * image_x_world.dot(&z)).normalize();
    let x = Rotation3::from_axis_angle(&Unit::new_normalize(z), roll_rad) * x0;
    let y = z.cross(&x);
    // Rows are the camera axes in world coordinates: R = camera_from_world rotation.
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    Rigid::from_parts(&r, &(-(r * eye)))
}

/// Two 1080p webcams like the paper's: 0.275 m in front of the insertion axis (about 0.2 mm per pixel at the
/// workspace), `baseline_m` apart along the axis, toed in towards [`WORKSPACE_CENTRE_M`]; image x runs along the
/// insertion axis (+z of the base), image y along +x of the base.
pub fn paper_rig(baseline_m: f64) -> SynthRig {
    let w = Vector3::from(WORKSPACE_CENTRE_M);
    let ax = Vector3::new(0.0, 0.0, 1.0);
    let back = Vector3::new(0.0, -0.275, 0.0);
    let left_eye = w + back - ax * (baseline_m / 2.0);
    let right_eye = w + back + ax * (baseline_m / 2.0);
    SynthRig {
        left: SynthCamera {
            model: CameraModel::new(
                1380.0,
                1381.5,
                962.5,
                538.2,
                [0.06, -0.14, 0.0008, -0.0005, 0.0],
            ),
            camera_from_world: look_at(left_eye, w, ax, 0.004),
            width: 1920,
            height: 1080,
        },
        right: SynthCamera {
            model: CameraModel::new(
                1372.0,
                1374.0,
                951.7,
                546.9,
                [0.05, -0.11, -0.0004, 0.0006, 0.0],
            ),
            camera_from_world: look_at(right_eye, w, ax, -0.006),
            width: 1920,
            height: 1080,
        },
    }
}

/// Image degradation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Imaging {
    /// Gaussian blur sigma, pixels (0 = none).
    pub blur_sigma_px: f64,
    /// Gaussian noise sigma, 8-bit grey levels (0 = none).
    pub noise_sigma: f64,
    /// Seed of OpenCV's noise generator.
    pub seed: u64,
    /// Lighting: per-channel gain (B, G, R) applied to the whole scene before blur and noise, e.g.
    /// `[0.8, 1.0, 1.25]` for a warm (tungsten) cast; `[1, 1, 1]` = none.
    pub colour_gain_bgr: [f64; 3],
    /// Linear motion blur: the length of the smear, pixels (0 = none).
    pub motion_blur_px: f64,
    /// Direction of the motion blur, degrees from the image x axis.
    pub motion_blur_angle_deg: f64,
}

impl Default for Imaging {
    fn default() -> Self {
        Imaging {
            blur_sigma_px: 1.0,
            noise_sigma: 3.0,
            seed: 1,
            colour_gain_bgr: [1.0; 3],
            motion_blur_px: 0.0,
            motion_blur_angle_deg: 0.0,
        }
    }
}

/// A sphere in the world (the marker or a distracting bead).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Centre, world metres.
    pub centre_m: [f64; 3],
    /// Radius, metres.
    pub radius_m: f64,
    /// Colour, BGR 0..=255.
    pub bgr: [f64; 3],
}

/// A filled shape drawn in one camera's image (distractor or occluder), pixels.
#[derive(Debug, Clone, PartialEq)]
pub enum ImageShape {
    /// A filled rotated ellipse.
    Ellipse {
        /// Centre, pixels.
        centre_px: [f64; 2],
        /// Semi-axes, pixels.
        axes_px: [f64; 2],
        /// Rotation, degrees.
        angle_deg: f64,
        /// BGR colour.
        bgr: [f64; 3],
    },
    /// A filled polygon.
    Polygon {
        /// Vertices, pixels.
        points_px: Vec<[f64; 2]>,
        /// BGR colour.
        bgr: [f64; 3],
    },
}

/// A synthetic tracking scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The tip marker.
    pub marker: Sphere,
    /// Other spheres (drawn too; e.g. a second bead of the same colour).
    pub extra_spheres: Vec<Sphere>,
    /// The robot's tube backbone, world points from the base to the marker (drawn as a grey polyline).
    pub tube_m: Vec<[f64; 3]>,
    /// Tube diameter, metres.
    pub tube_diameter_m: f64,
    /// Shapes drawn after the spheres in the left (index 0) and right (index 1) images.
    pub overlays: [Vec<ImageShape>; 2],
    /// Image degradation.
    pub imaging: Imaging,
}

/// The paper's marker colour (a saturated red), BGR.
pub const MARKER_BGR: [f64; 3] = [35.0, 40.0, 210.0];

impl Scene {
    /// A red 4 mm marker at `tip_m` on a straight tube from the base origin, no extras.
    pub fn marker_at(tip_m: [f64; 3], imaging: Imaging) -> Scene {
        Scene {
            marker: Sphere {
                centre_m: tip_m,
                radius_m: 0.002,
                bgr: MARKER_BGR,
            },
            extra_spheres: Vec::new(),
            tube_m: vec![[0.0, 0.0, 0.08], tip_m],
            tube_diameter_m: 0.0012,
            overlays: [Vec::new(), Vec::new()],
            imaging,
        }
    }
}

fn bgr(c: [f64; 3]) -> Scalar {
    Scalar::new(c[0], c[1], c[2], 0.0)
}

const SHIFT: i32 = 8;

fn fixed(p: [f64; 2]) -> Point {
    let s = f64::from(1 << SHIFT);
    Point::new((p[0] * s).round() as i32, (p[1] * s).round() as i32)
}

/// Fills a polygon with exact-ish anti-aliasing: rasterised at 8x (2x for large shapes) in a region around it,
/// area-averaged down (`INTER_AREA`) to a coverage mask, and blended (`blendLinear`). OpenCV's own `LINE_AA` fill
/// places near-horizontal edges only to whole pixels, which would bias sub-pixel measurements.
fn fill_polygon(img: &mut Mat, pts: &[[f64; 2]], colour: Scalar) -> Result<(), TrackError> {
    if pts.len() < 3 || pts.iter().flatten().any(|v| !v.is_finite()) {
        return Ok(());
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in pts {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let clamp = |v: f64, hi: i32| (v as i64).clamp(0, i64::from(hi)) as i32;
    let (rx0, ry0) = (
        clamp(x0.floor() - 1.0, img.cols()),
        clamp(y0.floor() - 1.0, img.rows()),
    );
    let (rx1, ry1) = (
        clamp(x1.ceil() + 2.0, img.cols()),
        clamp(y1.ceil() + 2.0, img.rows()),
    );
    let (rw, rh) = (rx1 - rx0, ry1 - ry0);
    if rw <= 0 || rh <= 0 {
        return Ok(());
    }
    let ss = if i64::from(rw) * i64::from(rh) < 250_000 {
        8
    } else {
        2
    };
    let mut hi = Mat::new_rows_cols_with_default(rh * ss, rw * ss, core::CV_8UC1, Scalar::all(0.0))
        .cv("allocating a supersampled mask")?;
    // Low-res pixel k covers [k - 0.5, k + 0.5]; its ss sub-pixels have centres (m + 0.5) / ss - 0.5.
    let sub = f64::from(1 << SHIFT);
    let poly: Vector<Point> = pts
        .iter()
        .map(|p| {
            let x = ((p[0] - f64::from(rx0) + 0.5) * f64::from(ss) - 0.5) * sub;
            let y = ((p[1] - f64::from(ry0) + 0.5) * f64::from(ss) - 0.5) * sub;
            Point::new(x.round() as i32, y.round() as i32)
        })
        .collect();
    let mut polys: Vector<Vector<Point>> = Vector::new();
    polys.push(poly);
    imgproc::fill_poly(
        &mut hi,
        &polys,
        Scalar::all(255.0),
        imgproc::LINE_8,
        SHIFT,
        Point::new(0, 0),
    )
    .cv("drawing a polygon")?;
    let mut lo = Mat::default();
    imgproc::resize(
        &hi,
        &mut lo,
        Size::new(rw, rh),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .cv("area-averaging a mask")?;
    let mut alpha = Mat::default();
    lo.convert_to(&mut alpha, core::CV_32F, 1.0 / 255.0, 0.0)
        .cv("scaling a mask")?;
    let mut beta = Mat::default();
    lo.convert_to(&mut beta, core::CV_32F, -1.0 / 255.0, 1.0)
        .cv("scaling a mask")?;
    let rect = core::Rect::new(rx0, ry0, rw, rh);
    let solid =
        Mat::new_rows_cols_with_default(rh, rw, core::CV_8UC3, colour).cv("allocating a fill")?;
    let under = Mat::roi(img, rect)
        .cv("cutting a region")?
        .try_clone()
        .cv("copying a region")?;
    let mut out = Mat::default();
    imgproc::blend_linear(&solid, &under, &alpha, &beta, &mut out).cv("blending a polygon")?;
    let mut dst = Mat::roi_mut(img, rect).cv("cutting a region")?;
    out.copy_to(&mut dst).cv("writing a region")
}

/// Projects camera-frame points (metres) into the camera's image with distortion.
fn project_camera_frame(
    model: &CameraModel,
    pts: &[[f64; 3]],
) -> Result<Vec<[f64; 2]>, TrackError> {
    model.project(&Rigid::IDENTITY, pts)
}

/// Silhouette of a sphere (camera frame centre `c`, radius `r`): the circle of tangency of the viewing cone,
/// sampled at `n` points, projected. Returns None when the camera is inside or the sphere is behind it.
fn sphere_outline(
    model: &CameraModel,
    c: Vector3<f64>,
    r: f64,
    n: usize,
) -> Result<Option<Vec<[f64; 2]>>, TrackError> {
    let d = c.norm();
    if d <= r * 1.01 || c[2] <= r {
        return Ok(None);
    }
    let centre = c * (1.0 - r * r / (d * d));
    let rho = r * (1.0 - r * r / (d * d)).sqrt();
    let axis = c / d;
    let helper = if axis[0].abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = axis.cross(&helper).normalize();
    let v = axis.cross(&u);
    let pts: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            let p = centre + rho * (a.cos() * u + a.sin() * v);
            [p[0], p[1], p[2]]
        })
        .collect();
    Ok(Some(project_camera_frame(model, &pts)?))
}

fn draw_sphere(img: &mut Mat, cam: &SynthCamera, s: &Sphere) -> Result<(), TrackError> {
    let c = Vector3::from(cam.camera_from_world.apply(s.centre_m));
    let Some(outline) = sphere_outline(&cam.model, c, s.radius_m, 120)? else {
        return Ok(());
    };
    fill_polygon(img, &outline, bgr(s.bgr))?;
    // Diffuse shading: a lighter disc towards the light (up-left), then a small specular highlight.
    let light = Vector3::new(-0.5, -0.6, -0.6).normalize();
    let spot_c = c + light * (s.radius_m * 0.45);
    let lighter = [
        s.bgr[0] + 50.0,
        s.bgr[1] + 50.0,
        (s.bgr[2] + 40.0).min(255.0),
    ];
    if let Some(spot) = sphere_outline(&cam.model, spot_c, s.radius_m * 0.45, 60)? {
        fill_polygon(img, &spot, bgr(lighter))?;
    }
    let hi_c = c + light * (s.radius_m * 0.8);
    if let Some(hi) = sphere_outline(&cam.model, hi_c, s.radius_m * 0.12, 24)? {
        fill_polygon(img, &hi, Scalar::all(250.0))?;
    }
    Ok(())
}

fn draw_shape(img: &mut Mat, shape: &ImageShape) -> Result<(), TrackError> {
    match shape {
        ImageShape::Ellipse {
            centre_px,
            axes_px,
            angle_deg,
            bgr: c,
        } => {
            let mut pts: Vector<Point2d> = Vector::new();
            imgproc::ellipse_2_poly_f64(
                Point2d::new(centre_px[0], centre_px[1]),
                core::Size2d::new(axes_px[0], axes_px[1]),
                angle_deg.round() as i32,
                0,
                360,
                3,
                &mut pts,
            )
            .cv("sampling an ellipse")?;
            let v: Vec<[f64; 2]> = pts.iter().map(|p| [p.x, p.y]).collect();
            fill_polygon(img, &v, bgr(*c))
        }
        ImageShape::Polygon { points_px, bgr: c } => fill_polygon(img, points_px, bgr(*c)),
    }
}

/// A background: vertical grey gradient with a few soft darker patches (a lab bench), seeded. Drawn at 1/8
/// resolution, softened and scaled up (smooth and cheap).
fn background(width: u32, height: u32, seed: u64) -> Result<Mat, TrackError> {
    let (w, h) = ((width as i32 / 8).max(2), (height as i32 / 8).max(2));
    let mut img = Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, Scalar::all(0.0))
        .cv("allocating an image")?;
    let bands = 12;
    for b in 0..bands {
        let y0 = h * b / bands;
        let y1 = h * (b + 1) / bands;
        let g = 150.0 - 30.0 * f64::from(b) / f64::from(bands);
        imgproc::rectangle(
            &mut img,
            core::Rect::new(0, y0, w, (y1 - y0).max(1)),
            Scalar::new(g + 6.0, g + 3.0, g, 0.0),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )
        .cv("drawing the background")?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    for _ in 0..6 {
        let c = [
            rng.random_range(0.0..f64::from(w)),
            rng.random_range(0.0..f64::from(h)),
        ];
        let ax = [rng.random_range(8.0..32.0), rng.random_range(5.0..20.0)];
        let g = rng.random_range(90.0..130.0);
        draw_shape(
            &mut img,
            &ImageShape::Ellipse {
                centre_px: c,
                axes_px: ax,
                angle_deg: rng.random_range(0.0..180.0),
                bgr: [g + 10.0, g + 5.0, g],
            },
        )?;
    }
    let mut soft = Mat::default();
    imgproc::gaussian_blur_def(&img, &mut soft, Size::new(0, 0), 3.0)
        .cv("softening the background")?;
    let mut full = Mat::default();
    imgproc::resize(
        &soft,
        &mut full,
        Size::new(width as i32, height as i32),
        0.0,
        0.0,
        imgproc::INTER_LINEAR,
    )
    .cv("scaling the background")?;
    Ok(full)
}

/// Lighting gain, motion blur, optical blur and seeded noise (in place).
fn degrade(img: &mut Mat, imaging: &Imaging) -> Result<(), TrackError> {
    if imaging.colour_gain_bgr != [1.0; 3] {
        let g = imaging.colour_gain_bgr;
        let src = img.clone();
        core::multiply(
            &src,
            &Scalar::new(g[0], g[1], g[2], 0.0),
            img,
            1.0,
            core::CV_8UC3,
        )
        .cv("applying the colour cast")?;
    }
    if imaging.motion_blur_px >= 1.0 {
        // A normalised line kernel of the smear's length and direction.
        let len = imaging.motion_blur_px;
        let n = (len.ceil() as i32) | 1;
        let mut k = Mat::new_rows_cols_with_default(n, n, core::CV_32FC1, Scalar::all(0.0))
            .cv("allocating the motion kernel")?;
        let (c, s) = (
            imaging.motion_blur_angle_deg.to_radians().cos(),
            imaging.motion_blur_angle_deg.to_radians().sin(),
        );
        let mid = f64::from(n / 2);
        let samples = (4.0 * len).ceil() as i32;
        for i in 0..=samples {
            let t = (f64::from(i) / f64::from(samples) - 0.5) * (len - 1.0);
            let (x, y) = ((mid + t * c).round() as i32, (mid + t * s).round() as i32);
            *k.at_2d_mut::<f32>(y.clamp(0, n - 1), x.clamp(0, n - 1))
                .cv("filling the motion kernel")? += 1.0;
        }
        let total = core::sum_elems(&k).cv("normalising the motion kernel")?[0];
        let src = k.clone();
        src.convert_to(&mut k, core::CV_32FC1, 1.0 / total, 0.0)
            .cv("normalising the motion kernel")?;
        let src = img.clone();
        imgproc::filter_2d_def(&src, img, -1, &k).cv("motion blur")?;
    }
    if imaging.blur_sigma_px > 0.0 {
        let src = img.clone();
        imgproc::gaussian_blur_def(&src, img, Size::new(0, 0), imaging.blur_sigma_px)
            .cv("blurring")?;
    }
    if imaging.noise_sigma > 0.0 {
        let mut noise = Mat::new_rows_cols_with_default(
            img.rows(),
            img.cols(),
            core::CV_16SC3,
            Scalar::all(0.0),
        )
        .cv("allocating noise")?;
        let mut rng = core::RNG::new(imaging.seed).cv("seeding the noise generator")?;
        rng.fill(
            &mut noise,
            core::RNG_NORMAL,
            &Scalar::all(0.0),
            &Scalar::all(imaging.noise_sigma),
            false,
        )
        .cv("drawing noise")?;
        let src = img.clone();
        core::add(&src, &noise, img, &core::no_array(), core::CV_8UC3).cv("adding noise")?;
    }
    Ok(())
}

/// Renders one camera's image of a tracking scene (`side` 0 = left, 1 = right). Allocates a 8-bit BGR image.
pub fn render_scene(rig: &SynthRig, side: usize, scene: &Scene) -> Result<Mat, TrackError> {
    let cam = rig.camera(side);
    let mut img = background(
        cam.width,
        cam.height,
        scene.imaging.seed.wrapping_add(side as u64),
    )?;
    if scene.tube_m.len() >= 2 {
        let px = cam.project(&scene.tube_m)?;
        let mid = scene.tube_m[scene.tube_m.len() - 1];
        let width_px = (scene.tube_diameter_m * cam.model.fx() / cam.distance_to(mid)).max(1.0);
        let pts: Vector<Point> = px.iter().map(|p| fixed(*p)).collect();
        let mut lines: Vector<Vector<Point>> = Vector::new();
        lines.push(pts);
        imgproc::polylines(
            &mut img,
            &lines,
            false,
            Scalar::new(185.0, 185.0, 180.0, 0.0),
            width_px.round() as i32,
            imgproc::LINE_AA,
            SHIFT,
        )
        .cv("drawing the tube")?;
    }
    // Far spheres first.
    let mut spheres: Vec<&Sphere> = std::iter::once(&scene.marker)
        .chain(scene.extra_spheres.iter())
        .collect();
    spheres.sort_by(|a, b| {
        cam.distance_to(b.centre_m)
            .total_cmp(&cam.distance_to(a.centre_m))
    });
    for s in spheres {
        draw_sphere(&mut img, cam, s)?;
    }
    for shape in &scene.overlays[side] {
        draw_shape(&mut img, shape)?;
    }
    let mut im = scene.imaging;
    im.seed = im.seed.wrapping_mul(2).wrapping_add(side as u64);
    degrade(&mut img, &im)?;
    Ok(img)
}

/// The true image centre of the marker in camera `side` (projection of the sphere centre), pixels.
pub fn marker_centre_px(
    rig: &SynthRig,
    side: usize,
    scene: &Scene,
) -> Result<[f64; 2], TrackError> {
    Ok(rig.camera(side).project(&[scene.marker.centre_m])?[0])
}

/// The marker's apparent radius in camera `side`, pixels (approximately `f r / d`).
pub fn marker_radius_px(rig: &SynthRig, side: usize, scene: &Scene) -> f64 {
    let cam = rig.camera(side);
    cam.model.fx() * scene.marker.radius_m / cam.distance_to(scene.marker.centre_m)
}

/// A grey occluder (a tool shaft) covering `fraction` (0..1) of the marker's diameter in camera `side`, entering
/// from direction `angle_rad` (0 = from the right).
pub fn occluder_over_marker(
    rig: &SynthRig,
    side: usize,
    scene: &Scene,
    fraction: f64,
    angle_rad: f64,
) -> Result<ImageShape, TrackError> {
    let c = marker_centre_px(rig, side, scene)?;
    let r = marker_radius_px(rig, side, scene);
    let (dx, dy) = (angle_rad.cos(), angle_rad.sin());
    let (nx, ny) = (-dy, dx);
    // Edge line at distance r - 2 r fraction from the centre, towards (dx, dy); the shaft extends outwards.
    let edge = r - 2.0 * r * fraction;
    let far = 4.0 * r + 40.0;
    let half = 3.0 * r + 20.0;
    let p = |a: f64, b: f64| [c[0] + dx * a + nx * b, c[1] + dy * a + ny * b];
    Ok(ImageShape::Polygon {
        points_px: vec![p(edge, -half), p(far, -half), p(far, half), p(edge, half)],
        bgr: [70.0, 72.0, 75.0],
    })
}

/// Board poses for calibration views: `n` seeded random poses of the pattern around the workspace, tilted by 6 to
/// 32 degrees from the left camera's view, seen at most 50 degrees off its normal by either camera, with every
/// pattern point at least 40 px inside both images. Returns
/// `world_from_board` transforms. Errors: OpenCV failures.
pub fn calibration_poses(
    rig: &SynthRig,
    cfg: &CalibrationConfig,
    n: usize,
    seed: u64,
) -> Result<Vec<Rigid>, TrackError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pts = pattern_points(cfg);
    let (mut cx, mut cy) = (0.0, 0.0);
    for p in &pts {
        cx += p[0] / pts.len() as f64;
        cy += p[1] / pts.len() as f64;
    }
    let world_from_left = rig.left.camera_from_world.inverse();
    let mut poses = Vec::with_capacity(n);
    let mut tries = 0;
    while poses.len() < n && tries < 200 * n {
        tries += 1;
        // Board frame aligned with the left camera (z away from it), tilted and rolled at random.
        let tilt_axis = Unit::new_normalize(Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        ));
        let tilt = Rotation3::from_axis_angle(&tilt_axis, rng.random_range(0.1..0.55));
        let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), rng.random_range(-0.5..0.5));
        let r_cam_board = tilt * roll;
        let centre_cam = Vector3::new(
            rng.random_range(-0.11..0.15),
            rng.random_range(-0.06..0.06),
            rng.random_range(0.23..0.32),
        );
        let t = centre_cam - r_cam_board * Vector3::new(cx, cy, 0.0);
        let left_from_board = Rigid::from_parts(r_cam_board.matrix(), &t);
        let world_from_board = world_from_left.compose(&left_from_board);
        let world: Vec<[f64; 3]> = pts.iter().map(|p| world_from_board.apply(*p)).collect();
        let mut ok = true;
        for side in 0..2 {
            let cam = rig.camera(side);
            // Facing: the board normal (+z) must point away from the camera.
            let n_cam = cam.camera_from_world.r() * world_from_board.r() * Vector3::z();
            let c_cam = cam
                .camera_from_world
                .apply(world_from_board.apply([cx, cy, 0.0]));
            if n_cam.dot(&Vector3::from(c_cam)) <= 0.2 * Vector3::from(c_cam).norm() {
                ok = false;
                break;
            }
            let m = 40.0;
            if cam.project(&world)?.iter().any(|p| {
                p[0] < m
                    || p[1] < m
                    || p[0] > f64::from(cam.width) - m
                    || p[1] > f64::from(cam.height) - m
            }) {
                ok = false;
                break;
            }
        }
        if ok {
            poses.push(world_from_board);
        }
    }
    Ok(poses)
}

/// Radius of the rendered circles of a circle grid, metres.
pub fn circle_radius_m(cfg: &CalibrationConfig) -> f64 {
    match cfg.pattern {
        PatternKind::AsymmetricCircles => 0.4 * cfg.spacing_m,
        _ => 0.3 * cfg.spacing_m,
    }
}

/// Renders the calibration board at `world_from_board` in camera `side`: a white board, black circles or squares.
pub fn render_pattern(
    rig: &SynthRig,
    side: usize,
    cfg: &CalibrationConfig,
    world_from_board: &Rigid,
    imaging: &Imaging,
) -> Result<Mat, TrackError> {
    let cam = rig.camera(side);
    let mut img = background(
        cam.width,
        cam.height,
        imaging.seed.wrapping_add(side as u64),
    )?;
    let to_px = |pts: &[[f64; 3]]| -> Result<Vec<[f64; 2]>, TrackError> {
        let w: Vec<[f64; 3]> = pts.iter().map(|p| world_from_board.apply(*p)).collect();
        cam.project(&w)
    };
    let pts = pattern_points(cfg);
    let s = cfg.spacing_m;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &pts {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let margin = 1.6 * s;
    // The board outline, densely sampled so that distortion bends its edges.
    let mut outline = Vec::new();
    let k = 40;
    for i in 0..k {
        let a = f64::from(i) / f64::from(k);
        outline.push([x0 - margin + a * (x1 - x0 + 2.0 * margin), y0 - margin, 0.0]);
    }
    for i in 0..k {
        let a = f64::from(i) / f64::from(k);
        outline.push([x1 + margin, y0 - margin + a * (y1 - y0 + 2.0 * margin), 0.0]);
    }
    for i in 0..k {
        let a = f64::from(i) / f64::from(k);
        outline.push([x1 + margin - a * (x1 - x0 + 2.0 * margin), y1 + margin, 0.0]);
    }
    for i in 0..k {
        let a = f64::from(i) / f64::from(k);
        outline.push([x0 - margin, y1 + margin - a * (y1 - y0 + 2.0 * margin), 0.0]);
    }
    fill_polygon(&mut img, &to_px(&outline)?, Scalar::all(235.0))?;
    let ink = Scalar::all(25.0);
    match cfg.pattern {
        PatternKind::AsymmetricCircles | PatternKind::SymmetricCircles => {
            let r = circle_radius_m(cfg);
            for p in &pts {
                let circle: Vec<[f64; 3]> = (0..64)
                    .map(|i| {
                        let a = 2.0 * std::f64::consts::PI * f64::from(i) / 64.0;
                        [p[0] + r * a.cos(), p[1] + r * a.sin(), 0.0]
                    })
                    .collect();
                fill_polygon(&mut img, &to_px(&circle)?, ink)?;
            }
        }
        PatternKind::Checkerboard => {
            for i in 0..=cfg.rows as i32 {
                for j in 0..=cfg.columns as i32 {
                    if (i + j) % 2 != 0 {
                        continue;
                    }
                    let (sx, sy) = (f64::from(j - 1) * s, f64::from(i - 1) * s);
                    let sq = [
                        [sx, sy, 0.0],
                        [sx + s, sy, 0.0],
                        [sx + s, sy + s, 0.0],
                        [sx, sy + s, 0.0],
                    ];
                    fill_polygon(&mut img, &to_px(&sq)?, ink)?;
                }
            }
        }
    }
    let mut im = *imaging;
    im.seed = im.seed.wrapping_mul(2).wrapping_add(side as u64);
    degrade(&mut img, &im)?;
    Ok(img)
}

/// A smooth seeded tip path through the workspace (robot base frame, metres): `n` points on a helix-like curve
/// with the tip 100-250 mm from the base and up to 20 mm off the axis, as a robot would move at camera rate.
pub fn tip_path(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let phase: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let turns: f64 = rng.random_range(1.0..2.0);
    (0..n)
        .map(|i| {
            let s = if n > 1 {
                i as f64 / (n - 1) as f64
            } else {
                0.5
            };
            let a = phase + turns * std::f64::consts::TAU * s;
            let r = 0.02 * (0.3 + 0.7 * (std::f64::consts::PI * s).sin());
            [r * a.cos(), r * a.sin(), 0.1 + 0.15 * s]
        })
        .collect()
}

/// A tip path sampled at a camera rate: `n` points `1 / fps` apart in time, the tip circling 12 mm around the
/// insertion axis while it inserts from 150 mm, at a constant speed `speed_m_s` (a robot tracked frame by frame).
/// Robot base frame, metres.
pub fn tip_path_timed(n: usize, seed: u64, fps: f64, speed_m_s: f64) -> Vec<[f64; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let phase: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let r = 0.012;
    let vz = 0.3 * speed_m_s;
    let omega = (speed_m_s * speed_m_s - vz * vz).max(0.0).sqrt() / r;
    (0..n)
        .map(|i| {
            let t = i as f64 / fps;
            let a = phase + omega * t;
            [r * a.cos(), r * a.sin(), (0.15 + vz * t).min(0.25)]
        })
        .collect()
}

/// Seeded clutter for one image: `n` filled shapes (bench objects, cables, labels) of random greys and colours,
/// a fifth of them in the marker's red but never round (long ellipses); all at least `keep_clear_px` from
/// `clear_px` (e.g. the marker), pixels.
pub fn clutter(
    seed: u64,
    n: usize,
    width: u32,
    height: u32,
    clear_px: [f64; 2],
    keep_clear_px: f64,
) -> Vec<ImageShape> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xc1_077e);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let c = [
            rng.random_range(0.0..f64::from(width)),
            rng.random_range(0.0..f64::from(height)),
        ];
        let red = rng.random_range(0..5) == 0;
        let axes = if red {
            [rng.random_range(30.0..90.0), rng.random_range(2.0..6.0)]
        } else {
            [rng.random_range(8.0..60.0), rng.random_range(5.0..40.0)]
        };
        if (c[0] - clear_px[0]).hypot(c[1] - clear_px[1]) < keep_clear_px + axes[0] {
            continue;
        }
        let bgr = if red {
            MARKER_BGR
        } else {
            let k = rng.random_range(0..4);
            let g = rng.random_range(40.0..220.0);
            match k {
                0 => [g, g, g],
                1 => [g, 0.6 * g, 0.3 * g],
                2 => [0.4 * g, g, 0.5 * g],
                _ => [0.5 * g, 0.8 * g, g],
            }
        };
        out.push(ImageShape::Ellipse {
            centre_px: c,
            axes_px: axes,
            angle_deg: rng.random_range(0.0..180.0),
            bgr,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timed_path_moves_at_the_given_speed() {
        let p = tip_path_timed(90, 4, 30.0, 0.02);
        for w in p.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2)
                + (w[1][1] - w[0][1]).powi(2)
                + (w[1][2] - w[0][2]).powi(2))
            .sqrt();
            assert!((d - 0.02 / 30.0).abs() < 0.02 / 30.0 * 0.01, "step {d}");
        }
    }

    #[test]
    fn motion_blur_and_colour_cast_change_the_image_as_asked() {
        let rig = paper_rig(0.08);
        let plain = Scene::marker_at([0.0, 0.0, 0.17], Imaging::default());
        let mut warm = plain.clone();
        warm.imaging.colour_gain_bgr = [0.8, 1.0, 1.25];
        let a = render_scene(&rig, 0, &plain).unwrap();
        let b = render_scene(&rig, 0, &warm).unwrap();
        let (ma, mb) = (core::mean_def(&a).unwrap(), core::mean_def(&b).unwrap());
        assert!(
            mb[0] < 0.85 * ma[0] && mb[2] > 1.15 * ma[2],
            "{ma:?} {mb:?}"
        );
        assert!((mb[1] - ma[1]).abs() < 1.0);
        let mut smear = plain.clone();
        smear.imaging.motion_blur_px = 21.0;
        let c = render_scene(&rig, 0, &smear).unwrap();
        // The marker's red spreads along x: a row through it has more reddish pixels.
        let centre = marker_centre_px(&rig, 0, &plain).unwrap();
        let red_run = |img: &Mat| {
            let y = centre[1].round() as i32;
            (0..img.cols())
                .filter(|&x| {
                    let p = img.at_2d::<core::Vec3b>(y, x).unwrap();
                    f64::from(p[2]) > f64::from(p[1]) + 40.0
                })
                .count()
        };
        assert!(
            red_run(&c) > red_run(&a) + 5,
            "{} vs {}",
            red_run(&c),
            red_run(&a)
        );
    }

    #[test]
    fn paper_rig_has_the_papers_scale() {
        let rig = paper_rig(0.08);
        let w = WORKSPACE_CENTRE_M;
        for side in 0..2 {
            let cam = rig.camera(side);
            let mm_per_px = cam.distance_to(w) / cam.model.fx() * 1e3;
            assert!((0.18..0.22).contains(&mm_per_px), "{mm_per_px} mm/px");
            let c = cam.project(&[w]).unwrap()[0];
            assert!(
                (c[0] - 960.0).abs() < 40.0 && (c[1] - 540.0).abs() < 40.0,
                "{c:?}"
            );
        }
        assert!((rig.right_from_left().t().norm() - 0.08).abs() < 1e-9);
        // The whole tip path is in view of both cameras.
        for p in tip_path(50, 3) {
            for side in 0..2 {
                let q = rig.camera(side).project(&[p]).unwrap()[0];
                assert!(
                    q[0] > 20.0 && q[0] < 1900.0 && q[1] > 20.0 && q[1] < 1060.0,
                    "{p:?} -> {q:?}"
                );
            }
        }
    }

    #[test]
    fn tip_path_stays_in_the_workspace() {
        for p in tip_path(100, 9) {
            assert!((0.1..=0.25).contains(&p[2]) && p[0].hypot(p[1]) <= 0.02 + 1e-12);
        }
    }

    #[test]
    fn rendering_is_deterministic_and_seeded() {
        let rig = paper_rig(0.08);
        let s = Scene::marker_at([0.005, 0.0, 0.17], Imaging::default());
        let a = render_scene(&rig, 0, &s).unwrap();
        let b = render_scene(&rig, 0, &s).unwrap();
        let mut diff = Mat::default();
        core::absdiff(&a, &b, &mut diff).unwrap();
        assert_eq!(
            core::count_non_zero(&diff.reshape(1, 0).unwrap()).unwrap(),
            0
        );
        let mut other = s.clone();
        other.imaging.seed = 2;
        let c = render_scene(&rig, 0, &other).unwrap();
        core::absdiff(&a, &c, &mut diff).unwrap();
        assert!(core::count_non_zero(&diff.reshape(1, 0).unwrap()).unwrap() > 100_000);
    }

    #[test]
    fn calibration_poses_are_in_view() {
        let rig = paper_rig(0.08);
        let cfg = CalibrationConfig::default();
        let poses = calibration_poses(&rig, &cfg, 12, 4).unwrap();
        assert_eq!(poses.len(), 12);
    }
}
