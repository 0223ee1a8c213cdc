//! `ctr-control tip-send`: replays a CSV of timed tip positions as CTRP UDP datagrams (v1, or
//! authenticated v2 with `--key-file`).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use ctr_hw::udp::{ReplayOptions, TipKey, replay_csv};

/// Arguments of `tip-send`.
#[derive(Args, Debug)]
pub struct TipSendArgs {
    /// CSV with header `time_s,x_m,y_m,z_m` (`#` lines are comments; an empty or `nan`
    /// position sends a "no measurement" datagram).
    #[arg(long)]
    pub csv: PathBuf,
    /// Where to send, e.g. 127.0.0.1:15000.
    #[arg(long)]
    pub to: SocketAddr,
    /// Marker id in the datagrams.
    #[arg(long, default_value_t = 0)]
    pub marker_id: u16,
    /// Time scale: 1 = real time, 2 = twice as slow, 0 = as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// How many times to play the file (>= 1).
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// CTRP v2 key file (hex digits, `#` comment lines): authenticate every datagram with
    /// HMAC-SHA-256. Without it, unauthenticated CTRP v1 is sent.
    #[arg(long)]
    pub key_file: Option<PathBuf>,
    /// Key id of `--key-file` (must match the receiver's `key_id`).
    #[arg(long, default_value_t = 0, requires = "key_file")]
    pub key_id: u32,
}

/// Runs the replay and prints what was sent.
pub fn run(args: &TipSendArgs) -> Result<()> {
    if args.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let key = match &args.key_file {
        Some(p) => Some(
            TipKey::from_file(args.key_id, p)
                .with_context(|| format!("reading the key file {}", p.display()))?,
        ),
        None => None,
    };
    let opts = ReplayOptions {
        marker_id: args.marker_id,
        time_scale: args.time_scale,
        repeat: args.repeat,
        key,
    };
    let report = replay_csv(&args.csv, args.to, &opts)
        .with_context(|| format!("replaying {} to {}", args.csv.display(), args.to))?;
    eprintln!(
        "tip-send: {} {} datagrams to {} ({} without a measurement), session {:#010x}",
        report.sent,
        if args.key_file.is_some() {
            "CTRP v2 (authenticated)"
        } else {
            "CTRP v1"
        },
        args.to,
        report.no_measurement,
        report.session_id
    );
    Ok(())
}
