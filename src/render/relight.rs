//! Relighting: the albedo under any number of new lights, directional or point lights
//! (whose direction varies over the image with the depth), Lambertian plus an optional
//! Blinn–Phong specular term (orthographic viewer along +z).

use rayon::prelude::*;

use super::canvas::{display_albedo, dot3, paint_masked, Canvas};
use super::params::{Light, Lights};
use super::Ctx;
use crate::rgbn::filter::smooth_normals;

crate::style_params! {
    pub struct RelightParams {
        /// Lights `dir:x,y,z@i;pos:col,row,z@r,g,b;...` (empty: the key light and a dimmer fill opposite it).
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
    /// The lights of an image of `width` × `height` pixels.
    pub fn lights_or_default(&self, key: [f32; 3], width: usize, height: usize) -> Vec<Light> {
        if !self.lights.0.is_empty() {
            return self.lights.for_image(width, height);
        }
        let fill = [-key[0], key[1] * 0.3, key[2].max(0.3)];
        let len = dot3(fill, fill).sqrt().max(1e-6);
        vec![
            Light {
                dir: key,
                rgb: [0.95; 3],
                position_px: None,
            },
            Light {
                dir: fill.map(|v| v / len),
                rgb: [0.28, 0.30, 0.36],
                position_px: None,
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
    let lights = p.lights_or_default(ctx.light, rgbn.width, rgbn.height);
    // Point lights need the depth of every pixel for their direction.
    let depth = lights.iter().any(|l| l.position_px.is_some()).then(|| ctx.depth_px());
    let albedo = display_albedo(&rgbn.albedo, &rgbn.mask, ctx.white);
    let w = rgbn.width;
    let lit: Vec<[f32; 3]> = (0..rgbn.pixels())
        .into_par_iter()
        .map(|i| {
            let n = normals[i];
            let (col, row) = ((i % w) as f32, (i / w) as f32);
            let z = depth.map_or(0.0, |d| d.data[i]);
            let mut diffuse = [p.ambient; 3];
            let mut spec = [0.0f32; 3];
            for l in &lights {
                let dir = l.direction_at(col, row, z);
                let ndl = dot3(n, dir);
                if ndl <= 0.0 {
                    continue;
                }
                let s = if p.specular > 0.0 {
                    p.specular * dot3(n, halfway(dir)).max(0.0).powf(p.shininess)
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

/// The Blinn–Phong halfway vector between the light `dir` and the viewer (+z).
fn halfway(dir: [f32; 3]) -> [f32; 3] {
    let hv = [dir[0], dir[1], dir[2] + 1.0];
    let len = dot3(hv, hv).sqrt();
    if len > 1e-6 {
        hv.map(|v| v / len)
    } else {
        [0.0, 0.0, 1.0]
    }
}

#[cfg(test)]
mod tests {
    use crate::render::{render_linear, RenderOptions};
    use crate::rgbn::synthetic;

    #[test]
    fn a_far_point_light_is_a_directional_light() {
        let s = synthetic::sphere(64, 48, 20.0);
        let dir = [0.3f32, 0.4, (1.0f32 - 0.25).sqrt()];
        let far = 1e6f32;
        let mut a = RenderOptions::default();
        a.params.relight.lights = format!("dir:{},{},{}", dir[0], dir[1], dir[2]).parse().unwrap();
        let mut b = a.clone();
        let (cc, cr) = (31.5 + far * dir[0], 23.5 - far * dir[1]);
        b.params.relight.lights = format!("pos:{cc},{cr},{}", far * dir[2]).parse().unwrap();
        for o in [&mut a, &mut b] {
            o.params.relight.specular = 0.0;
            o.params.relight.ambient = 0.0;
        }
        let (ca, cb) = (
            render_linear(&s, "relight", &a).unwrap(),
            render_linear(&s, "relight", &b).unwrap(),
        );
        let worst = ca
            .rgb
            .iter()
            .zip(&cb.rgb)
            .flat_map(|(x, y)| (0..3).map(move |k| (x[k] - y[k]).abs()))
            .fold(0.0f32, f32::max);
        assert!(worst <= 1.0 / 255.0, "worst {worst}");
    }

    #[test]
    fn a_near_point_light_lights_the_side_facing_it() {
        // A point light just right of a sphere, level with its top: the right of the sphere
        // is lit, the left is not.
        let s = synthetic::sphere(64, 48, 20.0);
        let mut o = RenderOptions::default();
        o.params.relight.lights = "pos:60,23.5,25".parse().unwrap();
        o.params.relight.ambient = 0.0;
        o.params.relight.specular = 0.0;
        let c = render_linear(&s, "relight", &o).unwrap();
        let (right, left) = (s.index(48, 24), s.index(14, 24));
        assert!(
            c.rgb[right][0] > 0.2 && c.rgb[left][0] == 0.0,
            "{:?} {:?}",
            c.rgb[right],
            c.rgb[left]
        );
    }
}
