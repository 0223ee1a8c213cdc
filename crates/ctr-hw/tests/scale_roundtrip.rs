//! Unit conversions round-trip (SI -> increments -> SI within half an increment; increments -> SI -> increments
//! exactly), for rotation and translation axes with arbitrary resolution, gear and lead.

use ctr_hw::AxisScale;
use proptest::prelude::*;

proptest! {
    #[test]
    fn rotation_round_trip(res in 1u32..100_000, gear in 0.1f64..200.0, inc in -1_000_000i32..1_000_000) {
        let s = AxisScale::rotation(res, gear).unwrap();
        let si = s.from_inc(inc);
        prop_assert_eq!(s.to_inc(0, si).unwrap(), inc);
        let back = s.from_inc(s.to_inc(0, si + 0.3 / s.inc_per_unit()).unwrap());
        prop_assert!((back - si).abs() <= 0.5 / s.inc_per_unit() + 1e-12);
        let rpm = s.to_rpm(0, 1.0).unwrap();
        prop_assert!((s.from_rpm(f64::from(rpm)) - 1.0).abs() <= s.from_rpm(0.5) + 1e-12);
    }

    #[test]
    fn translation_round_trip(res in 1u32..100_000, gear in 0.1f64..50.0, lead in 0.0005f64..0.05, x in -0.2f64..0.2) {
        let s = AxisScale::translation(res, gear, lead).unwrap();
        let inc = s.to_inc(0, x).unwrap();
        prop_assert!((s.from_inc(inc) - x).abs() <= 0.5 / s.inc_per_unit() + 1e-12);
        prop_assert_eq!(s.to_inc(0, s.from_inc(inc)).unwrap(), inc);
        prop_assert!(s.to_inc(0, f64::NAN).is_err());
    }
}
