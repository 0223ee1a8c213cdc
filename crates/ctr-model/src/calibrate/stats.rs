//! Student's t distribution for confidence intervals (log-gamma by the Lanczos series, the
//! regularised incomplete beta function by its continued fraction, the quantile by bisection).
//!
//! The statistics of a fit ([`statistics`]): covariance, standard errors and confidence
//! intervals, and the identifiability analysis (singular values of the column-normalised
//! Jacobian, null directions, warnings).

use nalgebra::{DMatrix, DVector};

use super::model;
use super::report::{FittedParameter, Identifiability, NullDirection};
use super::settings::{CalibrationSettings, ParameterKind, Spec};

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, 9 terms; relative error about 1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta function (modified Lentz).
fn beta_cf(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..500 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// Regularised incomplete beta function I_x(a, b).
fn inc_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    let front = ln_front.exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_cf(a, b, x) / a
    } else {
        1.0 - front * beta_cf(b, a, 1.0 - x) / b
    }
}

/// Cumulative distribution function of Student's t with `dof` degrees of freedom.
fn student_t_cdf(t: f64, dof: f64) -> f64 {
    let tail = 0.5 * inc_beta(0.5 * dof, 0.5, dof / (dof + t * t));
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The `p`-quantile of Student's t distribution with `dof > 0` degrees of freedom (e.g.
/// `student_t_quantile(0.975, 10.0)` = 2.228). NaN outside `0 < p < 1` or for `dof <= 0`.
pub fn student_t_quantile(p: f64, dof: f64) -> f64 {
    if !(p > 0.0 && p < 1.0 && dof > 0.0) {
        return f64::NAN;
    }
    if p == 0.5 {
        return 0.0;
    }
    if p < 0.5 {
        return -student_t_quantile(1.0 - p, dof);
    }
    // bracket, then bisection (the cdf is monotone)
    let (mut lo, mut hi) = (0.0, 1.0);
    while student_t_cdf(hi, dof) < p {
        lo = hi;
        hi *= 2.0;
        if hi > 1e300 {
            return f64::INFINITY;
        }
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_cdf(mid, dof) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-13 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

pub(super) struct Stats {
    pub(super) parameters: Vec<FittedParameter>,
    pub(super) identifiability: Identifiability,
    pub(super) residual_scale: f64,
    pub(super) dof: usize,
    pub(super) warnings: Vec<String>,
}

pub(super) fn statistics(
    specs: &[Spec],
    x: &DVector<f64>,
    lo: &DVector<f64>,
    hi: &DVector<f64>,
    fin: &model::Evaluation,
    jac: &DMatrix<f64>,
    settings: &CalibrationSettings,
) -> Stats {
    let np = specs.len();
    let mut warnings = Vec::new();
    let at_bound: Vec<bool> = (0..np)
        .map(|k| {
            let tol = 1e-9 * (hi[k] - lo[k]);
            x[k] <= lo[k] + tol || x[k] >= hi[k] - tol
        })
        .collect();
    let free: Vec<usize> = (0..np).filter(|&k| !at_bound[k]).collect();
    let nf = free.len();
    let m = jac.nrows();
    // column-normalised Jacobian of the parameters not at a bound, padded to at least nf rows
    let norms: Vec<f64> = free.iter().map(|&k| jac.column(k).norm()).collect();
    let mut js = DMatrix::<f64>::zeros(m.max(nf), nf);
    for (c, &k) in free.iter().enumerate() {
        let s = if norms[c] > 0.0 { 1.0 / norms[c] } else { 0.0 };
        for i in 0..m {
            js[(i, c)] = jac[(i, k)] * s;
        }
    }
    let mut rank = 0;
    let mut rel_sv = Vec::new();
    let mut null_dirs = Vec::new();
    let mut identifiable = vec![true; np];
    let mut cov = DMatrix::<f64>::zeros(nf, nf);
    if nf > 0 {
        let svd = js.clone().svd(false, true);
        let sv = svd.singular_values.clone();
        let v_t = svd.v_t.clone().unwrap_or_else(|| DMatrix::identity(nf, nf));
        let smax = sv.iter().copied().fold(0.0, f64::max);
        for i in 0..nf {
            let rel = if smax > 0.0 { sv[i] / smax } else { 0.0 };
            rel_sv.push(rel);
            let v = v_t.row(i).transpose();
            if rel > settings.rank_tolerance {
                rank += 1;
                // covariance (of x) contribution of this direction: w w^T / sigma^2, w = v / norm
                let w = DVector::from_iterator(
                    nf,
                    (0..nf).map(|c| if norms[c] > 0.0 { v[c] / norms[c] } else { 0.0 }),
                );
                cov += &w * w.transpose() / (sv[i] * sv[i]);
            } else {
                // the direction as relative changes (E, G, curvature) or in scaled units,
                // largest weight 1
                let dx: Vec<f64> = (0..nf)
                    .map(|c| {
                        let s = &specs[free[c]];
                        let dx = if norms[c] > 0.0 {
                            v[c] / norms[c]
                        } else {
                            v[c]
                        };
                        let value = s.nominal + s.scale * x[free[c]];
                        let relative = matches!(
                            s.kind,
                            ParameterKind::YoungsModulus
                                | ParameterKind::ShearModulus
                                | ParameterKind::Curvature
                        );
                        if relative && value != 0.0 {
                            dx * s.scale / value.abs()
                        } else {
                            dx
                        }
                    })
                    .collect();
                let big = dx.iter().fold(0.0f64, |a, b| a.max(b.abs())).max(1e-300);
                let mut parameters = Vec::new();
                for c in 0..nf {
                    if v[c].abs() >= 0.05 {
                        identifiable[free[c]] = false;
                    }
                    let w = dx[c] / big;
                    if w.abs() >= 0.05 || v[c].abs() >= 0.05 {
                        parameters.push((specs[free[c]].name.clone(), w));
                    }
                }
                null_dirs.push(NullDirection {
                    relative_singular_value: rel,
                    parameters,
                });
            }
        }
    }
    let dof = fin.independent_residuals.saturating_sub(rank);
    let ssr = fin.residuals.norm_squared();
    let s2 = if dof > 0 { ssr / dof as f64 } else { f64::NAN };
    let tq = if dof > 0 {
        student_t_quantile(0.5 + 0.5 * settings.confidence_level, dof as f64)
    } else {
        f64::NAN
    };
    if dof == 0 {
        warnings.push(
            "the data have no redundancy (no more independent residuals than parameters): no \
             standard errors"
                .to_string(),
        );
    }
    let mut parameters = Vec::with_capacity(np);
    for (k, s) in specs.iter().enumerate() {
        let value = s.nominal + s.scale * x[k];
        let c = free.iter().position(|&f| f == k);
        let se = match c {
            Some(c) if identifiable[k] && s2.is_finite() => {
                Some(s.scale * (s2 * cov[(c, c)]).max(0.0).sqrt())
            }
            _ => None,
        };
        if at_bound[k] {
            warnings.push(format!(
                "{} ended at a bound ({:.6e} {}): widen the bounds or fix it",
                s.name,
                value,
                s.kind.unit()
            ));
        }
        parameters.push(FittedParameter {
            parameter: s.kind,
            tube: s.kind.is_tube_parameter().then_some(s.tube + 1),
            name: s.name.clone(),
            unit: s.kind.unit().to_string(),
            initial: s.nominal,
            value,
            bounds: [s.lo, s.hi],
            standard_error: se,
            confidence_interval: se.map(|e| [value - tq * e, value + tq * e]),
            at_bound: at_bound[k],
            identifiable: identifiable[k],
        });
    }
    for d in &null_dirs {
        let combo: Vec<String> = d
            .parameters
            .iter()
            .map(|(n, w)| format!("{w:+.3} {n}"))
            .collect();
        warnings.push(format!(
            "parameters not identifiable from these data: changing them together as ({}) does \
             not change the residuals (relative singular value {:.1e}); fix one of them, or add \
             data that separate them (e.g. tip loads for a common scale of E and G)",
            combo.join(", "),
            d.relative_singular_value
        ));
    }
    // strong correlations between identifiable parameters
    for a in 0..nf {
        for b in (a + 1)..nf {
            let (ka, kb) = (free[a], free[b]);
            if !(identifiable[ka] && identifiable[kb]) {
                continue;
            }
            let rho = cov[(a, b)] / (cov[(a, a)] * cov[(b, b)]).sqrt();
            if rho.abs() > 0.999 {
                warnings.push(format!(
                    "{} and {} are strongly correlated (correlation {rho:.4}): the data hardly \
                     separate them",
                    specs[ka].name, specs[kb].name
                ));
            }
        }
    }
    Stats {
        parameters,
        identifiability: Identifiability {
            rank,
            n_parameters: nf,
            relative_singular_values: rel_sv,
            null_directions: null_dirs,
        },
        residual_scale: s2.sqrt(),
        dof,
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_tables() {
        // two-sided 95% and 99% points from standard tables
        let cases = [
            (0.975, 1.0, 12.706),
            (0.975, 2.0, 4.303),
            (0.975, 5.0, 2.571),
            (0.975, 10.0, 2.228),
            (0.975, 30.0, 2.042),
            (0.995, 10.0, 3.169),
            (0.975, 1e7, 1.960),
            (0.95, 20.0, 1.725),
        ];
        for (p, dof, t) in cases {
            let q = student_t_quantile(p, dof);
            assert!((q - t).abs() < 1.5e-3, "t({p}, {dof}) = {q}, table {t}");
        }
        assert_eq!(student_t_quantile(0.5, 3.0), 0.0);
        assert!((student_t_quantile(0.025, 10.0) + 2.228).abs() < 1e-3);
        assert!(student_t_quantile(1.0, 3.0).is_nan());
        assert!(student_t_quantile(0.9, 0.0).is_nan());
    }

    #[test]
    fn ln_gamma_matches_factorials() {
        let mut f = 1.0f64;
        for n in 1..20 {
            f *= n as f64;
            assert!((ln_gamma(n as f64 + 1.0) - f.ln()).abs() < 1e-12 * f.ln().max(1.0));
        }
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
    }
}
