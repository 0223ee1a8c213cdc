//! The integrator core, generic over the scalar type so that one code path gives values
//! (`f64`) and exact forward-mode derivatives ([`Dual`]).
//!
//! Crate-private: the public API is in [`crate::ivp`] and [`crate::bvp`].

pub(crate) use crate::dual::{Dual, Num, Scalar};

use std::ops::Mul;

use crate::robot::{MAX_TUBES, Tube};

/// Real part of a scalar.
#[inline(always)]
pub(crate) fn re<T: Num>(x: T) -> f64 {
    x.re()
}

/// Per-tube constants used by the right-hand side. `C` is `f64`, or a dual number when the
/// robot's parameters carry derivatives (calibration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Consts<C = f64> {
    pub n: usize,
    pub length: [C; MAX_TUBES],
    pub curved_length: [C; MAX_TUBES],
    pub kb: [C; MAX_TUBES],
    pub kt: [C; MAX_TUBES],
    /// kb / kt.
    pub ratio: [C; MAX_TUBES],
    pub ux: [C; MAX_TUBES],
    pub uy: [C; MAX_TUBES],
    /// Sum of all bending stiffnesses: the scale of moments in the loaded model.
    pub kb_total: C,
}

impl Consts<f64> {
    pub fn new(tubes: &[Tube]) -> Consts {
        let mut c = Consts {
            n: tubes.len(),
            length: [0.0; MAX_TUBES],
            curved_length: [0.0; MAX_TUBES],
            kb: [0.0; MAX_TUBES],
            kt: [1.0; MAX_TUBES],
            ratio: [0.0; MAX_TUBES],
            ux: [0.0; MAX_TUBES],
            uy: [0.0; MAX_TUBES],
            kb_total: 0.0,
        };
        for (i, t) in tubes.iter().enumerate() {
            c.length[i] = t.length;
            c.curved_length[i] = t.curved_length;
            c.kb[i] = t.bending_stiffness;
            c.kt[i] = t.torsional_stiffness;
            c.ratio[i] = t.bending_stiffness / t.torsional_stiffness;
            c.ux[i] = t.curvature[0];
            c.uy[i] = t.curvature[1];
            c.kb_total += t.bending_stiffness;
        }
        c
    }
}

/// Which model the full state follows (the twist/torsion part alone is [`integrate_torsion`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// Twist, torsion, backbone frame, position and elastic energy (load-free).
    Full,
    /// Plus the internal moment, with a tip wrench.
    Loaded,
    /// As `Loaded`, without the position, twist angles and energy: what the loaded boundary
    /// conditions need (the moment follows the tangent, not the position), for the Newton
    /// iterations, at two thirds of the work per step.
    LoadedResidual,
}

/// Integration method for segments that have no closed form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Method {
    /// Extrapolated modified midpoint (Gragg-Bulirsch-Stoer) with the first `k` of the step
    /// sequence 2, 4, 6, 8: order 2k.
    Gbs(usize),
    /// Classical 4th-order Runge-Kutta (reference computations).
    Rk4,
}

/// Inputs of one integration.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Inputs<T> {
    pub beta: [T; MAX_TUBES],
    pub theta: [T; MAX_TUBES],
    pub psi: [T; MAX_TUBES],
    /// Internal bending moment at s = 0 (world x, y), divided by `kb_total` (1/m). Loaded only.
    pub m0: [T; 2],
    /// Tip force (N, world). Loaded only.
    pub force: [T; 3],
    /// Tip moment (N m, world). Loaded only.
    pub moment: [T; 3],
}

impl Inputs<f64> {
    pub fn zeros() -> Self {
        Inputs {
            beta: [0.0; MAX_TUBES],
            theta: [0.0; MAX_TUBES],
            psi: [0.0; MAX_TUBES],
            m0: [0.0; 2],
            force: [0.0; 3],
            moment: [0.0; 3],
        }
    }

    /// Lifts to dual numbers: group `g` (beta, theta, psi, m0, force, moment) gets directions
    /// `offset[g] + i` when `offset[g]` is `Some`.
    pub fn lift<const D: usize>(&self, n: usize, offset: [Option<usize>; 6]) -> Inputs<Dual<D>> {
        let lift_arr = |src: &[f64], len: usize, off: Option<usize>, dst: &mut [Dual<D>]| {
            for i in 0..src.len() {
                dst[i] = Dual::<D>::from(src[i]);
                if let (true, Some(o)) = (i < len, off) {
                    dst[i] = Dual::variable(src[i], o + i);
                }
            }
        };
        let z = Dual::<D>::from(0.0);
        let mut out = Inputs {
            beta: [z; MAX_TUBES],
            theta: [z; MAX_TUBES],
            psi: [z; MAX_TUBES],
            m0: [z; 2],
            force: [z; 3],
            moment: [z; 3],
        };
        lift_arr(&self.beta, n, offset[0], &mut out.beta);
        lift_arr(&self.theta, n, offset[1], &mut out.theta);
        lift_arr(&self.psi, n, offset[2], &mut out.psi);
        lift_arr(&self.m0, 2, offset[3], &mut out.m0);
        lift_arr(&self.force, 3, offset[4], &mut out.force);
        lift_arr(&self.moment, 3, offset[5], &mut out.moment);
        out
    }
}

/// The number of tubes the loops of a state sized `N` run over: `N` itself when the state is
/// sized for the robot (the fast paths, where the count is a compile-time constant), else the
/// robot's count (`N = MAX_TUBES`: the general paths, for any robot).
#[inline(always)]
pub(crate) fn tubes<C, const N: usize>(c: &Consts<C>) -> usize {
    if N == MAX_TUBES {
        c.n
    } else {
        debug_assert_eq!(N, c.n);
        N
    }
}

/// The integrated state at some arc length, sized for `N` tubes (entries past the robot's
/// count unused when `N = MAX_TUBES`).
///
/// Twist angles and energy feed no other equation: they are plain values (the real parts of
/// what a dual computation would give, bit for bit), so derivative passes do not carry them.
#[derive(Debug, Clone, Copy)]
pub(crate) struct State<T, const N: usize = MAX_TUBES> {
    /// Absolute twist angle of each tube (value only).
    pub theta: [f64; N],
    /// Torsion `u_iz` of each tube (frozen after the tube's end: then it is `e_i`).
    pub uz: [T; N],
    /// `cos(theta_i - theta_1)`, integrated with the rest so that the right-hand side needs no
    /// trigonometry (entry 0 is 1 and never changes).
    pub rc: [T; N],
    /// `sin(theta_i - theta_1)` (entry 0 is 0 and never changes).
    pub rs: [T; N],
    /// Backbone frame, column-major: `r[j]` is column j.
    pub r: [[T; 3]; 3],
    /// Backbone position.
    pub p: [T; 3],
    /// Internal moment (world frame), loaded mode.
    pub m: [T; 3],
    /// Elastic energy accumulated from s = 0 (value only).
    pub energy: f64,
}

impl<T: Num, const N: usize> State<T, N> {
    fn zero() -> Self {
        let z = T::from(0.0);
        State {
            theta: [0.0; N],
            uz: [z; N],
            rc: [z; N],
            rs: [z; N],
            r: [[z; 3]; 3],
            p: [z; 3],
            m: [z; 3],
            energy: 0.0,
        }
    }
}

/// The torsion part of the state alone (the load-free boundary conditions need only it).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tors<T, const N: usize = MAX_TUBES> {
    /// Torsion of each tube (frozen after the tube's end).
    pub uz: [T; N],
    /// `cos(theta_i - theta_1)`.
    pub rc: [T; N],
    /// `sin(theta_i - theta_1)`.
    pub rs: [T; N],
}

impl<T: Num, const N: usize> Tors<T, N> {
    fn zero() -> Self {
        let z = T::from(0.0);
        Tors {
            uz: [z; N],
            rc: [z; N],
            rs: [z; N],
        }
    }
}

/// One ODE on [0, tip]: its state type, right-hand side, vector operations and closed forms.
pub(crate) trait Ode<T: Num, C> {
    type S: Copy;
    fn rhs(&self, seg: &Segment<T, C>, y: &Self::S) -> Self::S;
    /// `y += a k`
    fn axpy(&self, y: &mut Self::S, a: T, k: &Self::S);
    /// `y += a k` with a real coefficient.
    fn axpy_f(&self, y: &mut Self::S, a: f64, k: &Self::S);
    /// `y *= a`
    fn scale_f(&self, y: &mut Self::S, a: f64);
    /// True when the segment has a closed-form solution.
    fn closed(&self, seg: &Segment<T, C>) -> bool;
    /// Exact step of length `h` on a segment for which `closed` is true.
    fn exact(&self, seg: &Segment<T, C>, y: &mut Self::S, h: T);
    /// Bounds on how fast the backbone frame turns on each segment (1/m), known before the
    /// integration, written to `out[k]` for `segs[k]`: the integrator then takes steps over
    /// which the frame turns by at most [`Controls::max_step_angle`]. False when there are no
    /// such bounds (`out` untouched): steps of at most [`Controls::max_step`].
    fn turn_rates(&self, _segs: &[Segment<T, C>], _out: &mut [f64]) -> bool {
        false
    }
}

struct TorsionOde<'a, C, const N: usize> {
    c: &'a Consts<C>,
    closed_form: bool,
}

impl<C: Num, T: Scalar<C>, const N: usize> Ode<T, C> for TorsionOde<'_, C, N> {
    type S = Tors<T, N>;
    #[inline(always)]
    fn rhs(&self, seg: &Segment<T, C>, y: &Tors<T, N>) -> Tors<T, N> {
        let mut d = Tors::zero();
        let mut dtheta = [0.0; N];
        bending(
            self.c,
            seg,
            &y.uz,
            &y.rc,
            &y.rs,
            None,
            (&mut dtheta, &mut d.uz, &mut d.rc, &mut d.rs),
        );
        d
    }
    #[inline(always)]
    fn axpy(&self, y: &mut Tors<T, N>, a: T, k: &Tors<T, N>) {
        let n = tubes::<C, N>(self.c);
        for i in 0..n {
            y.uz[i] += a * k.uz[i];
        }
        for i in 1..n {
            y.rc[i] += a * k.rc[i];
            y.rs[i] += a * k.rs[i];
        }
    }
    #[inline(always)]
    fn axpy_f(&self, y: &mut Tors<T, N>, a: f64, k: &Tors<T, N>) {
        let n = tubes::<C, N>(self.c);
        for i in 0..n {
            y.uz[i] += k.uz[i] * a;
        }
        for i in 1..n {
            y.rc[i] += k.rc[i] * a;
            y.rs[i] += k.rs[i] * a;
        }
    }
    #[inline(always)]
    fn scale_f(&self, y: &mut Tors<T, N>, a: f64) {
        let n = tubes::<C, N>(self.c);
        for i in 0..n {
            y.uz[i] *= a;
        }
        for i in 1..n {
            y.rc[i] *= a;
            y.rs[i] *= a;
        }
    }
    fn closed(&self, seg: &Segment<T, C>) -> bool {
        self.closed_form && (seg.curved == 0 || seg.n_present == 1)
    }
    fn exact(&self, seg: &Segment<T, C>, y: &mut Tors<T, N>, h: T) {
        // straight or single tube: torsions are constant
        advance_twist(seg, None, &y.uz, &mut y.rc, &mut y.rs, h);
    }
}

struct FullOde<'a, T, C, const N: usize> {
    c: &'a Consts<C>,
    x: &'a Inputs<T>,
    loaded: bool,
    /// The tip force's value when it carries no derivatives (then its products are taken with
    /// the value alone).
    force_re: Option<[f64; 3]>,
    /// Position, twist angles and energy are integrated (all modes but `LoadedResidual`).
    position: bool,
    closed_form: bool,
    /// Loaded segments are stepped by the turn of the frame ([`Controls::max_step_angle`]).
    angle_steps: bool,
}

impl<'a, T: Num, C, const N: usize> FullOde<'a, T, C, N> {
    /// The equation of `mode` with the closed forms and step rule of `ctl`.
    fn new(c: &'a Consts<C>, ctl: &Controls, mode: Mode, x: &'a Inputs<T>) -> Self {
        FullOde {
            c,
            x,
            loaded: mode != Mode::Full,
            force_re: x
                .force
                .iter()
                .all(|f| f.is_const())
                .then(|| x.force.map(re)),
            position: mode != Mode::LoadedResidual,
            closed_form: ctl.closed_form,
            angle_steps: ctl.max_step_angle.is_finite(),
        }
    }
}

impl<C: Num, T: Scalar<C>, const N: usize> Ode<T, C> for FullOde<'_, T, C, N> {
    type S = State<T, N>;
    #[inline(always)]
    fn rhs(&self, seg: &Segment<T, C>, y: &State<T, N>) -> State<T, N> {
        rhs_full(
            self.c,
            seg,
            self.loaded,
            self.position,
            self.x,
            self.force_re,
            y,
        )
    }
    #[inline(always)]
    fn axpy(&self, y: &mut State<T, N>, a: T, k: &State<T, N>) {
        let n = tubes::<C, N>(self.c);
        let ar = re(a);
        for i in 0..n {
            y.uz[i] += a * k.uz[i];
        }
        for i in 1..n {
            y.rc[i] += a * k.rc[i];
            y.rs[i] += a * k.rs[i];
        }
        for j in 0..3 {
            for i in 0..3 {
                y.r[j][i] += a * k.r[j][i];
            }
        }
        if self.position {
            for i in 0..n {
                y.theta[i] += ar * k.theta[i];
            }
            for j in 0..3 {
                y.p[j] += a * k.p[j];
            }
            y.energy += ar * k.energy;
        }
        if self.loaded {
            for j in 0..3 {
                y.m[j] += a * k.m[j];
            }
        }
    }
    #[inline(always)]
    fn axpy_f(&self, y: &mut State<T, N>, a: f64, k: &State<T, N>) {
        let n = tubes::<C, N>(self.c);
        for i in 0..n {
            y.uz[i] += k.uz[i] * a;
        }
        for i in 1..n {
            y.rc[i] += k.rc[i] * a;
            y.rs[i] += k.rs[i] * a;
        }
        for j in 0..3 {
            for i in 0..3 {
                y.r[j][i] += k.r[j][i] * a;
            }
        }
        if self.position {
            for i in 0..n {
                y.theta[i] += k.theta[i] * a;
            }
            for j in 0..3 {
                y.p[j] += k.p[j] * a;
            }
            y.energy += k.energy * a;
        }
        if self.loaded {
            for j in 0..3 {
                y.m[j] += k.m[j] * a;
            }
        }
    }
    #[inline(always)]
    fn scale_f(&self, y: &mut State<T, N>, a: f64) {
        let n = tubes::<C, N>(self.c);
        for i in 0..n {
            y.uz[i] *= a;
        }
        for i in 1..n {
            y.rc[i] *= a;
            y.rs[i] *= a;
        }
        for j in 0..3 {
            for i in 0..3 {
                y.r[j][i] *= a;
            }
            y.m[j] *= a;
        }
        if self.position {
            for i in 0..n {
                y.theta[i] *= a;
            }
            for j in 0..3 {
                y.p[j] *= a;
            }
            y.energy *= a;
        }
    }
    fn closed(&self, seg: &Segment<T, C>) -> bool {
        self.closed_form && !self.loaded && (seg.curved == 0 || seg.n_present == 1)
    }
    fn exact(&self, seg: &Segment<T, C>, y: &mut State<T, N>, h: T) {
        if seg.curved == 0 {
            straight_step(self.c, seg, y, h);
        } else {
            helix_step(self.c, y, h);
        }
    }
    /// Loaded: the bending curvature is `(sum of E I U of the curved tubes + m_xy) / sum(E I)`
    /// and the internal moment is `m(s) = M + (p(tip) - p(s)) x F`, so `|m(s)| <= |M| + |F|
    /// (tip - s)` (the chord is no longer than the arc) at the solution: on a segment the
    /// bending is at most `b = (pre + |M| + |F| (tip - start)) / sum(E I)`. The frame turns
    /// about its tangent with tube 1's torsion: `|M| / (G J)_1` at the tip, plus what tube 1's
    /// precurvature winds up distal to the point, `|u_1z'| = (E I / G J)_1 |(u x U_1)_z| <=
    /// (E I / G J)_1 |U_1| min(|u|, |u - U_1|)` on its curved part (integrated back from the
    /// tip; a few 1/m without any load). The force's
    /// twisting moment is shared by the present tubes: `|F| (tip - start) / sum (G J)`.
    fn turn_rates(&self, segs: &[Segment<T, C>], out: &mut [f64]) -> bool {
        if !self.loaded || !self.angle_steps {
            return false;
        }
        let c = self.c;
        let norm = |v: &[T; 3]| (re(v[0]).powi(2) + re(v[1]).powi(2) + re(v[2]).powi(2)).sqrt();
        let tip = re(self.x.beta[0]) + re(c.length[0]);
        let (m_tip, f_tip) = (norm(&self.x.moment), norm(&self.x.force));
        let curvature = |i: usize| (re(c.ux[i]).powi(2) + re(c.uy[i]).powi(2)).sqrt();
        let wind_rate = re(c.ratio[0]) * curvature(0);
        // tube 1's wound torsion at the proximal end of the segments done so far
        let mut wound = 0.0;
        for (seg, out) in segs.iter().zip(out.iter_mut()).rev() {
            let force_moment = f_tip * (tip - re(seg.start)).max(0.0);
            let mut pre = 0.0;
            let (mut kt_min, mut kt_sum) = (f64::INFINITY, 0.0);
            for i in 0..seg.n_present {
                if seg.curved & (1 << i) != 0 {
                    pre += re(c.kb[i]) * curvature(i);
                }
                kt_min = kt_min.min(re(c.kt[i]));
                kt_sum += re(c.kt[i]);
            }
            let bending = (pre + m_tip + force_moment) / re(seg.kb_sum);
            if seg.curved & 1 != 0 {
                // `u x U_1 = (u - U_1) x U_1`: tube 1 winds up only as far as the others and
                // the moment bend it away from its precurvature
                let mut away = m_tip + force_moment;
                for i in 1..seg.n_present {
                    let own = if seg.curved & (1 << i) != 0 {
                        curvature(i)
                    } else {
                        0.0
                    };
                    away += re(c.kb[i]) * (own + curvature(0));
                }
                let away = away / re(seg.kb_sum);
                wound += wind_rate * bending.min(away) * re(seg.end - seg.start).max(0.0);
            }
            *out = bending + m_tip / kt_min + force_moment / kt_sum + wound;
        }
        true
    }
}

/// A piece of [0, tip] on which the set of present and of curved tubes is constant.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Segment<T, C = f64> {
    pub start: T,
    pub end: T,
    /// Tubes 1..=n_present are present.
    pub n_present: usize,
    /// Bit i set: tube i+1 is on its curved part here.
    pub curved: u8,
    /// Sum of the bending stiffnesses of the present tubes.
    pub kb_sum: C,
}

/// At most 2N + 1 segments.
pub(crate) const MAX_SEGMENTS: usize = 2 * MAX_TUBES + 1;

/// Splits [0, tip] at every curve start and tube end inside it. Returns the number of
/// segments written. Breakpoints closer than 1e-12 m are merged.
pub(crate) fn segments<C: Num, T: Scalar<C>>(
    c: &Consts<C>,
    beta: &[T; MAX_TUBES],
    out: &mut [Segment<T, C>; MAX_SEGMENTS],
) -> usize {
    let n = c.n;
    let zero = T::from(0.0);
    let tip = beta[0] + c.length[0];
    let mut pts = [zero; 2 * MAX_TUBES + 2];
    let mut np = 0;
    pts[np] = zero;
    np += 1;
    for i in 0..n {
        let end = beta[i] + c.length[i];
        let cs = end - c.curved_length[i];
        for b in [cs, end] {
            if re(b) > 0.0 && re(b) < re(tip) {
                pts[np] = b;
                np += 1;
            }
        }
    }
    pts[np] = tip;
    np += 1;
    // insertion sort by real part (np <= 14)
    for i in 1..np {
        let mut j = i;
        while j > 0 && re(pts[j - 1]) > re(pts[j]) {
            pts.swap(j - 1, j);
            j -= 1;
        }
    }
    let mut ns = 0;
    let mut start = pts[0];
    for &p in pts.iter().take(np).skip(1) {
        if re(p) - re(start) <= 1e-12 {
            continue;
        }
        let mid = 0.5 * (re(start) + re(p));
        let mut n_present = 0;
        let mut curved = 0u8;
        let mut kb_sum = C::from(0.0);
        for i in 0..n {
            let end = re(beta[i]) + re(c.length[i]);
            if end > mid {
                n_present = i + 1;
                kb_sum += c.kb[i];
                if end - re(c.curved_length[i]) < mid && !(c.ux[i].is_zero() && c.uy[i].is_zero()) {
                    curved |= 1 << i;
                }
            }
        }
        out[ns] = Segment {
            start,
            end: p,
            n_present,
            curved,
            kb_sum,
        };
        ns += 1;
        start = p;
    }
    ns
}

/// The twist part of an exact step of length `h` with constant torsions: `theta_i += u_iz h`,
/// and the relative rotations turn by `(u_iz - u_1z) h`.
#[inline(always)]
fn advance_twist<C, T: Num, const N: usize>(
    seg: &Segment<T, C>,
    theta: Option<&mut [f64; N]>,
    uz: &[T; N],
    rc: &mut [T; N],
    rs: &mut [T; N],
    h: T,
) {
    if let Some(theta) = theta {
        for i in 0..seg.n_present {
            theta[i] += re(uz[i]) * re(h);
        }
    }
    for i in 1..seg.n_present {
        let (s, co) = ((uz[i] - uz[0]) * h).sin_cos();
        let (c0, s0) = (rc[i], rs[i]);
        rc[i] = c0 * co - s0 * s;
        rs[i] = s0 * co + c0 * s;
    }
}

/// Rates of the twist part: `(theta', u_z', cos', sin')` (twist rates are values only).
type TwistRates<'a, T, const N: usize> = (
    &'a mut [f64; N],
    &'a mut [T; N],
    &'a mut [T; N],
    &'a mut [T; N],
);

/// Bending of tube 1 and the torsion equations: writes `theta_i' = u_iz`, `u_iz'` and the rates
/// of the relative rotations for the present tubes, returns `(u_1x, u_1y)`. `frame_moment` is
/// `(R^T m)_xy` in the loaded model. Tube 1's relative rotation is the identity: its terms are
/// written without it (the same numbers, fewer operations).
#[inline(always)]
fn bending<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    seg: &Segment<T, C>,
    uz: &[T; N],
    rc: &[T; N],
    rs: &[T; N],
    frame_moment: Option<(T, T)>,
    d: TwistRates<'_, T, N>,
) -> (T, T) {
    let (dtheta, duz, drc, drs) = d;
    let k = seg.n_present;
    let zero = T::from(0.0);
    let (mut sx, mut sy) = if seg.curved & 1 != 0 {
        (T::from(c.ux[0] * c.kb[0]), T::from(c.uy[0] * c.kb[0]))
    } else {
        (zero, zero)
    };
    for i in 1..k {
        if seg.curved & (1 << i) != 0 {
            let (s, co) = (rs[i], rc[i]);
            sx += (co * c.ux[i] - s * c.uy[i]) * c.kb[i];
            sy += (s * c.ux[i] + co * c.uy[i]) * c.kb[i];
        }
    }
    if let Some((mx, my)) = frame_moment {
        sx += mx;
        sy += my;
    }
    let inv = C::from(1.0) / seg.kb_sum;
    let ux = sx * inv;
    let uy = sy * inv;
    for i in 0..k {
        dtheta[i] = re(uz[i]);
    }
    if seg.curved & 1 != 0 {
        duz[0] = (ux * c.uy[0] - uy * c.ux[0]) * c.ratio[0];
    }
    for i in 1..k {
        let da = uz[i] - uz[0];
        drc[i] = -rs[i] * da;
        drs[i] = rc[i] * da;
        if seg.curved & (1 << i) != 0 {
            let (s, co) = (rs[i], rc[i]);
            let uix = co * ux + s * uy;
            let uiy = co * uy - s * ux;
            duz[i] = (uix * c.uy[i] - uiy * c.ux[i]) * c.ratio[i];
        }
    }
    (ux, uy)
}

/// The full right-hand side: torsions, frame, position, energy (and moment when loaded).
#[inline(always)]
fn rhs_full<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    seg: &Segment<T, C>,
    loaded: bool,
    position: bool,
    x: &Inputs<T>,
    force_re: Option<[f64; 3]>,
    y: &State<T, N>,
) -> State<T, N> {
    let k = seg.n_present;
    let mut d = State::<T, N>::zero();
    let r = &y.r;
    let fm = if loaded {
        // bending moment in the frame of tube 1: (R^T m)_xy
        Some((
            r[0][0] * y.m[0] + r[0][1] * y.m[1] + r[0][2] * y.m[2],
            r[1][0] * y.m[0] + r[1][1] * y.m[1] + r[1][2] * y.m[2],
        ))
    } else {
        None
    };
    let (ux, uy) = bending(
        c,
        seg,
        &y.uz,
        &y.rc,
        &y.rs,
        fm,
        (&mut d.theta, &mut d.uz, &mut d.rc, &mut d.rs),
    );
    let uz = y.uz[0];
    for i in 0..3 {
        d.r[0][i] = r[1][i] * uz - r[2][i] * uy;
        d.r[1][i] = r[2][i] * ux - r[0][i] * uz;
        d.r[2][i] = r[0][i] * uy - r[1][i] * ux;
    }
    if loaded {
        // m' = -p' x F
        d.m = match force_re {
            Some(f) => moment_rate(&r[2], &f),
            None => moment_rate(&r[2], &x.force),
        };
    }
    if !position {
        return d;
    }
    d.p = r[2];
    // energy density (values): sum over present tubes of 1/2 kb |u_i,xy - U_i|^2 + 1/2 kt u_iz^2
    let (ux, uy) = (re(ux), re(uy));
    let u2 = ux * ux + uy * uy;
    let mut e = 0.0;
    for i in 0..k {
        let mut b = u2;
        if seg.curved & (1 << i) != 0 {
            let (cx, cy) = (re(c.ux[i]), re(c.uy[i]));
            let (uix, uiy) = if i == 0 {
                (ux, uy)
            } else {
                let (s, co) = (re(y.rs[i]), re(y.rc[i]));
                (co * ux + s * uy, co * uy - s * ux)
            };
            b += (uix * cx + uiy * cy) * (-2.0) + (cx * cx + cy * cy);
        }
        let uzi = re(y.uz[i]);
        e += b * (re(c.kb[i]) * 0.5) + uzi * uzi * (re(c.kt[i]) * 0.5);
    }
    d.energy = e;
    d
}

/// `m' = -t x F` for the tangent `t`, with a force of values or of duals.
#[inline(always)]
fn moment_rate<T: Num + Mul<F, Output = T>, F: Copy>(t: &[T; 3], f: &[F; 3]) -> [T; 3] {
    let (t0, t1, t2) = (t[0], t[1], t[2]);
    [
        -(t1 * f[2] - t2 * f[1]),
        -(t2 * f[0] - t0 * f[2]),
        -(t0 * f[1] - t1 * f[0]),
    ]
}

/// Initial state at s = 0.
pub(crate) fn initial_state<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    mode: Mode,
    x: &Inputs<T>,
) -> State<T, N> {
    let n = tubes::<C, N>(c);
    let mut y = State::<T, N>::zero();
    let one = T::from(1.0);
    let t = initial_torsion::<C, T, N>(c, x);
    for i in 0..n {
        y.theta[i] = re(x.theta[i]) - re(x.beta[i]) * re(x.psi[i]);
    }
    y.uz = t.uz;
    y.rc = t.rc;
    y.rs = t.rs;
    let (s, co) = (x.theta[0] - x.beta[0] * x.psi[0]).sin_cos();
    y.r[0] = [co, s, T::from(0.0)];
    y.r[1] = [-s, co, T::from(0.0)];
    y.r[2] = [T::from(0.0), T::from(0.0), one];
    // energy of the straight transmissions behind the entry: 1/2 kt psi^2 (-beta)
    let mut e = 0.0;
    for i in 0..n {
        let psi = re(x.psi[i]);
        e -= psi * psi * re(x.beta[i]) * (re(c.kt[i]) * 0.5);
    }
    y.energy = e;
    if mode != Mode::Full {
        let mut mz = T::from(0.0);
        for i in 0..n {
            mz += x.psi[i] * c.kt[i];
        }
        y.m = [x.m0[0] * c.kb_total, x.m0[1] * c.kb_total, mz];
    }
    y
}

/// Torsion and relative rotations at s = 0: `theta_i(0) = theta_i - beta_i psi_i`,
/// `u_iz(0) = psi_i`.
pub(crate) fn initial_torsion<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    x: &Inputs<T>,
) -> Tors<T, N> {
    let n = tubes::<C, N>(c);
    let mut y = Tors::zero();
    let mut theta = [T::from(0.0); N];
    for i in 0..n {
        y.uz[i] = x.psi[i];
        theta[i] = x.theta[i] - x.beta[i] * x.psi[i];
    }
    y.rc[0] = T::from(1.0);
    for i in 1..n {
        let (s, co) = (theta[i] - theta[0]).sin_cos();
        y.rc[i] = co;
        y.rs[i] = s;
    }
    y
}

/// Integration controls.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Controls {
    pub method: Method,
    /// Largest step on segments without a closed form and without a bound of the turn rate
    /// (m).
    pub max_step: f64,
    /// Largest turn of the backbone frame in one step (rad) where the equation bounds it
    /// ([`Ode::turn_rates`]); infinite: steps of at most `max_step` everywhere.
    pub max_step_angle: f64,
    /// Use the exact closed-form steps on straight and single-tube segments (load-free).
    pub closed_form: bool,
}

/// Exact step over length `h` of a segment where no present tube is curved (load-free).
fn straight_step<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    seg: &Segment<T, C>,
    y: &mut State<T, N>,
    h: T,
) {
    let k = seg.n_present;
    advance_twist(seg, Some(&mut y.theta), &y.uz, &mut y.rc, &mut y.rs, h);
    let (s, co) = (y.uz[0] * h).sin_cos();
    let r = y.r;
    for i in 0..3 {
        y.r[0][i] = r[0][i] * co + r[1][i] * s;
        y.r[1][i] = r[1][i] * co - r[0][i] * s;
        y.p[i] += r[2][i] * h;
    }
    let mut e = 0.0;
    for i in 0..k {
        let uzi = re(y.uz[i]);
        e += uzi * uzi * (re(c.kt[i]) * 0.5);
    }
    y.energy += e * re(h);
}

/// Exact step over length `h` where only tube 1 is present and curved (load-free): constant
/// curvature `(U_x, U_y, u_1z)`, a helix.
fn helix_step<C: Num, T: Scalar<C>, const N: usize>(c: &Consts<C>, y: &mut State<T, N>, h: T) {
    y.theta[0] += re(y.uz[0]) * re(h);
    let (ux, uy, uz) = (T::from(c.ux[0]), T::from(c.uy[0]), y.uz[0]);
    let w2 = ux * ux + uy * uy + uz * uz;
    let t2 = w2 * h * h;
    // a = sin(wh)/w, b = (1 - cos(wh))/w^2, g = (h - sin(wh)/w)/w^2
    let (a, b, g) = if re(t2) < 1e-4 {
        let t4 = t2 * t2;
        (
            h * (-t2 / 6.0 + t4 / 120.0 - t2 * t4 / 5040.0 + 1.0),
            h * h * (-t2 / 24.0 + t4 / 720.0 - t2 * t4 / 40320.0 + 0.5),
            h * h * h * (-t2 / 120.0 + t4 / 5040.0 - t2 * t4 / 362880.0 + 1.0 / 6.0),
        )
    } else {
        let w = w2.sqrt();
        let (s, co) = (w * h).sin_cos();
        (s / w, (-co + 1.0) / w2, (h - s / w) / w2)
    };
    // uhat and uhat^2 (row-major here, local frame)
    let uh = [
        [T::from(0.0), -uz, uy],
        [uz, T::from(0.0), -ux],
        [-uy, ux, T::from(0.0)],
    ];
    let uu = [ux, uy, uz];
    let mut uh2 = [[T::from(0.0); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            uh2[i][j] = uu[i] * uu[j];
        }
        uh2[i][i] -= w2;
    }
    // E = I + a uh + b uh^2 ; V e3 = h e3 + b uh e3 + g uh^2 e3
    let mut e = [[T::from(0.0); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            e[i][j] = uh[i][j] * a + uh2[i][j] * b;
        }
        e[i][i] = e[i][i] + 1.0;
    }
    let mut v = [T::from(0.0); 3];
    for i in 0..3 {
        v[i] = uh[i][2] * b + uh2[i][2] * g;
    }
    v[2] += h;
    let r = y.r;
    for col in 0..3 {
        for row in 0..3 {
            // (R E)[row][col] = sum_k R[row][k] E[k][col]; R stored column-major r[k][row]
            y.r[col][row] = r[0][row] * e[0][col] + r[1][row] * e[1][col] + r[2][row] * e[2][col];
        }
    }
    for row in 0..3 {
        y.p[row] += r[0][row] * v[0] + r[1][row] * v[1] + r[2][row] * v[2];
    }
    let uzr = re(uz);
    y.energy += uzr * uzr * (re(c.kt[0]) * 0.5) * re(h);
}

/// Most steps the turn-rate rule gives one segment (the tip forces to 0.5 N and moments to
/// 0.02 N m of the accuracy tests need at most about 10 on the Table I robot).
const MAX_ANGLE_STEPS: f64 = 32.0;

/// Extrapolation weights for the midpoint sequence 2, 4, 6, 8 (Lagrange at h^2 = 0).
const GBS_SEQ: [usize; 4] = [2, 4, 6, 8];
fn gbs_weights(cols: usize) -> [f64; 4] {
    let x: [f64; 4] = GBS_SEQ.map(|n| 1.0 / (n * n) as f64);
    let mut w = [0.0; 4];
    for j in 0..cols {
        let mut p = 1.0;
        for i in 0..cols {
            if i != j {
                p *= x[i] / (x[i] - x[j]);
            }
        }
        w[j] = p;
    }
    w
}

#[inline(always)]
fn gbs_step<C, T: Num, O: Ode<T, C>>(
    o: &O,
    seg: &Segment<T, C>,
    y: &O::S,
    h: T,
    w: &[f64; 4],
    cols: usize,
) -> O::S {
    let f0 = o.rhs(seg, y);
    let mut out = *y;
    // a step without derivatives (segment ends that do not move with the directions): its
    // products are taken with the value alone, the same numbers at a fraction of the work
    let real = h.is_const();
    let axpy = |y: &mut O::S, a: T, k: &O::S| {
        if real {
            o.axpy_f(y, re(a), k);
        } else {
            o.axpy(y, a, k);
        }
    };
    for (j, &nj) in GBS_SEQ.iter().enumerate().take(cols) {
        let hs = h * (1.0 / nj as f64);
        let h2 = hs * 2.0;
        // modified midpoint with nj substeps: `a` holds the even, `b` the odd points
        let mut a = *y;
        let mut b = *y;
        axpy(&mut b, hs, &f0);
        for _ in 1..nj / 2 {
            let f = o.rhs(seg, &b);
            axpy(&mut a, h2, &f);
            let f = o.rhs(seg, &a);
            axpy(&mut b, h2, &f);
        }
        let f = o.rhs(seg, &b);
        axpy(&mut a, h2, &f);
        if j == 0 {
            out = a;
            o.scale_f(&mut out, w[0]);
        } else {
            o.axpy_f(&mut out, w[j], &a);
        }
    }
    out
}

#[inline(always)]
fn rk4_step<C, T: Num, O: Ode<T, C>>(o: &O, seg: &Segment<T, C>, y: &O::S, h: T) -> O::S {
    let half = h * 0.5;
    let k1 = o.rhs(seg, y);
    let mut t = *y;
    o.axpy(&mut t, half, &k1);
    let k2 = o.rhs(seg, &t);
    let mut t = *y;
    o.axpy(&mut t, half, &k2);
    let k3 = o.rhs(seg, &t);
    let mut t = *y;
    o.axpy(&mut t, h, &k3);
    let k4 = o.rhs(seg, &t);
    let h6 = h * (1.0 / 6.0);
    let mut out = *y;
    o.axpy(&mut out, h6, &k1);
    o.axpy(&mut out, h6 * 2.0, &k2);
    o.axpy(&mut out, h6 * 2.0, &k3);
    o.axpy(&mut out, h6, &k4);
    out
}

/// Integrates `o` over `segs` from `y`: [`drive_portable`]'s code, compiled for AVX2 when the
/// CPU has it (checked once by the standard library, then a cached flag) and the crate's
/// `portable` feature (for profilers that cannot decode AVX2) is off.
///
/// The dual numbers' derivative arrays (`[f64; D]`, D = 3..26) are the integrator's bulk work;
/// the baseline x86-64 target has 2-wide SSE2 vectors, AVX2 4-wide ones. Only AVX2 is enabled,
/// not FMA: the same IEEE operations in the same order, so both paths give the same bits (a
/// test checks it), and results do not depend on the machine.
#[inline(always)]
fn drive<C, T: Num, O: Ode<T, C>>(
    o: &O,
    ctl: &Controls,
    segs: &[Segment<T, C>],
    y: O::S,
    sample_step: Option<f64>,
    sample: impl FnMut(T, &O::S),
) -> O::S {
    #[cfg(all(target_arch = "x86_64", not(feature = "portable")))]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above (the only unsafe code of the
        // crate: calling a `target_feature` function).
        #[allow(unsafe_code)]
        return unsafe { drive_avx2(o, ctl, segs, y, sample_step, sample) };
    }
    drive_portable(o, ctl, segs, y, sample_step, sample)
}

/// [`drive_portable`] compiled with AVX2 (everything it calls is inlined into it).
#[cfg(target_arch = "x86_64")]
#[cfg_attr(feature = "portable", allow(dead_code))]
#[target_feature(enable = "avx2")]
fn drive_avx2<C, T: Num, O: Ode<T, C>>(
    o: &O,
    ctl: &Controls,
    segs: &[Segment<T, C>],
    y: O::S,
    sample_step: Option<f64>,
    sample: impl FnMut(T, &O::S),
) -> O::S {
    drive_portable(o, ctl, segs, y, sample_step, sample)
}

#[inline(always)]
fn drive_portable<C, T: Num, O: Ode<T, C>>(
    o: &O,
    ctl: &Controls,
    segs: &[Segment<T, C>],
    mut y: O::S,
    sample_step: Option<f64>,
    mut sample: impl FnMut(T, &O::S),
) -> O::S {
    let cols = match ctl.method {
        Method::Gbs(k) => k.clamp(1, 4),
        Method::Rk4 => 1,
    };
    let w = gbs_weights(cols);
    if sample_step.is_some() {
        sample(T::from(0.0), &y);
    }
    let mut rates = [0.0; MAX_SEGMENTS];
    let bounded = o.turn_rates(segs, &mut rates[..segs.len()]);
    for (si, seg) in segs.iter().enumerate() {
        let len = seg.end - seg.start;
        // closed-form segments take one step (or as many as the sampling asks for)
        let closed = o.closed(seg);
        let mut steps = if closed {
            1
        } else {
            let steps = if bounded {
                // capped: a load far beyond what the tubes carry (hundreds of newtons) must not
                // turn one solve into millions of steps (a finer `max_step` raises the cap)
                (re(len) * rates[si] / ctl.max_step_angle)
                    .min(MAX_ANGLE_STEPS.max((re(len) / ctl.max_step).ceil()))
            } else {
                re(len) / ctl.max_step
            };
            steps.ceil().max(1.0) as usize
        };
        if let Some(ds) = sample_step {
            steps = steps.max((re(len) / ds).ceil().max(1.0) as usize);
        }
        let h = len * (1.0 / steps as f64);
        for k in 0..steps {
            if closed {
                o.exact(seg, &mut y, h);
            } else {
                y = match ctl.method {
                    Method::Gbs(_) => gbs_step(o, seg, &y, h, &w, cols),
                    Method::Rk4 => rk4_step(o, seg, &y, h),
                };
            }
            if sample_step.is_some() {
                let s = seg.start + len * ((k + 1) as f64 / steps as f64);
                sample(s, &y);
            }
        }
    }
    y
}

fn empty_segments<C: Num, T: Num>() -> [Segment<T, C>; MAX_SEGMENTS] {
    [Segment {
        start: T::from(0.0),
        end: T::from(0.0),
        n_present: 0,
        curved: 0,
        kb_sum: C::from(1.0),
    }; MAX_SEGMENTS]
}

/// Integrates the full state (load-free or loaded) from s = 0 to the tip, for any robot.
/// `sample(s, state)` (`s` with its derivatives when `T` is dual) is called at s = 0, after
/// every step and at the tip when `sample_step` is `Some(step)` (steps are then at most `step`
/// long, also on closed-form segments). Does not allocate.
pub(crate) fn integrate<C: Num, T: Scalar<C>>(
    c: &Consts<C>,
    ctl: &Controls,
    mode: Mode,
    x: &Inputs<T>,
    sample_step: Option<f64>,
    sample: impl FnMut(T, &State<T>),
) -> State<T> {
    integrate_n::<C, T, MAX_TUBES>(c, ctl, mode, x, sample_step, sample)
}

/// As [`integrate`], with the state sized for `N` tubes: `N` must be the robot's tube count
/// (or `MAX_TUBES`, which serves any robot).
pub(crate) fn integrate_n<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    ctl: &Controls,
    mode: Mode,
    x: &Inputs<T>,
    sample_step: Option<f64>,
    sample: impl FnMut(T, &State<T, N>),
) -> State<T, N> {
    let mut segs = empty_segments();
    let ns = segments(c, &x.beta, &mut segs);
    let o = FullOde::<T, C, N>::new(c, ctl, mode, x);
    drive(
        &o,
        ctl,
        &segs[..ns],
        initial_state::<C, T, N>(c, mode, x),
        sample_step,
        sample,
    )
}

/// Integrates only torsion and relative rotations (load-free) to the tip, with the state sized
/// for `N` tubes (the robot's count, or `MAX_TUBES`). Does not allocate.
pub(crate) fn integrate_torsion<C: Num, T: Scalar<C>, const N: usize>(
    c: &Consts<C>,
    ctl: &Controls,
    x: &Inputs<T>,
) -> Tors<T, N> {
    let mut segs = empty_segments();
    let ns = segments(c, &x.beta, &mut segs);
    let o = TorsionOde::<C, N> {
        c,
        closed_form: ctl.closed_form,
    };
    drive(
        &o,
        ctl,
        &segs[..ns],
        initial_torsion::<C, T, N>(c, x),
        None,
        |_, _| {},
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;

    /// Inputs of a loaded integration of the Table I robot, tip force and moment included.
    fn loaded_inputs() -> Inputs<f64> {
        let mut x = Inputs::zeros();
        x.beta[..3].copy_from_slice(&[-0.25, -0.2, -0.1]);
        x.theta[..3].copy_from_slice(&[0.3, -0.5, 1.0]);
        x.psi[..3].copy_from_slice(&[0.7, -1.3, 2.1]);
        x.m0 = [0.8, -2.5];
        x.force = [0.2, -0.35, 0.1];
        x.moment = [0.004, 0.01, -0.006];
        x
    }

    /// The dual entries of a state: torsions, relative rotations, frame, position, moment.
    fn dual_fields<const D: usize, const N: usize>(
        y: &State<Dual<D>, N>,
    ) -> impl Iterator<Item = &Dual<D>> {
        y.uz.iter()
            .chain(&y.rc)
            .chain(&y.rs)
            .chain(y.r.iter().flatten())
            .chain(&y.p)
            .chain(&y.m)
    }

    /// The loaded state integrated by both code paths of [`drive`], with 5 derivative
    /// directions (the loaded Newton iteration's), `(path, derivatives)` flattened.
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    fn both_paths(
        c: &Consts,
        mode: Mode,
        x: &Inputs<Dual<5>>,
        sample_step: Option<f64>,
    ) -> (Vec<f64>, Vec<f64>) {
        let ctl = crate::ivp::controls(&crate::ModelSettings::default());
        let mut segs = empty_segments();
        let ns = segments(c, &x.beta, &mut segs);
        let o = FullOde::<Dual<5>, f64, MAX_TUBES>::new(c, &ctl, mode, x);
        let flat = |y: &State<Dual<5>>, out: &mut Vec<f64>| {
            for v in dual_fields(y) {
                out.push(v.re);
                out.extend(v.eps);
            }
            out.extend(y.theta);
            out.push(y.energy);
        };
        let y0 = initial_state::<f64, Dual<5>, MAX_TUBES>(c, mode, x);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let ya = drive_portable(&o, &ctl, &segs[..ns], y0, sample_step, |s, y| {
            a.push(s.re);
            flat(y, &mut a);
        });
        flat(&ya, &mut a);
        // SAFETY: only called when the CPU has AVX2
        let yb = unsafe {
            drive_avx2(&o, &ctl, &segs[..ns], y0, sample_step, |s, y| {
                b.push(s.re);
                flat(y, &mut b);
            })
        };
        flat(&yb, &mut b);
        (a, b)
    }

    /// Steps and a tip force without derivatives are multiplied by their values alone
    /// ([`Num::is_const`]); with derivatives in other directions (the lengths and the force
    /// lifted too) the full dual products run. Both give the same values and the same
    /// derivatives in the shared directions, in every mode.
    #[test]
    fn constant_steps_and_forces_give_what_the_dual_products_give() {
        let robot = Robot::khadem2020();
        let c = &robot.consts;
        let ctl = crate::ivp::controls(&crate::ModelSettings::default());
        let x = loaded_inputs();
        // psi and m0 only: constant steps and force
        let narrow = x.lift::<5>(3, [None, None, Some(0), Some(3), None, None]);
        // the same, then beta and the force: steps and force carry derivatives
        let wide = x.lift::<11>(3, [Some(5), None, Some(0), Some(3), Some(8), None]);
        assert!(narrow.beta[0].is_const() && !wide.beta[0].is_const());
        let mut compared = 0;
        for mode in [Mode::LoadedResidual, Mode::Loaded, Mode::Full] {
            let a = integrate_n::<_, _, 3>(c, &ctl, mode, &narrow, None, |_, _| {});
            let b = integrate_n::<_, _, 3>(c, &ctl, mode, &wide, None, |_, _| {});
            for (u, v) in dual_fields(&a).zip(dual_fields(&b)) {
                assert_eq!(u.re.to_bits(), v.re.to_bits(), "{mode:?}");
                // equal as numbers: a zero derivative may differ in its sign
                assert_eq!(u.eps[..], v.eps[..5], "{mode:?}");
                compared += 1;
            }
            assert_eq!(a.energy.to_bits(), b.energy.to_bits());
            // the wide pass's own directions are there (the tube ends move the torsions)
            assert!(b.uz.iter().any(|v| v.eps[5..].iter().any(|e| *e != 0.0)));
        }
        assert!(compared > 60, "{compared}");
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    #[allow(unsafe_code)]
    fn the_avx2_path_gives_the_portable_paths_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("this CPU has no AVX2: only the portable path exists here");
            return;
        }
        let robot = Robot::khadem2020();
        let c = &robot.consts;
        let x = loaded_inputs();
        let xd = x.lift::<5>(3, [None, None, Some(0), Some(3), None, None]);
        let mut compared = 0;
        for (mode, sample_step) in [
            (Mode::LoadedResidual, None),
            (Mode::Loaded, None),
            (Mode::Loaded, Some(0.01)),
            (Mode::Full, None),
            (Mode::Full, Some(0.005)),
        ] {
            let (a, b) = both_paths(c, mode, &xd, sample_step);
            assert!(a.len() > 100 && a.iter().all(|v| v.is_finite()), "{mode:?}");
            let same = a.iter().zip(&b).all(|(u, v)| u.to_bits() == v.to_bits());
            assert!(
                same && a.len() == b.len(),
                "{mode:?} {sample_step:?}: the paths differ"
            );
            compared += a.len();
        }
        // the load-free torsion-only integration (the load-free Newton iteration's)
        let xd = x.lift::<3>(3, [None, None, Some(0), None, None, None]);
        let ctl = crate::ivp::controls(&crate::ModelSettings::default());
        let mut segs = empty_segments();
        let ns = segments(c, &xd.beta, &mut segs);
        let o = TorsionOde::<f64, MAX_TUBES> {
            c,
            closed_form: true,
        };
        let y0 = initial_torsion::<f64, Dual<3>, MAX_TUBES>(c, &xd);
        let ya = drive_portable(&o, &ctl, &segs[..ns], y0, None, |_, _| {});
        // SAFETY: the CPU has AVX2 (checked above)
        let yb = unsafe { drive_avx2(&o, &ctl, &segs[..ns], y0, None, |_, _| {}) };
        for (u, v) in ya
            .uz
            .iter()
            .chain(&ya.rc)
            .chain(&ya.rs)
            .zip(yb.uz.iter().chain(&yb.rc).chain(&yb.rs))
        {
            assert_eq!(u.re.to_bits(), v.re.to_bits());
            for (p, q) in u.eps.iter().zip(&v.eps) {
                assert_eq!(p.to_bits(), q.to_bits());
            }
            compared += 4;
        }
        assert!(compared > 2000, "{compared} values compared");
    }
}
