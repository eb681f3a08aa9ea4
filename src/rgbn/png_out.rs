//! The PNG views of an RGBN image: `normals.png` (16-bit, n·0.5+0.5, OpenGL convention:
//! green is +y up, black outside the mask), `albedo.png` (8-bit sRGB, scaled so the 99th
//! percentile is white), `mask.png`, `confidence.png` and `edges.png`.

use std::path::Path;

use rayon::prelude::*;

use super::{DepthEdges, Rgbn};
use crate::colour::srgb_u8;
use crate::stack::image_io;
use crate::stack::Image16;
use crate::Result;

pub fn write_normals_png(path: &Path, r: &Rgbn) -> Result<()> {
    let mut img = Image16::new(r.width, r.height, 3);
    for i in 0..r.pixels() {
        if r.mask[i] {
            for c in 0..3 {
                let v = (r.normal[i][c] * 0.5 + 0.5).clamp(0.0, 1.0);
                img.data[i * 3 + c] = (v * 65535.0).round() as u16;
            }
        }
    }
    image_io::save_png16(path, &img)
}

/// Decode a `normals.png` back to unit normals (zero where black).
pub fn read_normals_png(path: &Path) -> Result<(usize, usize, Vec<[f32; 3]>)> {
    let l = image_io::load(path, image_io::LoadOptions::default())?;
    let white = f32::from(l.white_level);
    let img = crate::stack::to_rgb(&l.image);
    let normals = (0..img.pixels())
        .map(|i| {
            let p = img.rgb(i);
            if p == [0, 0, 0] {
                return [0.0; 3];
            }
            let n = p.map(|v| f32::from(v) / white * 2.0 - 1.0);
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-6);
            n.map(|v| v / len)
        })
        .collect();
    Ok((img.width, img.height, normals))
}

pub fn write_albedo_png(path: &Path, r: &Rgbn) -> Result<()> {
    let white = r.white_point();
    let mut data = vec![0u8; r.pixels() * 3];
    for i in 0..r.pixels() {
        if r.mask[i] {
            for c in 0..3 {
                data[i * 3 + c] = srgb_u8(r.albedo[i][c] / white);
            }
        }
    }
    image_io::save_png8(path, r.width, r.height, 3, &data)
}

pub fn write_mask_png(path: &Path, r: &Rgbn) -> Result<()> {
    let data: Vec<u8> = r.mask.iter().map(|&m| if m { 255 } else { 0 }).collect();
    image_io::save_png8(path, r.width, r.height, 1, &data)
}

pub fn write_confidence_png(path: &Path, r: &Rgbn) -> Result<()> {
    let data: Vec<u8> = r
        .confidence
        .iter()
        .zip(&r.mask)
        .map(|(&c, &m)| {
            if m {
                (c.clamp(0.0, 1.0) * 255.0).round() as u8
            } else {
                0
            }
        })
        .collect();
    image_io::save_png8(path, r.width, r.height, 1, &data)
}

/// `edges.png`: RGB, strength in every channel's brightness, the occluder direction as
/// hue-free colour: R = 0.5 + 0.5·dx, G = 0.5 + 0.5·dy, B = strength (black = no edge).
pub fn write_edges_png(path: &Path, width: usize, height: usize, e: &DepthEdges) -> Result<()> {
    let mut data = vec![0u8; width * height * 3];
    for i in 0..width * height {
        let s = e.strength[i].clamp(0.0, 1.0);
        if s > 0.0 {
            let d = e.occluder_dir[i];
            data[i * 3] = ((0.5 + 0.5 * d[0]).clamp(0.0, 1.0) * 255.0).round() as u8;
            data[i * 3 + 1] = ((0.5 + 0.5 * d[1]).clamp(0.0, 1.0) * 255.0).round() as u8;
            data[i * 3 + 2] = (s * 255.0).round() as u8;
        }
    }
    image_io::save_png8(path, width, height, 3, &data)
}

/// Write every PNG view of `r` into `dir`.
pub fn write_all(dir: &Path, r: &Rgbn) -> Result<Vec<String>> {
    type Writer<'a> = Box<dyn Fn(&Path) -> Result<()> + Sync + 'a>;
    let mut views: Vec<(&str, Writer<'_>)> = vec![
        ("normals.png", Box::new(|p| write_normals_png(p, r))),
        ("albedo.png", Box::new(|p| write_albedo_png(p, r))),
        ("mask.png", Box::new(|p| write_mask_png(p, r))),
        ("confidence.png", Box::new(|p| write_confidence_png(p, r))),
    ];
    if let Some(e) = &r.edges {
        views.push(("edges.png", Box::new(move |p| write_edges_png(p, r.width, r.height, e))));
    }
    // One file per core at a time: each PNG compresses on one thread, and one after
    // the other they took a fifth of `rgbn solve`'s wall time.
    views.par_iter().try_for_each(|(name, write)| write(&dir.join(name)))?;
    Ok(views.into_iter().map(|(name, _)| name.to_string()).collect())
}
