//! Pairing the files of two image directories by frame key (see [`frame_key`] for the rule).

use super::IMAGE_EXTENSIONS;
use crate::error::TrackError;
use std::cmp::Ordering;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Tokens naming a camera in a file stem; [`frame_key`] removes them (case-insensitive).
pub const SIDE_TOKENS: [&str; 6] = ["left", "right", "l", "r", "cam0", "cam1"];

/// The pairing rule in words, for error messages and docs.
pub const PAIRING_RULE: &str = "files are paired by frame key: the file name without its extension, lower-cased, \
     with a camera token (left, right, l, r, cam0, cam1) between separators (_ - . space) removed, left/right glued \
     to digits (left0001, 0001right) reduced to the digits, and leading zeros of numbers dropped (0007 = 7)";

/// The frame key of a file stem: lower-cased, split at `_`, `-`, `.` and spaces, tokens that name a camera
/// ([`SIDE_TOKENS`]) dropped, `left`/`right` glued to digits (`left0001`, `0001right`) reduced to the digits, the
/// rest joined with `_`, and leading zeros of every run of digits dropped (so `7` pairs with `0007`).
/// `left_0001`, `0001_R`, `frame-0001-cam1` and `Left0001` give `1`, `1`, `frame_1` and `1`; `frame_000001`
/// (what `ctr-track synth` writes in both directories) gives `frame_1`. Allocates the key.
///
/// ```
/// use ctr_track::capture::frame_key;
///
/// assert_eq!(frame_key("left_0007"), "7");
/// assert_eq!(frame_key("7_R"), frame_key("left_0007"));
/// assert_eq!(frame_key("cam1-frame-0012"), "frame_12");
/// assert_ne!(frame_key("Thumbs"), frame_key("frame_000001"));
/// ```
pub fn frame_key(stem: &str) -> String {
    let lower = stem.to_lowercase();
    let mut kept: Vec<&str> = Vec::new();
    for tok in lower.split(['_', '-', '.', ' ']) {
        if SIDE_TOKENS.contains(&tok) {
            continue;
        }
        let glued = ["left", "right"].iter().find_map(|w| {
            let rest = tok.strip_prefix(w).or_else(|| tok.strip_suffix(w))?;
            (!rest.is_empty() && rest.bytes().all(|b| b.is_ascii_digit())).then_some(rest)
        });
        kept.push(glued.unwrap_or(tok));
    }
    kept.retain(|t| !t.is_empty());
    let joined = kept.join("_");
    let mut key = String::with_capacity(joined.len());
    let mut digits = String::new();
    let flush = |digits: &mut String, key: &mut String| {
        if !digits.is_empty() {
            let n = digits.trim_start_matches('0');
            key.push_str(if n.is_empty() { "0" } else { n });
            digits.clear();
        }
    };
    for c in joined.chars() {
        if c.is_ascii_digit() {
            digits.push(c);
        } else {
            flush(&mut digits, &mut key);
            key.push(c);
        }
    }
    flush(&mut digits, &mut key);
    key
}

/// Natural order of keys: runs of digits compare as numbers (`frame_9` < `frame_10`), the rest byte-wise; ties
/// broken by the plain string order.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    fn runs(s: &str) -> impl Iterator<Item = (bool, &str)> {
        let mut rest = s;
        std::iter::from_fn(move || {
            let first = rest.chars().next()?;
            let digit = first.is_ascii_digit();
            let end = rest
                .find(|c: char| c.is_ascii_digit() != digit)
                .unwrap_or(rest.len());
            let (run, tail) = rest.split_at(end);
            rest = tail;
            Some((digit, run))
        })
    }
    let mut ra = runs(a);
    let mut rb = runs(b);
    loop {
        let ord = match (ra.next(), rb.next()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => Ordering::Less,
            (Some(_), None) => Ordering::Greater,
            (Some((true, x)), Some((true, y))) => {
                let (x, y) = (x.trim_start_matches('0'), y.trim_start_matches('0'));
                x.len().cmp(&y.len()).then_with(|| x.cmp(y))
            }
            (Some((_, x)), Some((_, y))) => x.cmp(y),
        };
        if ord != Ordering::Equal {
            return ord;
        }
    }
}

/// The image files of one directory, keyed, and what was ignored.
#[derive(Debug, Default)]
pub(crate) struct Listing {
    /// Frame key -> file, in key order.
    pub files: BTreeMap<String, PathBuf>,
    /// Files left out, with the reason (hidden, not an image, a directory).
    pub ignored: Vec<(PathBuf, &'static str)>,
}

impl Listing {
    /// The files in natural key order.
    pub fn in_order(&self) -> Vec<(&str, &Path)> {
        let mut v: Vec<(&str, &Path)> = self
            .files
            .iter()
            .map(|(k, p)| (k.as_str(), p.as_path()))
            .collect();
        v.sort_by(|a, b| natural_cmp(a.0, b.0));
        v
    }
}

/// Why a directory entry is not a frame, or `None` for an image file.
fn ignore_reason(path: &Path, name: &str) -> Option<&'static str> {
    if name.starts_with('.') {
        return Some("hidden file");
    }
    if !path.is_file() {
        return Some("not a regular file");
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext {
        Some(e) if IMAGE_EXTENSIONS.contains(&e.as_str()) => None,
        _ => Some("not an image file by its extension"),
    }
}

/// Lists `dir`: every non-hidden regular file with an image extension by its frame key; other entries are
/// ignored with a reason. Errors (`camera` names the side): the directory cannot be read, a file name that is
/// not UTF-8, two files with the same key, no image file at all.
pub(crate) fn list_dir(dir: &Path, camera: &'static str) -> Result<Listing, TrackError> {
    let open_err = |detail: String| TrackError::SourceOpen {
        camera,
        source_spec: dir.display().to_string(),
        detail,
    };
    let rd = std::fs::read_dir(dir).map_err(|source| TrackError::Io {
        action: "listing",
        path: dir.to_owned(),
        source,
    })?;
    let mut out = Listing::default();
    for entry in rd {
        let entry = entry.map_err(|source| TrackError::Io {
            action: "listing",
            path: dir.to_owned(),
            source,
        })?;
        let path = entry.path();
        let name = entry.file_name();
        let Some(name) = name.to_str() else {
            if ignore_reason(&path, "x").is_some() {
                out.ignored
                    .push((path, "not an image file by its extension"));
                continue;
            }
            return Err(open_err(format!(
                "{} has a file name that is not UTF-8; rename it (frame keys are built from names)",
                path.display()
            )));
        };
        if let Some(why) = ignore_reason(&path, name) {
            out.ignored.push((path, why));
            continue;
        }
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or(name);
        let key = frame_key(stem);
        if let Some(other) = out.files.get(&key) {
            let (a, b) = if other < &path {
                (other, &path)
            } else {
                (&path, other)
            };
            return Err(open_err(format!(
                "{} and {} have the same frame key {key:?}; keep one ({PAIRING_RULE})",
                a.display(),
                b.display()
            )));
        }
        out.files.insert(key, path);
    }
    out.ignored.sort();
    if out.files.is_empty() {
        return Err(open_err(format!(
            "the directory has no image files (extensions {}; hidden files are skipped)",
            IMAGE_EXTENSIONS.join(", ")
        )));
    }
    Ok(out)
}

/// How many unpaired files an error names before it says "and N more".
const NAMED_IN_ERRORS: usize = 5;

/// Pairs two listings by key, in natural key order. Errors: any file without a partner (both sides listed, each
/// file named with its key, the counts and the rule).
pub(crate) fn pair(
    left: &Listing,
    right: &Listing,
    left_dir: &Path,
    right_dir: &Path,
) -> Result<Vec<(PathBuf, PathBuf)>, TrackError> {
    let alone = |a: &Listing, b: &Listing| -> Vec<(String, PathBuf)> {
        a.in_order()
            .into_iter()
            .filter(|(k, _)| !b.files.contains_key(*k))
            .map(|(k, p)| (k.to_owned(), p.to_owned()))
            .collect()
    };
    let (lonely_l, lonely_r) = (alone(left, right), alone(right, left));
    if lonely_l.is_empty() && lonely_r.is_empty() {
        return Ok(left
            .in_order()
            .into_iter()
            .map(|(k, p)| (p.to_owned(), right.files[k].clone()))
            .collect());
    }
    let describe = |v: &[(String, PathBuf)], other: &Path| {
        let mut s: Vec<String> = v
            .iter()
            .take(NAMED_IN_ERRORS)
            .map(|(k, p)| format!("{} (key {k:?})", p.display()))
            .collect();
        if v.len() > NAMED_IN_ERRORS {
            s.push(format!("and {} more", v.len() - NAMED_IN_ERRORS));
        }
        format!(
            "{} file(s) with no partner in {}: {}",
            v.len(),
            other.display(),
            s.join(", ")
        )
    };
    let mut parts = Vec::new();
    if !lonely_l.is_empty() {
        parts.push(describe(&lonely_l, right_dir));
    }
    if !lonely_r.is_empty() {
        parts.push(describe(&lonely_r, left_dir));
    }
    let (camera, spec) = if lonely_l.len() >= lonely_r.len() {
        ("left", left_dir)
    } else {
        ("right", right_dir)
    };
    Err(TrackError::SourceOpen {
        camera,
        source_spec: spec.display().to_string(),
        detail: format!(
            "the image directories do not pair up ({} left, {} right image files): {}; no frame was processed. \
             Remove or rename the files without a partner ({PAIRING_RULE})",
            left.files.len(),
            right.files.len(),
            parts.join("; ")
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_drop_camera_tokens_only() {
        for (stem, key) in [
            ("left_0001", "1"),
            ("0001_R", "1"),
            ("frame-0001-cam1", "frame_1"),
            ("cam0.frame.7", "frame_7"),
            ("Left0001", "1"),
            ("0001right", "1"),
            ("frame_000001", "frame_1"),
            ("frame_000000", "frame_0"),
            ("a0b00c10", "a0b0c10"),
            ("leftover_3", "leftover_3"),
            ("Thumbs", "thumbs"),
            ("left", ""),
            ("img l 12", "img_12"),
        ] {
            assert_eq!(frame_key(stem), key, "{stem}");
        }
    }

    #[test]
    fn natural_order_compares_numbers_as_numbers() {
        let mut v = vec!["f_10", "f_9", "f_010", "f_1", "g", "f_2a", "f_2"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["f_1", "f_2", "f_2a", "f_9", "f_010", "f_10", "g"]);
    }
}
