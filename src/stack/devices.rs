//! The descriptions of the devices a session was captured with, as the manifest records
//! them. The device modules fill them in; the stack only stores and reads them.

/// What a camera is and what it delivers.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraInfo {
    pub backend: String,
    pub name: String,
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// Full scale of the samples the camera delivers (already linear).
    pub white_level: u16,
    /// Focal length in pixels, when known; `None` means treat as orthographic.
    pub focal_px: Option<f64>,
}

/// What a dome is.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DomeInfo {
    pub backend: String,
    pub name: String,
    pub channels: usize,
    pub firmware: Option<String>,
    pub protocol_version: Option<u16>,
}
