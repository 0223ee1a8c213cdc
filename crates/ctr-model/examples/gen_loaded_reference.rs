//! Writes `tests/data/khadem2020_loaded_reference.csv`: BVP solutions of the Table I robot under
//! tip forces (to 0.5 N) and moments (to 0.02 N m), computed by a method independent of the
//! library's integrator:
//! - its own right-hand side, in another formulation: the internal moment in the frame of tube 1
//!   (`m_b' = -u x m_b - e3 x R^T F`) instead of the world frame, relative twist angles instead of
//!   their cosines and sines, a `nalgebra` rotation matrix;
//! - the classical 4th-order Runge-Kutta method with a fixed 20 micrometre step, every curve
//!   start and tube end hit exactly;
//! - Newton's method with a central finite-difference Jacobian, converged to 1e-11 1/m.
//!
//! The library's cold solve is used only for the initial guess (and to pick which of the
//! equilibria is meant: the one connected to the unloaded robot).
//!
//! Run: `cargo run --release -p ctr-model --example gen_loaded_reference > crates/ctr-model/tests/data/khadem2020_loaded_reference.csv`
use ctr_model::{Robot, Wrench, sample::random_valid_q, solve};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rand::{Rng, SeedableRng};

/// Step of the reference integration (m).
const STEP: f64 = 2e-5;

/// Rotation about z by `a`.
fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn skew(u: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -u.z, u.y, u.z, 0.0, -u.x, -u.y, u.x, 0.0)
}

#[derive(Clone, Copy)]
struct State {
    p: Vector3<f64>,
    r: Matrix3<f64>,
    /// relative twist of tube i to tube 1 (entry 0 unused)
    alpha: [f64; 3],
    /// torsion of each tube
    uz: [f64; 3],
    /// internal moment in the frame of tube 1
    mb: Vector3<f64>,
}

impl State {
    fn add(&self, k: &State, h: f64) -> State {
        let mut o = *self;
        o.p += k.p * h;
        o.r += k.r * h;
        o.mb += k.mb * h;
        for i in 0..3 {
            o.alpha[i] += k.alpha[i] * h;
            o.uz[i] += k.uz[i] * h;
        }
        o
    }
}

struct Model<'a> {
    robot: &'a Robot,
    q: [f64; 6],
    force: Vector3<f64>,
}

impl Model<'_> {
    fn end(&self, i: usize) -> f64 {
        self.q[i] + self.robot.tubes()[i].length
    }

    /// Right-hand side on the open interval around `mid` (which sets the present and curved
    /// tubes).
    fn rhs(&self, mid: f64, y: &State) -> State {
        let tubes = self.robot.tubes();
        let present: Vec<usize> = (0..3).filter(|&i| self.end(i) > mid).collect();
        let curved = |i: usize| self.end(i) - tubes[i].curved_length < mid;
        let pre = |i: usize| {
            if curved(i) {
                Vector3::new(tubes[i].curvature[0], tubes[i].curvature[1], 0.0)
            } else {
                Vector3::zeros()
            }
        };
        let mut num = Vector3::new(y.mb.x, y.mb.y, 0.0);
        let mut kb = 0.0;
        for &i in &present {
            num += rot_z(y.alpha[i]) * pre(i) * tubes[i].bending_stiffness;
            kb += tubes[i].bending_stiffness;
        }
        let u1 = Vector3::new(num.x / kb, num.y / kb, y.uz[0]);
        let mut d = State {
            p: y.r * Vector3::z(),
            r: y.r * skew(&u1),
            alpha: [0.0; 3],
            uz: [0.0; 3],
            mb: -u1.cross(&y.mb) - Vector3::z().cross(&(y.r.transpose() * self.force)),
        };
        for &i in &present {
            let ui = rot_z(y.alpha[i]).transpose() * u1;
            let ui_star = pre(i);
            d.uz[i] = tubes[i].bending_stiffness / tubes[i].torsional_stiffness
                * (ui.x * ui_star.y - ui.y * ui_star.x);
            if i > 0 {
                d.alpha[i] = y.uz[i] - y.uz[0];
            }
        }
        d
    }

    /// Integrates from s = 0 to the tip with unknowns `z = [psi_1..psi_3, m0x, m0y]` (the
    /// library's convention: world moment at s = 0 over the sum of bending stiffnesses).
    fn integrate(&self, z: &SVector<f64, 5>) -> State {
        let tubes = self.robot.tubes();
        let kb_total: f64 = tubes.iter().map(|t| t.bending_stiffness).sum();
        let theta0: Vec<f64> = (0..3).map(|i| self.q[3 + i] - self.q[i] * z[i]).collect();
        let r0 = rot_z(theta0[0]);
        let mz: f64 = (0..3).map(|i| z[i] * tubes[i].torsional_stiffness).sum();
        let m_world = Vector3::new(z[3] * kb_total, z[4] * kb_total, mz);
        let mut y = State {
            p: Vector3::zeros(),
            r: r0,
            alpha: [0.0, theta0[1] - theta0[0], theta0[2] - theta0[0]],
            uz: [z[0], z[1], z[2]],
            mb: r0.transpose() * m_world,
        };
        let tip = self.end(0);
        let mut pts = vec![0.0, tip];
        for i in 0..3 {
            for b in [self.end(i) - tubes[i].curved_length, self.end(i)] {
                if b > 0.0 && b < tip {
                    pts.push(b);
                }
            }
        }
        pts.sort_by(f64::total_cmp);
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            if b - a < 1e-12 {
                continue;
            }
            let mid = 0.5 * (a + b);
            let steps = ((b - a) / STEP).ceil() as usize;
            let h = (b - a) / steps as f64;
            for _ in 0..steps {
                let k1 = self.rhs(mid, &y);
                let k2 = self.rhs(mid, &y.add(&k1, 0.5 * h));
                let k3 = self.rhs(mid, &y.add(&k2, 0.5 * h));
                let k4 = self.rhs(mid, &y.add(&k3, h));
                y = y
                    .add(&k1, h / 6.0)
                    .add(&k2, h / 3.0)
                    .add(&k3, h / 3.0)
                    .add(&k4, h / 6.0);
            }
        }
        y
    }

    /// Residuals: distal torsions of tubes 2 and 3, and the tip moment balance (world, over
    /// the sum of bending stiffnesses). Tube 2's and 3's torsions stay constant after their ends
    /// (not present: zero rate), so the tip state holds them.
    fn residual(&self, z: &SVector<f64, 5>, moment: &Vector3<f64>) -> (SVector<f64, 5>, State) {
        let kb_total: f64 = self.robot.tubes().iter().map(|t| t.bending_stiffness).sum();
        let y = self.integrate(z);
        let m = (y.r * y.mb - moment) / kb_total;
        (SVector::from([y.uz[1], y.uz[2], m.x, m.y, m.z]), y)
    }
}

fn random_wrench(k: usize, rng: &mut impl Rng) -> Wrench {
    let mut dir = || loop {
        let v = Vector3::from_fn(|_, _| 2.0 * rng.random::<f64>() - 1.0);
        if (0.1..=1.0).contains(&v.norm()) {
            break v.normalize();
        }
    };
    let (f, m) = (dir(), dir());
    let (a, b) = (rng.random::<f64>(), rng.random::<f64>());
    Wrench {
        force: if k % 3 < 2 {
            f * (0.5 * a)
        } else {
            Vector3::zeros()
        },
        moment: if !k.is_multiple_of(3) {
            m * (0.02 * b)
        } else {
            Vector3::zeros()
        },
    }
}

fn main() {
    let robot = Robot::khadem2020();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2021);
    println!(
        "beta1,beta2,beta3,theta1,theta2,theta3,fx,fy,fz,mx,my,mz,psi1,psi2,psi3,m0x,m0y,x,y,z,r_max"
    );
    let (mut rows, mut k) = (0, 0);
    while rows < 30 {
        let qv = random_valid_q(&robot, || rng.random::<f64>()).unwrap();
        let w = random_wrench(k, &mut rng);
        k += 1;
        let mut q = [0.0; 6];
        q.copy_from_slice(&qv[..6]);
        let guess = solve(&robot, &Default::default(), &q, Some(&w)).unwrap();
        if !guess.status.is_solution() {
            continue;
        }
        let model = Model {
            robot: &robot,
            q,
            force: w.force,
        };
        let mut z = SVector::<f64, 5>::from([
            guess.psi[0],
            guess.psi[1],
            guess.psi[2],
            guess.moment0[0],
            guess.moment0[1],
        ]);
        let mut ok = false;
        for _ in 0..12 {
            let (r, _) = model.residual(&z, &w.moment);
            if r.amax() < 1e-11 {
                ok = true;
                break;
            }
            let mut jac = SMatrix::<f64, 5, 5>::zeros();
            for j in 0..5 {
                let h = 1e-6;
                let mut zp = z;
                zp[j] += h;
                let (a, _) = model.residual(&zp, &w.moment);
                zp[j] -= 2.0 * h;
                let (b, _) = model.residual(&zp, &w.moment);
                jac.set_column(j, &((a - b) / (2.0 * h)));
            }
            let Some(dz) = jac.lu().solve(&(-r)) else {
                break;
            };
            z += dz;
        }
        if !ok {
            continue;
        }
        let (r, y) = model.residual(&z, &w.moment);
        let vals: Vec<String> = q
            .iter()
            .chain(w.force.iter())
            .chain(w.moment.iter())
            .chain(z.iter())
            .chain(y.p.iter())
            .map(|v| format!("{v:.15e}"))
            .collect();
        println!("{},{:.3e}", vals.join(","), r.amax());
        rows += 1;
    }
}
