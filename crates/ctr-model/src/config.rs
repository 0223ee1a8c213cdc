//! Robot descriptions as they are written in TOML files.
//!
//! Every length is in metres, curvature in 1/m, moduli in pascal, angles in radians, rates
//! per second. The structs here are plain data; [`crate::Robot::new`] validates them.

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// One tube as described in a robot file. Tube 1 is the innermost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TubeConfig {
    /// A name for messages (default: `tube<i>`).
    #[serde(default)]
    pub name: Option<String>,
    /// Inner radius (m). Must be >= 0 and < `outer_radius_m`.
    pub inner_radius_m: f64,
    /// Outer radius (m). Must be > `inner_radius_m`.
    pub outer_radius_m: f64,
    /// Length of the straight proximal part (m), >= 0.
    pub straight_length_m: f64,
    /// Length of the precurved distal part (m), >= 0; straight + curved > 0.
    pub curved_length_m: f64,
    /// Precurvature about the tube's material x-axis on the curved part (1/m), default 0.
    #[serde(default)]
    pub curvature_x_1_m: f64,
    /// Precurvature about the material y-axis on the curved part (1/m), default 0
    /// (a generalisation; the paper's tubes have 0).
    #[serde(default)]
    pub curvature_y_1_m: f64,
    /// Young's modulus (Pa), > 0.
    pub youngs_modulus_pa: f64,
    /// Shear modulus (Pa), > 0.
    pub shear_modulus_pa: f64,
}

/// Joint limits of the actuation unit, used by the controllers (the model itself only enforces
/// the kinematic ordering of [`crate::Robot::check_joints`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// Most retracted base position per tube, `beta_i >= min_base_m[i]` (m, <= 0). Default:
    /// minus the tube's total length (tube fully behind the entry).
    #[serde(default)]
    pub min_base_m: Option<Vec<f64>>,
    /// The outermost tube's base stays this far behind the entry point:
    /// `beta_N <= -entry_margin_m` (m, >= 0). Default 0.005.
    #[serde(default = "default_entry_margin")]
    pub entry_margin_m: f64,
    /// Minimum gap between neighbouring carriages: `beta_i + collar_gap_m <= beta_{i+1}` (m, >= 0).
    /// Default 0.010.
    #[serde(default = "default_collar_gap")]
    pub collar_gap_m: f64,
    /// Minimum distance between the distal ends of neighbouring tubes:
    /// `beta_i + L_i >= beta_{i+1} + L_{i+1} + tip_gap_m` (m, >= 0). Default 0.001.
    #[serde(default = "default_tip_gap")]
    pub tip_gap_m: f64,
    /// Maximum translation speed of every carriage (m/s, > 0). Default 0.01.
    #[serde(default = "default_v_trans")]
    pub max_translation_rate_m_s: f64,
    /// Maximum rotation speed of every tube (rad/s, > 0). Default 1.0.
    #[serde(default = "default_v_rot")]
    pub max_rotation_rate_rad_s: f64,
    /// Optional rotation range per tube `[min, max]` (rad); absent means unlimited.
    #[serde(default)]
    pub rotation_range_rad: Option<Vec<[f64; 2]>>,
}

fn default_entry_margin() -> f64 {
    0.005
}
fn default_collar_gap() -> f64 {
    0.010
}
fn default_tip_gap() -> f64 {
    0.001
}
fn default_v_trans() -> f64 {
    0.01
}
fn default_v_rot() -> f64 {
    1.0
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            min_base_m: None,
            entry_margin_m: default_entry_margin(),
            collar_gap_m: default_collar_gap(),
            tip_gap_m: default_tip_gap(),
            max_translation_rate_m_s: default_v_trans(),
            max_rotation_rate_rad_s: default_v_rot(),
            rotation_range_rad: None,
        }
    }
}

/// A whole robot description: the tubes (innermost first) and the joint limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// A name for messages and logs.
    #[serde(default)]
    pub name: Option<String>,
    /// The tubes, innermost (tube 1) first; 1 to 6 of them.
    pub tubes: Vec<TubeConfig>,
    /// Joint limits for the controllers.
    #[serde(default)]
    pub limits: LimitsConfig,
}

impl Default for RobotConfig {
    /// The robot of Khadem et al. (T-RO 2020), Table I, with the project's default limits.
    fn default() -> Self {
        RobotConfig::khadem2020()
    }
}

impl RobotConfig {
    /// The three-tube robot of Khadem et al. (T-RO 2020), Table I, exactly as printed, with
    /// the joint limits shipped in `config/robots/khadem2020.toml`.
    pub fn khadem2020() -> Self {
        let tube =
            |name: &str, ri: f64, ro: f64, ls: f64, lc: f64, k: f64, e: f64, g: f64| TubeConfig {
                name: Some(name.to_string()),
                inner_radius_m: ri,
                outer_radius_m: ro,
                straight_length_m: ls,
                curved_length_m: lc,
                curvature_x_1_m: k,
                curvature_y_1_m: 0.0,
                youngs_modulus_pa: e,
                shear_modulus_pa: g,
            };
        RobotConfig {
            name: Some("khadem2020".to_string()),
            tubes: vec![
                // SI literals, so that the shipped TOML file parses to exactly these numbers
                tube(
                    "inner", 0.35e-3, 0.55e-3, 0.431, 0.103, 21.3, 10.25e9, 18.79e9,
                ),
                tube(
                    "middle", 0.70e-3, 0.90e-3, 0.330, 0.113, 13.1, 68.6e9, 11.53e9,
                ),
                tube(
                    "outer", 1.00e-3, 1.20e-3, 0.174, 0.134, 3.5, 16.96e9, 14.25e9,
                ),
            ],
            limits: LimitsConfig {
                min_base_m: Some(vec![-0.500, -0.400, -0.280]),
                ..LimitsConfig::default()
            },
        }
    }

    /// Parses a TOML robot description. `source_name` (a path or `<string>`) goes into errors,
    /// which name the line, column and field.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| ModelError::Parse {
            what: "robot description",
            source_name: source_name.to_string(),
            message: describe_toml_error(text, &e),
        })
    }

    /// Reads and parses a TOML robot description from a file (not validated: see
    /// [`crate::Robot::new`], or use [`crate::Robot::from_toml_file`]).
    pub fn from_toml_file(path: impl AsRef<std::path::Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = read_description(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The description as TOML text (round-trips through [`RobotConfig::from_toml_str`]).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# serialisation failed: {e}\n"))
    }
}

/// Reads a robot description file.
pub(crate) fn read_description(path: &std::path::Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| ModelError::Io {
        what: "robot description",
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// One step of a path into a TOML document.
enum Key<'a> {
    Name(&'a str),
    Index(usize),
}

/// The byte offset where the value at `path` is written in `text`, or where its nearest
/// written ancestor starts (for a value left at its default).
fn span_of(text: &str, path: &[Key<'_>]) -> usize {
    use toml::de::{DeTable, DeValue};
    let Ok(root) = DeTable::parse(text) else {
        return 0;
    };
    let mut at = root.span().start;
    let mut cur: Option<&DeValue<'_>> = None;
    let mut table: Option<&DeTable<'_>> = Some(root.get_ref());
    for key in path {
        let next = match (key, table, cur) {
            (Key::Name(k), Some(t), _) => t.get(*k),
            (Key::Index(i), _, Some(DeValue::Array(a))) => a.get(*i),
            _ => None,
        };
        let Some(v) = next else { break };
        at = v.span().start;
        cur = Some(v.get_ref());
        table = match v.get_ref() {
            DeValue::Table(t) => Some(t),
            _ => None,
        };
    }
    at
}

/// Adds the file, line and column of the offending value to the value errors of
/// [`crate::Robot::new`] (tube fields `tubes[i].field`, limits `limits.field[i]`).
pub(crate) fn locate(e: ModelError, text: &str, source_name: &str) -> ModelError {
    let location = |path: &[Key<'_>]| {
        let offset = span_of(text, path).min(text.len());
        let before = &text[..offset];
        let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
        Some(Box::new(crate::error::SourceLocation {
            source_name: source_name.to_string(),
            line: before.matches('\n').count() + 1,
            column: before[line_start..].chars().count() + 1,
        }))
    };
    match e {
        ModelError::InvalidTube {
            tube,
            name,
            field,
            value,
            constraint,
            ..
        } => {
            let at = location(&[Key::Name("tubes"), Key::Index(tube - 1), Key::Name(field)]);
            ModelError::InvalidTube {
                tube,
                name,
                field,
                value,
                constraint,
                at,
            }
        }
        ModelError::InvalidLimit {
            field,
            value,
            constraint,
            ..
        } => {
            // `min_base_m[2]` is the second entry of the array `min_base_m`
            let (name, index) = match field.split_once('[') {
                Some((name, rest)) => (
                    name,
                    rest.trim_end_matches(']')
                        .parse::<usize>()
                        .ok()
                        .and_then(|i| i.checked_sub(1)),
                ),
                None => (field.as_str(), None),
            };
            let mut path = vec![Key::Name("limits"), Key::Name(name)];
            path.extend(index.map(Key::Index));
            let at = location(&path);
            ModelError::InvalidLimit {
                field,
                value,
                constraint,
                at,
            }
        }
        other => other,
    }
}

/// Formats a TOML error the one way the whole stack does: the toml crate's own report
/// (`TOML parse error at line L, column C`, the offending line with a caret under the value, then
/// the parser's message, which names the field), without its trailing newline. The parser counts
/// lines and columns from its own span and the error holds the document, so `text` (the
/// document) is not read; it stays for the callers.
pub fn describe_toml_error(text: &str, e: &toml::de::Error) -> String {
    let _ = text;
    e.to_string().trim_end().to_owned()
}

#[cfg(test)]
mod tests {
    use crate::{ModelError, Robot, SourceLocation};

    const SHIPPED: &str = include_str!("../../../config/robots/khadem2020.toml");

    /// The 1-based line of the first line of `text` that starts with `prefix`.
    fn line_of(text: &str, prefix: &str) -> usize {
        text.lines().position(|l| l.starts_with(prefix)).unwrap() + 1
    }

    #[test]
    fn toml_errors_are_the_parsers_report_with_its_line_and_column() {
        // an unknown field at column 1 of line 3 (a hand count of the lines before the span
        // said line 2 here), and a bad value further in
        let text = "name = \"x\"\n# a comment\nnmae = 1\n";
        let e = toml::from_str::<toml::Table>("a = 1\nb = \n").unwrap_err();
        let d = super::describe_toml_error("a = 1\nb = \n", &e);
        assert!(d.starts_with("TOML parse error at line 2, column 5"), "{d}");
        assert!(!d.ends_with('\n'), "{d:?}");
        let e = Robot::from_toml_str(text, "r.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("r.toml: TOML parse error at line 3, column 1"),
            "{e}"
        );
        assert!(e.contains("nmae"), "{e}");
    }

    #[test]
    fn value_errors_name_the_file_and_line() {
        // a modulus written in GPa, in the second tube
        let bad = SHIPPED.replacen("youngs_modulus_pa = 68.6e9", "youngs_modulus_pa = 68.6", 1);
        let e = Robot::from_toml_str(&bad, "robots/bad.toml").unwrap_err();
        let line = line_of(&bad, "youngs_modulus_pa = 68.6");
        match &e {
            ModelError::InvalidTube {
                tube: 2,
                field: "youngs_modulus_pa",
                at: Some(at),
                ..
            } => {
                let SourceLocation {
                    source_name,
                    line: l,
                    column,
                } = &**at;
                assert_eq!((source_name.as_str(), *l), ("robots/bad.toml", line));
                assert_eq!(*column, "youngs_modulus_pa = ".len() + 1);
            }
            other => panic!("{other:?}"),
        }
        let text = e.to_string();
        assert!(
            text.starts_with(&format!(
                "robot description robots/bad.toml, line {line}, column"
            )),
            "{text}"
        );
        assert!(text.contains("tube 2 (middle)"), "{text}");

        // the third entry of a limits array
        let bad = SHIPPED.replacen("[-0.500, -0.400, -0.280]", "[-0.500, -0.400, 0.1]", 1);
        let e = Robot::from_toml_str(&bad, "b.toml")
            .unwrap_err()
            .to_string();
        let line = line_of(&bad, "min_base_m");
        assert!(e.contains(&format!("b.toml, line {line}, column ")), "{e}");
        assert!(e.contains("min_base_m[3]"), "{e}");

        // a file: its path
        let dir = std::env::temp_dir().join(format!("ctr-model-locate-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("robot.toml");
        std::fs::write(&path, SHIPPED.replacen("0.431", "1e300", 1)).unwrap();
        let e = Robot::from_toml_file(&path).unwrap_err().to_string();
        let line = line_of(SHIPPED, "straight_length_m = 0.431");
        assert!(
            e.contains(&format!("{}, line {line}, column", path.display()))
                && e.contains("straight_length_m"),
            "{e}"
        );
        // a description built in code has no location
        let mut cfg = crate::RobotConfig::khadem2020();
        cfg.tubes[0].youngs_modulus_pa = 1.0;
        let e = Robot::new(cfg).unwrap_err().to_string();
        assert!(e.starts_with("tube 1 (inner)"), "{e}");
    }
}
