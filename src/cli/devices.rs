//! `rgbn devices`: list cameras (with formats, frame sizes and controls) and serial
//! ports, so an operator can find the spec to pass to `rgbn capture`.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::Args;

use rgbn::camera::list::{list_devices, ListOptions};

#[derive(Debug, Clone, Args)]
pub struct DevicesArgs {
    /// Describe only this video node (e.g. /dev/video2) instead of every /dev/video*.
    #[arg(long, value_name = "PATH")]
    pub camera: Option<PathBuf>,
    /// Leave out each camera's controls (listing them opens the device).
    #[arg(long)]
    pub no_controls: bool,
    /// List cameras only.
    #[arg(long, conflicts_with = "serial_only")]
    pub cameras_only: bool,
    /// List serial ports only.
    #[arg(long)]
    pub serial_only: bool,
}

/// The device list as one JSON object: `cameras`, `serial_ports`, `notes`. Empty
/// lists, not an error, on a machine without devices.
pub fn run(args: &DevicesArgs) -> anyhow::Result<serde_json::Value> {
    let options = ListOptions {
        camera: args.camera.clone(),
        cameras: !args.serial_only,
        serial_ports: !args.cameras_only,
        controls: !args.no_controls,
    };
    let list = list_devices(&options);
    for note in &list.notes {
        tracing::info!("{note}");
    }
    serde_json::to_value(&list).context("cannot encode the device list")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_output_is_one_object_with_both_lists() {
        let args = DevicesArgs {
            camera: Some(PathBuf::from("/nonexistent/video0")),
            no_controls: true,
            cameras_only: true,
            serial_only: false,
        };
        let v = run(&args).unwrap();
        let obj = v.as_object().unwrap();
        assert!(obj["cameras"].is_array() && obj["serial_ports"].is_array() && obj["notes"].is_array());
        assert!(obj["serial_ports"].as_array().unwrap().is_empty());
    }
}
