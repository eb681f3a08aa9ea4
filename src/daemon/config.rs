//! `station.toml`: what the daemon drives and where it writes.
//!
//! One file describes a station: the camera and dome backends, the simulated scene when
//! either is `sim`, the sphere and dome calibration files, the output root, the listen
//! address and the API token. Unknown keys are refused, so a misspelt setting is an error
//! at start-up rather than a silently ignored default. Relative paths are taken relative
//! to the config file, so a station folder can be moved as a whole.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::render;
use crate::sim::camera::BASE_EXPOSURE_US;
use crate::sim::{LightRig, Projection, SceneKind, SimConfig};
use crate::{Error, Result};

/// The listen address when the config names none: loopback only, so a fresh install
/// is never reachable from the network by accident.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:7878";
/// Environment variable that supplies (and overrides) the token, so the secret can live
/// in a systemd `EnvironmentFile` instead of the world-readable station file.
pub const TOKEN_ENV: &str = "RGBN_DAEMON_TOKEN";
/// A shorter token is guessable over a network; refuse it.
pub const MIN_TOKEN_LEN: usize = 16;

/// The whole station file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    /// Every session (capture or replay) lives in a folder under this root; the API never
    /// reads or writes outside it.
    pub output_root: PathBuf,
    #[serde(default = "default_listen")]
    pub listen: String,
    /// Bearer token required on every API request; mandatory for non-loopback addresses.
    #[serde(default)]
    pub token: Option<String>,
    /// Whether `token` came from [`TOKEN_ENV`] rather than the file (for messages).
    #[serde(skip)]
    pub token_from_env: bool,
    /// Names (beyond the listen address and `localhost`) that requests may give as
    /// `Host`, e.g. `["station.lab"]` when the daemon is reached by that name.
    #[serde(default)]
    pub allowed_hosts: Vec<String>,
    /// Web origins (`https://viewer.lab`) whose pages may call the API; none by default,
    /// so only the console served by the daemon itself can.
    #[serde(default)]
    pub allowed_origins: Vec<String>,
    /// Re-queue sessions that a crash or power loss interrupted, at start-up.
    #[serde(default = "yes")]
    pub auto_resume: bool,
    /// Sessions that may wait for the devices at once; more are refused with 503.
    #[serde(default = "default_queue")]
    pub queue_capacity: usize,
    #[serde(default)]
    pub camera: CameraSection,
    #[serde(default)]
    pub dome: DomeSection,
    #[serde(default)]
    pub sim: SimSection,
    #[serde(default)]
    pub calibration: CalibrationSection,
    #[serde(default)]
    pub session_defaults: SessionDefaults,
}

/// Settings given on the command line, which win over the file.
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub listen: Option<String>,
    pub output_root: Option<PathBuf>,
}

fn default_listen() -> String {
    DEFAULT_LISTEN.into()
}
fn yes() -> bool {
    true
}
fn default_queue() -> usize {
    16
}

/// The camera backend, as `station::open` names it (`sim`, `v4l:/dev/video0`, ...).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    #[serde(default = "sim_name")]
    pub backend: String,
}

impl Default for CameraSection {
    fn default() -> Self {
        Self { backend: sim_name() }
    }
}

/// The dome backend and its timing.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DomeSection {
    #[serde(default = "sim_name")]
    pub backend: String,
    /// Wait at least this long after switching a light before exposing (µs); the larger
    /// of this and the backend's own settle time is used.
    #[serde(default)]
    pub settle_us: u32,
    /// Light level 0..=65535 for every frame.
    #[serde(default = "full_level")]
    pub level: u16,
}

impl Default for DomeSection {
    fn default() -> Self {
        Self {
            backend: sim_name(),
            settle_us: 0,
            level: full_level(),
        }
    }
}

fn sim_name() -> String {
    "sim".into()
}
fn full_level() -> u16 {
    u16::MAX
}

/// The simulated scene, used when the camera or the dome is `sim`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    #[serde(default = "default_scene")]
    pub scene: String,
    /// `WxH`.
    #[serde(default = "default_size")]
    pub size: String,
    #[serde(default = "default_lights")]
    pub lights: usize,
    #[serde(default = "one")]
    pub seed: u64,
    /// dome, near or flash.
    #[serde(default = "default_rig")]
    pub rig: String,
    #[serde(default = "default_bits")]
    pub bits: u32,
    #[serde(default = "yes")]
    pub noise: bool,
    /// Pinhole focal length in pixels; absent = orthographic.
    #[serde(default)]
    pub focal_px: Option<f64>,
    #[serde(default)]
    pub two_mirrors: bool,
}

impl Default for SimSection {
    fn default() -> Self {
        Self {
            scene: default_scene(),
            size: default_size(),
            lights: default_lights(),
            seed: 1,
            rig: default_rig(),
            bits: default_bits(),
            noise: true,
            focal_px: None,
            two_mirrors: false,
        }
    }
}

fn default_scene() -> String {
    "default".into()
}
fn default_size() -> String {
    "512x384".into()
}
fn default_lights() -> usize {
    32
}
fn one() -> u64 {
    1
}
fn default_rig() -> String {
    "dome".into()
}
fn default_bits() -> u32 {
    16
}

/// Station calibration files. Both are optional: without them the spheres are found in
/// every session's frames and the lights calibrated from them.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSection {
    /// `spheres.json` as `rgbn calibrate` writes it: pins the mirror and white spheres.
    #[serde(default)]
    pub spheres: Option<PathBuf>,
    /// Per-channel light directions of the dome (`.lp`, `lights.json` or `x y z` rows,
    /// one per channel). When given, sessions use it instead of calibrating.
    #[serde(default)]
    pub dome_lights: Option<PathBuf>,
    /// Focal length in pixels for the sphere view rays; absent = the camera's.
    #[serde(default)]
    pub focal_px: Option<f64>,
    /// Leave out lights without a usable highlight instead of failing the session.
    #[serde(default)]
    pub allow_missing: bool,
    /// `robust` or `ls`.
    #[serde(default = "default_method")]
    pub method: String,
}

impl Default for CalibrationSection {
    fn default() -> Self {
        Self {
            spheres: None,
            dome_lights: None,
            focal_px: None,
            allow_missing: false,
            method: default_method(),
        }
    }
}

fn default_method() -> String {
    "robust".into()
}

/// What a session gets when its request leaves a field out.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionDefaults {
    #[serde(default = "default_styles")]
    pub styles: Vec<String>,
    #[serde(default = "default_exposure")]
    pub exposure_us: u32,
    #[serde(default = "yes")]
    pub dark_frame: bool,
    #[serde(default = "default_retries")]
    pub retries: u32,
}

impl Default for SessionDefaults {
    fn default() -> Self {
        Self {
            styles: default_styles(),
            exposure_us: default_exposure(),
            dark_frame: true,
            retries: default_retries(),
        }
    }
}

fn default_styles() -> Vec<String> {
    render::DEFAULT_STYLES.iter().map(|s| s.to_string()).collect()
}
fn default_exposure() -> u32 {
    BASE_EXPOSURE_US
}
fn default_retries() -> u32 {
    3
}

impl StationConfig {
    /// Read and check a station file; relative paths become relative to its folder.
    pub fn load(path: &Path, overrides: &Overrides) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io("cannot read station config", path, e))?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::parse_with(&text, base, overrides).map_err(|e| match e {
            Error::Invalid(m) => Error::Invalid(format!("{m} ({})", path.display())),
            other => other,
        })
    }

    /// Parse a station file's text; `base` anchors relative paths.
    pub fn parse(text: &str, base: &Path) -> Result<Self> {
        Self::parse_with(text, base, &Overrides::default())
    }

    /// Parse, then apply command-line overrides before checking.
    pub fn parse_with(text: &str, base: &Path, overrides: &Overrides) -> Result<Self> {
        let mut cfg: Self = toml::from_str(text)
            .map_err(|e| Error::Invalid(format!("station config: {}", e.message().trim().replace('\n', " "))))?;
        let anchor = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        anchor(&mut cfg.output_root);
        if let Some(p) = cfg.calibration.spheres.as_mut() {
            anchor(p);
        }
        if let Some(p) = cfg.calibration.dome_lights.as_mut() {
            anchor(p);
        }
        if let Some(l) = &overrides.listen {
            cfg.listen = l.clone();
        }
        if let Some(r) = &overrides.output_root {
            cfg.output_root = r.clone();
        }
        if let Ok(t) = std::env::var(TOKEN_ENV) {
            if !t.is_empty() {
                cfg.token = Some(t);
                cfg.token_from_env = true;
            }
        }
        cfg.check()?;
        Ok(cfg)
    }

    fn check(&self) -> Result<()> {
        self.listen_addr()?;
        if self.queue_capacity == 0 || self.queue_capacity > 1024 {
            return Err(Error::Invalid("queue_capacity must be between 1 and 1024".into()));
        }
        for s in &self.session_defaults.styles {
            check_style(s)?;
        }
        if crate::ps::Method::parse(&self.calibration.method).is_none() {
            return Err(Error::Invalid(format!(
                "calibration.method {:?} is neither robust nor ls",
                self.calibration.method
            )));
        }
        if let Some(f) = self.calibration.focal_px {
            if !(f.is_finite() && f > 0.0) {
                return Err(Error::Invalid("calibration.focal_px must be positive".into()));
            }
        }
        if self.uses_sim() {
            self.sim_config()?;
        }
        Ok(())
    }

    /// The address to bind, refusing a non-loopback one without a token: the API can
    /// start captures and read every output, so it must not be open to a network.
    pub fn listen_addr(&self) -> Result<SocketAddr> {
        // `localhost` is the loopback address whatever the resolver says.
        let listen = match self.listen.strip_prefix("localhost:") {
            Some(port) => format!("127.0.0.1:{port}"),
            None => self.listen.clone(),
        };
        let addr: SocketAddr = listen.parse().map_err(|_| {
            Error::Invalid(format!(
                "listen {:?} is not IP:PORT (e.g. {DEFAULT_LISTEN})",
                self.listen
            ))
        })?;
        match &self.token {
            Some(t) if t.len() < MIN_TOKEN_LEN => Err(Error::Invalid(format!(
                "the API token from {} has {} characters; it must have at least {MIN_TOKEN_LEN}",
                if self.token_from_env {
                    TOKEN_ENV
                } else {
                    "the station file's `token`"
                },
                t.len()
            ))),
            None if !addr.ip().is_loopback() => Err(Error::Invalid(format!(
                "refusing to listen on {addr} without a token: set `token` in the station config or {TOKEN_ENV}, or listen on loopback"
            ))),
            _ => Ok(addr),
        }
    }

    /// True when either device is simulated.
    pub fn uses_sim(&self) -> bool {
        self.camera.backend == "sim" || self.dome.backend == "sim"
    }

    /// The simulator settings as the library wants them.
    pub fn sim_config(&self) -> Result<SimConfig> {
        let s = &self.sim;
        let scene = SceneKind::parse(&s.scene).ok_or_else(|| {
            Error::Invalid(format!(
                "sim.scene {:?} is unknown; known: {}",
                s.scene,
                SceneKind::NAMES.join(", ")
            ))
        })?;
        let rig = match s.rig.as_str() {
            "dome" => LightRig::Dome,
            "near" => LightRig::NearDome { distance_widths: 3.0 },
            "flash" => LightRig::Flash,
            other => {
                return Err(Error::Invalid(format!(
                    "sim.rig {other:?} is unknown; known: dome, near, flash"
                )))
            }
        };
        if ![8, 12, 16].contains(&s.bits) {
            return Err(Error::Invalid("sim.bits must be 8, 12 or 16".into()));
        }
        if !(3..=1000).contains(&s.lights) {
            return Err(Error::Invalid("sim.lights must be between 3 and 1000".into()));
        }
        let (width, height) = s
            .size
            .split_once('x')
            .and_then(|(a, b)| Some((a.parse::<usize>().ok()?, b.parse::<usize>().ok()?)))
            .filter(|&(w, h)| (32..=8192).contains(&w) && (32..=8192).contains(&h))
            .ok_or_else(|| Error::Invalid(format!("sim.size {:?} is not WxH between 32 and 8192", s.size)))?;
        let projection = match s.focal_px {
            None => Projection::Orthographic,
            Some(f) if f.is_finite() && f > 0.0 => Projection::Perspective { focal_px: f },
            Some(_) => return Err(Error::Invalid("sim.focal_px must be positive".into())),
        };
        Ok(SimConfig {
            scene,
            width,
            height,
            lights: s.lights,
            rig,
            seed: s.seed,
            bits: s.bits,
            noise: s.noise,
            projection,
            mirrors: if s.two_mirrors { 2 } else { 1 },
            signature: false,
        })
    }
}

/// Refuse a style the renderer does not know, naming the ones it does.
pub fn check_style(style: &str) -> Result<()> {
    if render::STYLES.contains(&style) {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "unknown style {style:?}; known styles: {}",
            render::STYLES.join(", ")
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_relative_paths() {
        let c = StationConfig::parse(
            "output_root = \"out\"\n[calibration]\nspheres = \"s.json\"\n",
            Path::new("/etc/rgbn"),
        )
        .unwrap();
        assert_eq!(c.output_root, Path::new("/etc/rgbn/out"));
        assert_eq!(c.calibration.spheres.as_deref(), Some(Path::new("/etc/rgbn/s.json")));
        assert_eq!(c.listen_addr().unwrap().to_string(), DEFAULT_LISTEN);
        assert!(c.auto_resume);
        assert_eq!(c.sim_config().unwrap().width, 512);
    }

    #[test]
    fn non_loopback_needs_a_token() {
        let base = Path::new("/");
        let e = StationConfig::parse("output_root = \"o\"\nlisten = \"0.0.0.0:7878\"\n", base).unwrap_err();
        assert!(e.to_string().contains("without a token"), "{e}");
        let e =
            StationConfig::parse("output_root = \"o\"\nlisten = \"0.0.0.0:1\"\ntoken = \"short\"\n", base).unwrap_err();
        assert!(
            e.to_string()
                .contains("from the station file's `token` has 5 characters"),
            "{e}"
        );
        let mut c = StationConfig::parse("output_root = \"o\"\n", base).unwrap();
        (c.token, c.token_from_env) = (Some("short".into()), true);
        let e = c.listen_addr().unwrap_err().to_string();
        assert!(e.contains(&format!("from {TOKEN_ENV} has 5 characters")), "{e}");
        StationConfig::parse(
            "output_root = \"o\"\nlisten = \"0.0.0.0:1\"\ntoken = \"0123456789abcdef\"\n",
            base,
        )
        .unwrap();
    }

    #[test]
    fn localhost_is_loopback() {
        let c = StationConfig::parse("output_root = \"o\"\nlisten = \"localhost:7000\"\n", Path::new("/")).unwrap();
        assert_eq!(c.listen_addr().unwrap().to_string(), "127.0.0.1:7000");
    }

    #[test]
    fn typos_and_bad_values_are_refused() {
        let base = Path::new("/");
        for bad in [
            "output_root = \"o\"\nlisten_addr = \"x\"\n",
            "output_root = \"o\"\n[sim]\nsize = \"10x10\"\n",
            "output_root = \"o\"\n[session_defaults]\nstyles = [\"nope\"]\n",
            "output_root = \"o\"\nlisten = \"localhost\"\n",
            "listen = \"127.0.0.1:1\"\n",
        ] {
            assert!(StationConfig::parse(bad, base).is_err(), "{bad}");
        }
    }
}
