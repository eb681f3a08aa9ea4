//! Relighting: the albedo under any number of new distant lights, Lambertian plus an
//! optional Blinn–Phong specular term (orthographic viewer along +z).

use rayon::prelude::*;

use super::canvas::{display_albedo, dot3, paint_masked, Canvas};
use super::params::{Light, Lights};
use super::Ctx;
use crate::rgbn::filter::smooth_normals;

crate::style_params! {
    pub struct RelightParams {
        /// Lights `x,y,z@intensity;...` (empty: the key light and a dimmer fill opposite it).
        lights: Lights = Lights(Vec::new()),
        /// Ambient light (fraction of the albedo).
        ambient: f32 = 0.06,
        /// Specular strength k_s (0: Lambertian only).
        specular: f32 = 0.2,
        /// Blinn–Phong exponent.
        shininess: f32 = 40.0,
        /// Exposure multiplier before display.
        exposure: f32 = 1.0,
        /// Optional normal smoothing, pixels.
        sigma_px: f32 = 0.0,
    }
}

impl RelightParams {
    pub fn lights_or_default(&self, key: [f32; 3]) -> Vec<Light> {
        if !self.lights.0.is_empty() {
            return self.lights.0.clone();
        }
        let fill = [-key[0], key[1] * 0.3, key[2].max(0.3)];
        let len = dot3(fill, fill).sqrt().max(1e-6);
        vec![
            Light {
                dir: key,
                rgb: [0.95; 3],
            },
            Light {
                dir: fill.map(|v| v / len),
                rgb: [0.28, 0.30, 0.36],
            },
        ]
    }
}

pub fn relight(ctx: &Ctx<'_>, p: &RelightParams) -> Canvas {
    let rgbn = ctx.rgbn;
    let normals = if p.sigma_px > 0.0 {
        smooth_normals(rgbn, p.sigma_px)
    } else {
        rgbn.normal.clone()
    };
    let lights = p.lights_or_default(ctx.light);
    let halfway: Vec<[f32; 3]> = lights
        .iter()
        .map(|l| {
            let hv = [l.dir[0], l.dir[1], l.dir[2] + 1.0];
            let len = dot3(hv, hv).sqrt();
            if len > 1e-6 {
                hv.map(|v| v / len)
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect();
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    let lit: Vec<[f32; 3]> = (0..rgbn.pixels())
        .into_par_iter()
        .map(|i| {
            let n = normals[i];
            let mut diffuse = [p.ambient; 3];
            let mut spec = [0.0f32; 3];
            for (l, hv) in lights.iter().zip(&halfway) {
                let ndl = dot3(n, l.dir);
                if ndl <= 0.0 {
                    continue;
                }
                let s = if p.specular > 0.0 {
                    p.specular * dot3(n, *hv).max(0.0).powf(p.shininess)
                } else {
                    0.0
                };
                for c in 0..3 {
                    diffuse[c] += l.rgb[c] * ndl;
                    spec[c] += l.rgb[c] * s;
                }
            }
            [0, 1, 2].map(|c| {
                let v = p.exposure * (albedo[i][c] * diffuse[c] + spec[c]);
                if v.is_finite() {
                    v
                } else {
                    0.0
                }
            })
        })
        .collect();
    paint_masked(rgbn, ctx.paper, |i| lit[i])
}
