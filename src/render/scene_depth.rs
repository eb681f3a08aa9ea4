//! The depth the depth-lit styles of one render share: the layers (integrated from the
//! normals, read from `depth.exr`, or "dark is deep" from the albedo) computed at most once
//! per render however many styles of a composite ask for them, the two-layer combination
//! `Z' = F_b·B + F_d·D`, normals of `Z'`, and the lights the styles cast shadows from.

use std::sync::{Arc, OnceLock};

use super::params::{Light, Lights};
use super::Ctx;
use crate::rgbn::depth_layers::DepthLayers;
use crate::rgbn::plane::Plane;
use crate::rgbn::visibility::{self, DepthMap, LightSource};
use crate::rgbn::Rgbn;

crate::style_params! {
    pub struct DepthLitParams {
        /// Weight F_b of the base layer in Z' = F_b·B + F_d·D.
        f_base: f32 = 1.0,
        /// Weight F_d of the detail layer.
        f_detail: f32 = 1.0,
        /// Gaussian σ of the base layer, pixels.
        base_sigma_px: f32 = 16.0,
        /// Where depth comes from: normals (integrated) or dark-is-deep (albedo luminance).
        source: DepthSource = DepthSource::Normals,
        /// Depth range of dark-is-deep, depth pixels from black to white.
        dark_range_px: f32 = 60.0,
        /// How far depth must rise above a ray to block it, depth pixels.
        bias_px: f32 = 0.5,
        /// Lights `dir:x,y,z` or `pos:col,row,z` (z in depth px, 0 the mean object depth); empty: the key light.
        lights: Lights = Lights(Vec::new()),
    }
}

/// Where the depth of the depth-lit styles comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthSource {
    /// Masked Poisson integration of the normals.
    Normals,
    /// Lopez-Moreno et al.'s "dark is deep": the luminance of the albedo.
    DarkIsDeep,
}

impl std::str::FromStr for DepthSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "normals" | "poisson" => Ok(Self::Normals),
            "dark-is-deep" => Ok(Self::DarkIsDeep),
            _ => Err("expected normals or dark-is-deep".into()),
        }
    }
}

impl std::fmt::Display for DepthSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Normals => "normals",
            Self::DarkIsDeep => "dark-is-deep",
        })
    }
}

/// The depth of one render, filled on first use. `preset` holds layers read from
/// `depth.exr`; they are used when the source is the normals (re-split when their σ is
/// not the one asked for).
#[derive(Debug, Default)]
pub struct DepthCell {
    preset: Option<Arc<DepthLayers>>,
    layers: OnceLock<Arc<DepthLayers>>,
    combined: OnceLock<Plane>,
    normals: OnceLock<Vec<[f32; 3]>>,
}

impl DepthCell {
    pub fn new(preset: Option<Arc<DepthLayers>>) -> Self {
        Self {
            preset,
            ..Self::default()
        }
    }
}

impl Ctx<'_> {
    /// The depth layers of this render.
    pub fn depth_layers(&self) -> &DepthLayers {
        let p = &self.params.depthlit;
        self.depth.layers.get_or_init(|| {
            let rgbn = self.rgbn;
            match p.source {
                DepthSource::DarkIsDeep => Arc::new(DepthLayers::dark_is_deep(
                    rgbn,
                    self.white,
                    p.dark_range_px,
                    p.base_sigma_px,
                )),
                DepthSource::Normals => match &self.depth.preset {
                    Some(l) if l.width() == rgbn.width && l.height() == rgbn.height => {
                        if l.base_sigma_px == p.base_sigma_px {
                            Arc::clone(l)
                        } else {
                            Arc::new(DepthLayers::split(l.z.clone(), &rgbn.mask, p.base_sigma_px))
                        }
                    }
                    _ => Arc::new(DepthLayers::from_rgbn(rgbn, p.base_sigma_px)),
                },
            }
        })
    }

    /// `Z' = F_b·B + F_d·D`, depth pixels, 0 outside the mask.
    pub fn depth_px(&self) -> &Plane {
        let p = &self.params.depthlit;
        self.depth
            .combined
            .get_or_init(|| self.depth_layers().combine(p.f_base, p.f_detail))
    }

    /// Unit normals of `Z'` (the paper's eqs. 2–4: n ∝ (−∂z/∂x, −∂z/∂y, 1), y up).
    pub fn depth_normals(&self) -> &[[f32; 3]] {
        self.depth
            .normals
            .get_or_init(|| normals_of_depth(self.depth_px(), &self.rgbn.mask))
    }

    /// The lights of the depth-lit styles: `depthlit.lights`, or the key light.
    pub fn depth_lights(&self) -> Vec<Light> {
        let (w, h) = (self.rgbn.width, self.rgbn.height);
        let l = self.params.depthlit.lights.for_image(w, h);
        if l.is_empty() {
            vec![Light {
                dir: self.light,
                rgb: [1.0; 3],
                position_px: None,
            }]
        } else {
            l
        }
    }

    /// Which object pixels `light` reaches over `Z'` (O(pixels) sweep).
    pub fn visible_from(&self, light: &Light) -> Vec<bool> {
        visible(self.rgbn, self.depth_px(), light, self.params.depthlit.bias_px)
    }
}

/// The shadow caster of a style light.
pub fn light_source(light: &Light) -> LightSource {
    match light.position_px {
        Some(p) => LightSource::Point(p),
        None => LightSource::Directional(light.dir),
    }
}

/// Which pixels of `rgbn`'s mask `light` reaches over the depth `z`.
pub fn visible(rgbn: &Rgbn, z: &Plane, light: &Light, bias_px: f32) -> Vec<bool> {
    let map = DepthMap {
        width: rgbn.width,
        height: rgbn.height,
        z: &z.data,
        mask: &rgbn.mask,
    };
    visibility::sweep(&map, light_source(light), bias_px)
}

/// Normals of a depth map by central differences inside the mask (one-sided where a
/// neighbour is outside), facing the camera outside it.
pub fn normals_of_depth(z: &Plane, mask: &[bool]) -> Vec<[f32; 3]> {
    use rayon::prelude::*;
    let (w, h) = (z.width, z.height);
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            if !mask[i] {
                return [0.0, 0.0, 1.0];
            }
            let (c, r) = (i % w, i / w);
            let inside = |j: usize| mask[j];
            let slope = |prev: Option<usize>, next: Option<usize>| -> f32 {
                match (prev.filter(|&j| inside(j)), next.filter(|&j| inside(j))) {
                    (Some(a), Some(b)) => 0.5 * (z.data[b] - z.data[a]),
                    (Some(a), None) => z.data[i] - z.data[a],
                    (None, Some(b)) => z.data[b] - z.data[i],
                    (None, None) => 0.0,
                }
            };
            let zx = slope((c > 0).then(|| i - 1), (c + 1 < w).then_some(i + 1));
            // y is up: the next pixel in y is the row above.
            let zy = slope((r + 1 < h).then_some(i + w), (r > 0).then(|| i - w));
            let inv = 1.0 / (1.0 + zx * zx + zy * zy).sqrt();
            let n = [-zx * inv, -zy * inv, inv];
            if n.iter().all(|v| v.is_finite()) {
                n
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::StyleParams;
    use crate::rgbn::synthetic;

    #[test]
    fn depth_normals_match_the_normals_they_were_integrated_from() {
        // Normals of the Poisson depth of a sphere against its exact normals.
        let s = synthetic::sphere(160, 160, 70.0);
        let params = StyleParams::default();
        let cell = DepthCell::default();
        let ctx = Ctx {
            rgbn: &s,
            white: 1.0,
            light: [0.0, 0.0, 1.0],
            paper: [1.0; 3],
            params: &params,
            depth: &cell,
        };
        let n = ctx.depth_normals();
        let mut err: Vec<f64> = (0..s.pixels())
            .filter(|&i| s.mask[i] && s.normal[i][2] >= 0.3)
            .map(|i| crate::geom::angle_deg_f32(n[i], s.normal[i]))
            .collect();
        err.sort_by(f64::total_cmp);
        let mean = err.iter().sum::<f64>() / err.len() as f64;
        let p99 = err[err.len() * 99 / 100];
        assert!(mean <= 0.5 && p99 <= 2.0, "mean {mean}°, p99 {p99}°");
    }

    #[test]
    fn the_cell_computes_once_and_uses_a_preset() {
        let s = synthetic::sphere(40, 30, 12.0);
        let mut params = StyleParams::default();
        params.depthlit.base_sigma_px = 3.0;
        let preset = Arc::new(DepthLayers::from_rgbn(&s, 3.0));
        let cell = DepthCell::new(Some(Arc::clone(&preset)));
        let ctx = Ctx {
            rgbn: &s,
            white: 1.0,
            light: [0.0, 0.0, 1.0],
            paper: [1.0; 3],
            params: &params,
            depth: &cell,
        };
        assert!(std::ptr::eq(ctx.depth_layers(), &*preset));
        assert_eq!(ctx.depth_px(), &preset.z);
        // Weights other than (1, 1) follow eq. 1.
        let mut p2 = params.clone();
        p2.depthlit.f_detail = 0.25;
        let cell2 = DepthCell::new(Some(preset.clone()));
        let ctx2 = Ctx {
            params: &p2,
            depth: &cell2,
            ..ctx
        };
        let i = s.index(20, 15);
        let want = preset.base.data[i] + 0.25 * preset.detail.data[i];
        assert!((ctx2.depth_px().data[i] - want).abs() < 1e-6);
    }
}
