//! `rgbn daemon`: the station service (HTTP API + operator console).

use std::path::PathBuf;

use clap::Args;
use serde_json::json;

use rgbn::daemon::config::Overrides;
use rgbn::daemon::StationConfig;

#[derive(Debug, Clone, Args)]
pub struct DaemonArgs {
    /// The station file (see calib/station.toml).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Listen on IP:PORT instead of the file's `listen` (port 0 picks a free one).
    #[arg(long, value_name = "IP:PORT")]
    pub listen: Option<String>,
    /// Use this output root instead of the file's.
    #[arg(long, value_name = "DIR")]
    pub output_root: Option<PathBuf>,
}

pub fn run(args: &DaemonArgs) -> anyhow::Result<serde_json::Value> {
    let cfg = StationConfig::load(
        &args.config,
        &Overrides {
            listen: args.listen.clone(),
            output_root: args.output_root.clone(),
        },
    )?;
    let root = cfg.output_root.clone();
    rgbn::daemon::run(cfg, |addr| {
        // Tests and supervisors read this line to learn the port.
        eprintln!(
            "rgbn daemon: listening on http://{addr} (output root {})",
            root.display()
        );
    })?;
    Ok(json!({"stopped": true}))
}
