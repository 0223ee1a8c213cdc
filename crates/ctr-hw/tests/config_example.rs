//! The shipped hardware TOMLs (`config/hardware/*.toml`, the annotated examples of every field)
//! parse and validate, and a parse or value error names the file, the line and the field.

use ctr_hw::{AxisKind, HardwareConfig, InterfaceConfig};
use std::path::{Path, PathBuf};

fn shipped(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/hardware")
        .join(name)
}

#[test]
fn every_shipped_hardware_toml_parses_and_validates() {
    let dir = shipped("");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "toml") {
            let cfg = HardwareConfig::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert_eq!(cfg.axes.len(), 6, "{}", p.display());
            n += 1;
        }
    }
    assert!(n >= 2, "no hardware files in {}", dir.display());
}

#[test]
fn robot_pc_file_is_six_epos4_on_can0() {
    let cfg = HardwareConfig::load(&shipped("robot-pc-epos4.toml")).unwrap();
    assert_eq!(
        cfg.interface,
        InterfaceConfig::Socketcan {
            name: "can0".into()
        }
    );
    let kinds: Vec<AxisKind> = cfg.axes.iter().map(|a| a.kind).collect();
    assert_eq!(&kinds[..3], &[AxisKind::Translation; 3]);
    assert_eq!(&kinds[3..], &[AxisKind::Rotation; 3]);
    // 2 mm lead screw, 4096 increments per turn: one turn per 2 mm
    let scale = cfg.axes[0].scale().unwrap();
    assert_eq!(scale.to_inc(1, 0.002).unwrap(), 4096);
}

#[test]
fn toml_errors_name_file_line_and_field() {
    let p = shipped("robot-pc-epos4.toml");
    let text =
        std::fs::read_to_string(&p)
            .unwrap()
            .replacen("lead_m_per_rev = 0.002", "lead_mm = 2", 1);
    let e = HardwareConfig::from_toml_str(&text, "hardware.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("hardware.toml") && e.contains("lead_mm") && e.contains("line"),
        "{e}"
    );
    let text =
        std::fs::read_to_string(&p)
            .unwrap()
            .replacen("gear_ratio = 1.0", "gear_ratio = -1.0", 1);
    let e = HardwareConfig::from_toml_str(&text, "hardware.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("axes[0].gear_ratio"), "{e}");
}

#[test]
fn axis_fields_written_without_units_still_load() {
    // the names before the units were added to them
    let old = std::fs::read_to_string(shipped("robot-pc-epos4.toml"))
        .unwrap()
        .replace("position_min_m_or_rad", "position_min")
        .replace("position_max_m_or_rad", "position_max")
        .replace("max_speed_m_or_rad_per_s", "max_speed")
        .replace("max_acceleration_m_or_rad_per_s2", "max_acceleration")
        .replace(
            "quick_stop_deceleration_m_or_rad_per_s2",
            "quick_stop_deceleration",
        )
        .replace("following_error_window_m_or_rad", "following_error_window");
    assert!(!old.contains("_m_or_rad"));
    let new = HardwareConfig::load(&shipped("robot-pc-epos4.toml")).unwrap();
    assert_eq!(
        HardwareConfig::from_toml_str(&old, "old.toml").unwrap(),
        new
    );
}
