//! Depth as a layer: the depth integrated from the normals, split into a smooth base
//! (the overall shape) and a detail layer (the bumps on it), as Lopez-Moreno et al.'s
//! two-layer model `Z' = F_b·B + F_d·D` needs, and cached on disk as `depth.exr` beside
//! `rgbn.exr` so that every render of a folder integrates the normals once.
//!
//! Depth is in pixels towards the camera, mean 0 over each solve (see `integrate`);
//! `B` is the masked Gaussian of `Z` at `base_sigma_px` and `D = Z − B`, so that
//! `F_b = F_d = 1` gives `Z` back exactly. Outside the mask every layer is 0.

use std::path::Path;

use super::exr_io::{read_channels, write_channels};
use super::filter::mask_plane;
use super::integrate::depth_from_normals;
use super::plane::{smooth_weighted, Plane};
use super::Rgbn;
use crate::{Error, Result};

/// The file name of the cache, beside `rgbn.exr`.
pub const FILE_NAME: &str = "depth.exr";

/// Whole depth, its base and its detail, in depth pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthLayers {
    pub z: Plane,
    pub base: Plane,
    pub detail: Plane,
    /// Standard deviation of the Gaussian that made `base`, in image pixels.
    pub base_sigma_px: f32,
}

impl DepthLayers {
    /// Integrate the normals of `rgbn` and split the depth at `base_sigma_px`.
    pub fn from_rgbn(rgbn: &Rgbn, base_sigma_px: f32) -> Self {
        Self::split(depth_from_normals(rgbn), &rgbn.mask, base_sigma_px)
    }

    /// Split a depth map into base and detail at `base_sigma_px` (inside `mask` only, by
    /// normalised convolution, so the background never pulls the base down).
    pub fn split(z: Plane, mask: &[bool], base_sigma_px: f32) -> Self {
        let (w, h) = (z.width, z.height);
        let z = Plane::from_fn(w, h, |i| {
            if mask[i] && z.data[i].is_finite() {
                z.data[i]
            } else {
                0.0
            }
        });
        let weight = mask_plane(w, h, mask);
        let sigma = if base_sigma_px.is_finite() {
            base_sigma_px.max(0.0)
        } else {
            0.0
        };
        let smooth = smooth_weighted(std::slice::from_ref(&z), &weight, sigma).full(w, h);
        let blurred = smooth.into_iter().next().unwrap_or_else(|| z.clone());
        let base = Plane::from_fn(w, h, |i| if mask[i] { blurred.data[i] } else { 0.0 });
        let detail = Plane::from_fn(w, h, |i| if mask[i] { z.data[i] - base.data[i] } else { 0.0 });
        Self {
            z,
            base,
            detail,
            base_sigma_px: sigma,
        }
    }

    /// Lopez-Moreno et al.'s "dark is deep" depth of a plain photograph: the luminance
    /// `0.212 R + 0.715 G + 0.072 B` of the sRGB-encoded albedo (scaled by `white`),
    /// stretched to `range_px` depth pixels from black to white and shifted to mean 0 over
    /// the mask, then split like integrated depth.
    pub fn dark_is_deep(rgbn: &Rgbn, white: f32, range_px: f32, base_sigma_px: f32) -> Self {
        let inv = 1.0 / white.max(1e-6);
        let encode = |v: f32| {
            let v = if v.is_finite() { (v * inv).clamp(0.0, 1.0) } else { 0.0 };
            if v <= 0.003_130_8 {
                12.92 * v
            } else {
                1.055 * v.powf(1.0 / 2.4) - 0.055
            }
        };
        let range = if range_px.is_finite() { range_px } else { 0.0 };
        let lum = Plane::from_fn(rgbn.width, rgbn.height, |i| {
            let [r, g, b] = rgbn.albedo[i].map(encode);
            range * (0.212 * r + 0.715 * g + 0.072 * b)
        });
        let inside: Vec<f64> = (0..rgbn.pixels())
            .filter(|&i| rgbn.mask[i])
            .map(|i| f64::from(lum.data[i]))
            .collect();
        let mean = (inside.iter().sum::<f64>() / inside.len().max(1) as f64) as f32;
        let z = Plane::from_fn(rgbn.width, rgbn.height, |i| lum.data[i] - mean);
        Self::split(z, &rgbn.mask, base_sigma_px)
    }

    pub fn width(&self) -> usize {
        self.z.width
    }

    pub fn height(&self) -> usize {
        self.z.height
    }

    /// The paper's eq. 1, `Z' = F_b·B + F_d·D`. With both factors 1 it is `Z` itself
    /// (bit for bit, not `B + (Z − B)` rounded).
    pub fn combine(&self, f_base: f32, f_detail: f32) -> Plane {
        if f_base == 1.0 && f_detail == 1.0 {
            return self.z.clone();
        }
        let (w, h) = (self.width(), self.height());
        Plane::from_fn(w, h, |i| f_base * self.base.data[i] + f_detail * self.detail.data[i])
    }

    /// Write `depth.exr`: channels `Z`, `Z.base`, `Z.detail`, and `Z.base_sigma_px` (the
    /// split's σ at every pixel, so a reader can tell whether the split is the one it
    /// wants). Atomic: a temporary name renamed into place.
    pub fn write(&self, path: &Path) -> Result<()> {
        let sigma = vec![self.base_sigma_px; self.z.data.len()];
        write_channels(
            path,
            self.width(),
            self.height(),
            &[
                ("Z", &self.z.data),
                ("Z.base", &self.base.data),
                ("Z.detail", &self.detail.data),
                ("Z.base_sigma_px", &sigma),
            ],
        )
    }

    /// Read a `depth.exr` written by [`Self::write`]; non-finite samples become 0.
    pub fn read(path: &Path) -> Result<Self> {
        let (w, h, chans) = read_channels(path)?;
        let take = |name: &str| -> Result<Plane> {
            let data = chans
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, d)| d.iter().map(|&v| if v.is_finite() { v } else { 0.0 }).collect())
                .ok_or_else(|| Error::format(format!("not a depth layer file: no {name} channel"), path, None))?;
            Ok(Plane {
                width: w,
                height: h,
                data,
            })
        };
        let sigma = take("Z.base_sigma_px")?;
        Ok(Self {
            z: take("Z")?,
            base: take("Z.base")?,
            detail: take("Z.detail")?,
            base_sigma_px: sigma.data.first().copied().unwrap_or(0.0),
        })
    }
}

/// Where the cached layers came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CacheUse {
    /// `depth.exr` was newer than `rgbn.exr`, of the right size and split.
    Reused,
    /// The normals were integrated and `depth.exr` written.
    Written,
    /// The normals were integrated; `depth.exr` could not be written (the error is kept).
    Unwritten,
}

/// The depth layers of the RGBN folder `dir` (whose `rgbn.exr` holds `rgbn`): read from
/// `depth.exr` when it is at least as new as `rgbn.exr`, has the image's size and was
/// split at `base_sigma_px`; otherwise integrated and written there. When only the split
/// differs, the cached whole depth is re-split instead of integrated again.
pub fn load_or_compute(dir: &Path, rgbn: &Rgbn, base_sigma_px: f32) -> (DepthLayers, CacheUse, Option<Error>) {
    let path = dir.join(FILE_NAME);
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let fresh = match (modified(&path), modified(&dir.join("rgbn.exr"))) {
        (Some(d), Some(r)) => d >= r,
        (Some(_), None) => true,
        _ => false,
    };
    let cached = if fresh { DepthLayers::read(&path).ok() } else { None };
    let cached = cached.filter(|c| c.width() == rgbn.width && c.height() == rgbn.height);
    if let Some(c) = &cached {
        if c.base_sigma_px == base_sigma_px {
            return (c.clone(), CacheUse::Reused, None);
        }
    }
    let layers = match cached {
        Some(c) => DepthLayers::split(c.z, &rgbn.mask, base_sigma_px),
        None => DepthLayers::from_rgbn(rgbn, base_sigma_px),
    };
    match layers.write(&path) {
        Ok(()) => (layers, CacheUse::Written, None),
        Err(e) => (layers, CacheUse::Unwritten, Some(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn unit_factors_give_the_depth_and_the_split_adds_up() {
        let s = synthetic::sphere(48, 40, 15.0);
        let l = DepthLayers::from_rgbn(&s, 4.0);
        assert_eq!(l.combine(1.0, 1.0), l.z);
        for i in 0..s.pixels() {
            assert!((l.base.data[i] + l.detail.data[i] - l.z.data[i]).abs() < 1e-4);
            if !s.mask[i] {
                assert_eq!((l.z.data[i], l.base.data[i], l.detail.data[i]), (0.0, 0.0, 0.0));
            }
        }
        // Only detail: the base shape is gone; only base: the detail is.
        let d = l.combine(0.0, 1.0);
        assert_eq!(d.data, l.detail.data);
        let b = l.combine(1.0, 0.0);
        assert_eq!(b.data, l.base.data);
        // The base is smoother than the depth: its detail is not zero on a sphere.
        assert!(l.detail.data.iter().any(|v| v.abs() > 0.05));
    }

    #[test]
    fn dark_is_deep_puts_dark_albedo_far() {
        let mut s = synthetic::sphere(40, 32, 12.0);
        let (dark, light) = (s.index(20, 16), s.index(20, 10));
        s.albedo[dark] = [0.05; 3];
        s.albedo[light] = [0.9; 3];
        let l = DepthLayers::dark_is_deep(&s, 1.0, 50.0, 2.0);
        assert!(l.z.data[light] - l.z.data[dark] > 20.0);
        let inside: Vec<f32> = (0..s.pixels()).filter(|&i| s.mask[i]).map(|i| l.z.data[i]).collect();
        assert!((inside.iter().sum::<f32>() / inside.len() as f32).abs() < 1e-3);
        assert!(l.z.is_finite() && l.base.is_finite());
    }

    #[test]
    fn cache_is_written_reused_and_refreshed() {
        let dir = tempfile::tempdir().unwrap();
        let s = synthetic::sphere(40, 32, 12.0);
        crate::rgbn::exr_io::write_rgbn(&dir.path().join("rgbn.exr"), &s).unwrap();
        let (a, u, e) = load_or_compute(dir.path(), &s, 3.0);
        assert_eq!(u, CacheUse::Written, "{e:?}");
        let (b, u, _) = load_or_compute(dir.path(), &s, 3.0);
        assert_eq!(u, CacheUse::Reused);
        assert_eq!(a, b);
        // A different split re-splits the cached depth.
        let (c, u, _) = load_or_compute(dir.path(), &s, 6.0);
        assert_eq!(u, CacheUse::Written);
        assert_eq!(c.z, a.z);
        assert_eq!(c.base_sigma_px, 6.0);
        // A newer rgbn.exr makes the cache stale: a file of another size is not reused.
        std::thread::sleep(std::time::Duration::from_millis(20));
        let t = synthetic::sphere(30, 20, 8.0);
        crate::rgbn::exr_io::write_rgbn(&dir.path().join("rgbn.exr"), &t).unwrap();
        let (d, u, _) = load_or_compute(dir.path(), &t, 6.0);
        assert_eq!(u, CacheUse::Written);
        assert_eq!((d.width(), d.height()), (30, 20));
        // No temporary files are left behind.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
    }
}
