//! `rgbn dome-sim`: the dome controller's real logic behind a pseudo-terminal, with
//! fault injection, for trying `rgbn capture --dome serial:PATH` without hardware.
//! Prints the port path as its first stdout line, then serves until killed.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context as _};
use clap::Args;
use serde_json::json;

use rgbn::dome::pty_sim::{PtySim, PtySimOptions};
use rgbn_controller::Config;

#[derive(Debug, Clone, Args)]
pub struct DomeSimArgs {
    /// Number of light channels.
    #[arg(long, default_value_t = 64)]
    pub channels: u16,
    /// Fraction of bytes (each direction) to garble, 0..=1.
    #[arg(long, default_value_t = 0.0, value_name = "F")]
    pub garble: f64,
    /// Fraction of bytes (each direction) to drop, 0..=1.
    #[arg(long, default_value_t = 0.0, value_name = "F")]
    pub drop: f64,
    /// Delay every reply by this many milliseconds.
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub delay_ms: u64,
    /// Reset the controller (re-banner, lights off) when the N-th light-changing
    /// command arrives. Repeat or comma-separate for several.
    #[arg(long, value_name = "N", value_delimiter = ',')]
    pub reset_at: Vec<u64>,
    /// Close and reopen the port (a new pty behind the same path) at the N-th
    /// light-changing command. Repeat or comma-separate for several.
    #[arg(long, value_name = "N", value_delimiter = ',')]
    pub reopen_at: Vec<u64>,
    /// Seed of the fault injection and of the controller's boot ids.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The controller's watchdog period.
    #[arg(long, default_value_t = Config::DEFAULT.watchdog_ms)]
    pub watchdog_ms: u32,
    /// The controller's maximum on-time per channel.
    #[arg(long, default_value_t = Config::DEFAULT.max_on_time_ms)]
    pub max_on_time_ms: u32,
    /// Where to create the stable symlink to the pty (default: a fresh temp folder).
    #[arg(long, value_name = "PATH")]
    pub link: Option<PathBuf>,
    /// Do not reboot the controller when a client opens the port (a USB CDC board
    /// rather than an Arduino-style one).
    #[arg(long)]
    pub no_reset_on_open: bool,
}

impl DomeSimArgs {
    fn options(&self) -> anyhow::Result<PtySimOptions> {
        for (name, f) in [("--garble", self.garble), ("--drop", self.drop)] {
            if !(0.0..=1.0).contains(&f) {
                bail!("{name} {f} is not a fraction within 0..=1");
            }
        }
        if self.channels == 0 || usize::from(self.channels) > rgbn_controller::MAX_CHANNELS {
            bail!(
                "--channels {} must be within 1..={}",
                self.channels,
                rgbn_controller::MAX_CHANNELS
            );
        }
        if self.watchdog_ms == 0 {
            bail!("--watchdog-ms must be positive");
        }
        Ok(PtySimOptions {
            channels: self.channels,
            garble: self.garble,
            drop: self.drop,
            delay_ms: self.delay_ms,
            reset_at: self.reset_at.clone(),
            reopen_at: self.reopen_at.clone(),
            seed: self.seed,
            config: Config {
                watchdog_ms: self.watchdog_ms,
                max_on_time_ms: self.max_on_time_ms,
                ..Config::DEFAULT
            },
            reset_on_open: !self.no_reset_on_open,
            link_path: self.link.clone(),
        })
    }
}

/// Serve until killed; returns only when the simulator fails.
pub fn run(args: &DomeSimArgs, json: bool) -> anyhow::Result<serde_json::Value> {
    let sim = PtySim::start(args.options()?).context("cannot start the dome simulator")?;
    let path = sim.path().display().to_string();
    let mut out = std::io::stdout().lock();
    if json {
        writeln!(out, "{}", json!({ "port": path, "channels": args.channels }))?;
    } else {
        writeln!(out, "{path}")?;
    }
    out.flush()?;
    drop(out);
    tracing::info!("dome-sim serving {} channels on {path}", args.channels);
    let mut last_logged = sim.stats();
    while !sim.is_finished() {
        std::thread::sleep(Duration::from_millis(200));
        let stats = sim.stats();
        if stats != last_logged {
            tracing::debug!("dome-sim: {stats:?}");
            last_logged = stats;
        }
    }
    sim.stop().context("the dome simulator stopped")?;
    bail!("the dome simulator stopped unexpectedly")
}
