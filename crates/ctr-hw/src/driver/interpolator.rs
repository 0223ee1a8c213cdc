//! The host-side CSP interpolator (timed waypoints, sampled at each SYNC).

use std::time::Duration;

/// Host-side CSP interpolator: timed waypoints (fixed capacity 64), linearly interpolated at each SYNC.
#[derive(Debug, Clone)]
pub struct CspInterpolator {
    pts: [(Duration, f64); 64],
    len: usize,
}

impl Default for CspInterpolator {
    fn default() -> Self {
        CspInterpolator {
            pts: [(Duration::ZERO, 0.0); 64],
            len: 0,
        }
    }
}

impl CspInterpolator {
    /// Clears all waypoints.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds a waypoint (position in increments) at time `t`; later waypoints are discarded first (a new
    /// horizon replaces the old one from `t` on). When full, the oldest is dropped. No allocation.
    pub fn push(&mut self, t: Duration, inc: f64) {
        while self.len > 0 && self.pts[self.len - 1].0 >= t {
            self.len -= 1;
        }
        if self.len == self.pts.len() {
            self.pts.copy_within(1.., 0);
            self.len -= 1;
        }
        self.pts[self.len] = (t, inc);
        self.len += 1;
    }

    /// The interpolated position at `t` (holds the first/last waypoint outside the range); `None` when empty.
    /// Drops waypoints that are no longer needed.
    pub fn sample(&mut self, t: Duration) -> Option<f64> {
        if self.len == 0 {
            return None;
        }
        // Keep one waypoint at or before t.
        let mut k = 0;
        while k + 1 < self.len && self.pts[k + 1].0 <= t {
            k += 1;
        }
        if k > 0 {
            self.pts.copy_within(k..self.len, 0);
            self.len -= k;
        }
        let (t0, p0) = self.pts[0];
        if t <= t0 || self.len == 1 {
            return Some(p0);
        }
        let (t1, p1) = self.pts[1];
        let a = (t - t0).as_secs_f64() / (t1 - t0).as_secs_f64().max(1e-9);
        Some(p0 + (p1 - p0) * a.clamp(0.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolator_is_linear_and_holds() {
        let ms = Duration::from_millis;
        let mut c = CspInterpolator::default();
        assert_eq!(c.sample(ms(0)), None);
        c.push(ms(0), 0.0);
        c.push(ms(150), 150.0);
        c.push(ms(300), 0.0);
        assert_eq!(c.sample(ms(0)), Some(0.0));
        assert!((c.sample(ms(10)).unwrap() - 10.0).abs() < 1e-9);
        assert!((c.sample(ms(200)).unwrap() - 100.0).abs() < 1e-9);
        assert_eq!(c.sample(ms(400)), Some(0.0));
        // A new horizon replaces later points.
        c.push(ms(400), 5.0);
        c.push(ms(350), 7.0);
        assert_eq!(c.sample(ms(1000)), Some(7.0));
        for k in 0..100 {
            c.push(ms(1000 + k), k as f64);
        }
        assert_eq!(c.sample(ms(5000)), Some(99.0));
    }
}
