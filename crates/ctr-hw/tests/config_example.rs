//! The example hardware TOML parses, validates, and equals the built-in six-axis example.

use ctr_hw::{HardwareConfig, InterfaceConfig};
use std::path::Path;

#[test]
fn example_hardware_toml_parses() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config-examples/hardware.toml");
    let cfg = HardwareConfig::load(&p).unwrap();
    assert_eq!(cfg.axes.len(), 6);
    let expected = HardwareConfig::six_axis_example(InterfaceConfig::Socketcan {
        name: "can0".into(),
    });
    assert_eq!(cfg, expected);
    let scale = cfg.axes[1].scale().unwrap();
    assert_eq!(scale.to_inc(1, 0.002).unwrap(), 4096);
}

#[test]
fn toml_errors_name_file_line_and_field() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config-examples/hardware.toml");
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("lead_m_per_rev = 0.002       # 2 mm", "lead_mm = 2 #");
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
    assert!(e.contains("axes[1].gear_ratio"), "{e}");
}
