//! What `rgbn devices` reports: the cameras the built-in backends can see, with
//! their formats, frame sizes and controls, and the serial ports a dome may sit on.
//!
//! Listing never fails because of one device: a camera that cannot be queried is
//! listed with its problem, and a machine with no devices gives empty lists. An
//! operator runs this to find out why a station does not work, so it has to keep
//! going where capture would stop.

use std::path::PathBuf;

use serde::Serialize;

/// Everything found, sorted by path.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct DeviceList {
    pub cameras: Vec<CameraEntry>,
    pub serial_ports: Vec<SerialPortEntry>,
    /// Why a list may be incomplete (a backend not built in, enumeration failed).
    pub notes: Vec<String>,
}

/// One camera as a backend sees it.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CameraEntry {
    /// The backend that found it (`v4l`, `nokhwa`).
    pub backend: String,
    /// What to pass as the camera spec to capture from it, e.g. `v4l:/dev/video0`.
    pub spec: String,
    pub name: String,
    pub driver: Option<String>,
    pub bus: Option<String>,
    /// Whether the station can stream from it: a capture device offering at
    /// least one format the station decodes.
    pub usable: bool,
    pub formats: Vec<FormatEntry>,
    pub controls: Vec<ControlEntry>,
    /// What went wrong while querying it, or why it is not usable.
    pub problems: Vec<String>,
}

/// One pixel format a camera offers.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FormatEntry {
    /// The fourcc, trailing spaces removed.
    pub fourcc: String,
    pub description: String,
    /// Whether the station can decode it to linear frames.
    pub supported: bool,
    pub sizes: Vec<SizeEntry>,
}

/// Frame sizes of one format.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum SizeEntry {
    Discrete {
        width: u32,
        height: u32,
        /// Frame rates offered at this size, fastest first.
        fps: Vec<f64>,
    },
    Stepwise {
        min_width: u32,
        max_width: u32,
        step_width: u32,
        min_height: u32,
        max_height: u32,
        step_height: u32,
    },
}

/// One control, with its current value.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ControlEntry {
    pub id: u32,
    pub name: String,
    /// `integer`, `boolean`, `menu`, `button`, ...
    pub kind: String,
    pub minimum: i64,
    pub maximum: i64,
    pub step: u64,
    pub default: i64,
    /// `None` for controls without a readable value (buttons, classes, write-only).
    pub value: Option<i64>,
    pub menu: Vec<MenuEntry>,
    /// `disabled`, `read-only`, `inactive`, ... as the driver reports them.
    pub flags: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MenuEntry {
    pub index: u32,
    pub label: String,
}

/// One serial port.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SerialPortEntry {
    pub path: String,
    /// `usb`, `pci`, `bluetooth` or `unknown`.
    pub kind: String,
    pub vid: Option<u16>,
    pub pid: Option<u16>,
    pub serial_number: Option<String>,
    pub manufacturer: Option<String>,
    pub product: Option<String>,
}

/// What to list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ListOptions {
    /// Only this video node, instead of every `/dev/video*`.
    pub camera: Option<PathBuf>,
    pub cameras: bool,
    pub serial_ports: bool,
    /// Query each camera's controls and their values (opens the device).
    pub controls: bool,
}

impl Default for ListOptions {
    fn default() -> Self {
        Self {
            camera: None,
            cameras: true,
            serial_ports: true,
            controls: true,
        }
    }
}

/// List devices. Never fails: problems end up in [`DeviceList::notes`] or on the
/// entry concerned.
pub fn list_devices(options: &ListOptions) -> DeviceList {
    let mut out = DeviceList::default();
    if options.cameras {
        list_cameras(options, &mut out);
    }
    if options.serial_ports {
        match serialport::available_ports() {
            Ok(ports) => out.serial_ports = serial_entries(ports),
            Err(e) => out.notes.push(format!("could not enumerate serial ports: {e}")),
        }
    }
    out.cameras.sort_by(|a, b| a.spec.cmp(&b.spec));
    out
}

#[cfg(all(target_os = "linux", feature = "v4l"))]
fn list_cameras(options: &ListOptions, out: &mut DeviceList) {
    out.cameras.extend(super::v4l::enumerate::cameras(
        options.camera.as_deref(),
        options.controls,
    ));
}

#[cfg(not(all(target_os = "linux", feature = "v4l")))]
fn list_cameras(_options: &ListOptions, out: &mut DeviceList) {
    out.notes.push(if cfg!(target_os = "linux") {
        "V4L2 cameras are not listed: rgbn was built without the `v4l` feature".to_string()
    } else {
        "V4L2 cameras exist only on Linux".to_string()
    });
}

/// Serial ports as entries, sorted by path. Pseudo-terminals are never listed by
/// the OS; a simulated dome prints its own path.
pub fn serial_entries(ports: Vec<serialport::SerialPortInfo>) -> Vec<SerialPortEntry> {
    let mut entries: Vec<SerialPortEntry> = ports
        .into_iter()
        .map(|p| {
            let mut entry = SerialPortEntry {
                path: p.port_name,
                kind: "unknown".into(),
                vid: None,
                pid: None,
                serial_number: None,
                manufacturer: None,
                product: None,
            };
            match p.port_type {
                serialport::SerialPortType::UsbPort(usb) => {
                    entry.kind = "usb".into();
                    entry.vid = Some(usb.vid);
                    entry.pid = Some(usb.pid);
                    entry.serial_number = usb.serial_number;
                    entry.manufacturer = usb.manufacturer;
                    entry.product = usb.product;
                }
                serialport::SerialPortType::PciPort => entry.kind = "pci".into(),
                serialport::SerialPortType::BluetoothPort => entry.kind = "bluetooth".into(),
                serialport::SerialPortType::Unknown => {}
            }
            entry
        })
        .collect();
    entries.sort_by(|a, b| a.path.cmp(&b.path));
    entries
}

#[cfg(test)]
mod tests {
    use serialport::{SerialPortInfo, SerialPortType, UsbPortInfo};

    use super::*;

    #[test]
    fn serial_ports_are_described_and_sorted() {
        let ports = vec![
            SerialPortInfo {
                port_name: "/dev/ttyS0".into(),
                port_type: SerialPortType::PciPort,
            },
            SerialPortInfo {
                port_name: "/dev/ttyACM0".into(),
                port_type: SerialPortType::UsbPort(UsbPortInfo {
                    vid: 0x2e8a,
                    pid: 0x000a,
                    serial_number: Some("E660".into()),
                    manufacturer: Some("Raspberry Pi".into()),
                    product: Some("Pico".into()),
                }),
            },
        ];
        let got = serial_entries(ports);
        assert_eq!(got[0].path, "/dev/ttyACM0");
        assert_eq!(
            (got[0].kind.as_str(), got[0].vid, got[0].pid),
            ("usb", Some(0x2e8a), Some(0x000a))
        );
        assert_eq!(got[0].product.as_deref(), Some("Pico"));
        assert_eq!(
            (got[1].path.as_str(), got[1].kind.as_str(), got[1].vid),
            ("/dev/ttyS0", "pci", None)
        );
    }

    #[test]
    fn listing_a_machine_without_devices_succeeds_with_empty_lists() {
        // Point the camera listing at a node that does not exist and skip ports:
        // the result is an empty, well-formed list, whatever this machine has.
        let options = ListOptions {
            camera: Some(PathBuf::from("/nonexistent/video9")),
            serial_ports: false,
            ..ListOptions::default()
        };
        let got = list_devices(&options);
        assert!(got.serial_ports.is_empty());
        let json = serde_json::to_value(&got).unwrap();
        assert!(json["serial_ports"].as_array().unwrap().is_empty());
        if cfg!(all(target_os = "linux", feature = "v4l")) {
            // A named node that is missing is reported, not skipped.
            assert_eq!(got.cameras.len(), 1, "{got:?}");
            assert!(!got.cameras[0].usable);
            assert!(got.cameras[0].problems[0].contains("/nonexistent/video9"), "{got:?}");
        } else if cfg!(target_os = "linux") {
            assert!(got.cameras.is_empty());
            assert!(got.notes[0].contains("v4l"), "{:?}", got.notes);
        }
    }
}
