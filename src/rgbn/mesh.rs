//! Height-field mesh export (PLY or OBJ) for MeshLab and Blender.
//!
//! One vertex per mask pixel at (col, -row, z·z_scale) so the mesh is upright with y up
//! like the camera frame, coloured by the display albedo; two triangles per 2×2 block of
//! mask pixels, counter-clockwise seen from the camera, skipped where the depth jumps by
//! more than `max_step_px` so that occlusion boundaries are not skinned over.

use std::io::{BufWriter, Write};
use std::path::Path;

use super::plane::Plane;
use super::Rgbn;
use crate::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshParams {
    /// Multiplier of the depth (pixels) along z.
    pub z_scale: f32,
    /// Largest depth difference (pixels) inside one triangle.
    pub max_step_px: f32,
    /// Albedo white point for the vertex colours.
    pub white: f32,
}

impl Default for MeshParams {
    fn default() -> Self {
        Self {
            z_scale: 1.0,
            max_step_px: 4.0,
            white: 1.0,
        }
    }
}

/// Vertices and triangles of the height field.
pub struct Mesh {
    pub positions: Vec<[f32; 3]>,
    pub colours: Vec<[u8; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

pub fn height_field_mesh(rgbn: &Rgbn, depth_px: &Plane, params: &MeshParams) -> Mesh {
    let (w, h) = (rgbn.width, rgbn.height);
    let mut index = vec![u32::MAX; w * h];
    let mut positions = Vec::new();
    let mut colours = Vec::new();
    for i in 0..w * h {
        if !rgbn.mask[i] || !depth_px.data[i].is_finite() {
            continue;
        }
        index[i] = positions.len() as u32;
        positions.push([(i % w) as f32, -((i / w) as f32), depth_px.data[i] * params.z_scale]);
        colours.push(rgbn.albedo[i].map(|v| crate::colour::srgb_u8(v / params.white.max(1e-6))));
    }
    let mut triangles = Vec::new();
    for y in 0..h.saturating_sub(1) {
        for x in 0..w.saturating_sub(1) {
            let (tl, tr, bl, br) = (y * w + x, y * w + x + 1, (y + 1) * w + x, (y + 1) * w + x + 1);
            let tri = |a: usize, b: usize, c: usize| -> Option<[u32; 3]> {
                let ids = [index[a], index[b], index[c]];
                if ids.contains(&u32::MAX) {
                    return None;
                }
                let z = [depth_px.data[a], depth_px.data[b], depth_px.data[c]];
                let span = z.iter().cloned().fold(f32::MIN, f32::max) - z.iter().cloned().fold(f32::MAX, f32::min);
                (span <= params.max_step_px).then_some(ids)
            };
            triangles.extend(tri(tl, bl, br));
            triangles.extend(tri(tl, br, tr));
        }
    }
    Mesh {
        positions,
        colours,
        triangles,
    }
}

impl Mesh {
    /// Binary little-endian PLY with per-vertex colour.
    pub fn write_ply(&self, out: &mut impl Write) -> std::io::Result<()> {
        write!(
            out,
            "ply\nformat binary_little_endian 1.0\ncomment rgbn height field\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
            self.positions.len(),
            self.triangles.len()
        )?;
        for (p, c) in self.positions.iter().zip(&self.colours) {
            for v in p {
                out.write_all(&v.to_le_bytes())?;
            }
            out.write_all(c)?;
        }
        for t in &self.triangles {
            out.write_all(&[3u8])?;
            for v in t {
                out.write_all(&(*v as i32).to_le_bytes())?;
            }
        }
        Ok(())
    }

    /// Wavefront OBJ with the common `v x y z r g b` vertex-colour extension.
    pub fn write_obj(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(
            out,
            "# rgbn height field: {} vertices, {} triangles",
            self.positions.len(),
            self.triangles.len()
        )?;
        for (p, c) in self.positions.iter().zip(&self.colours) {
            writeln!(
                out,
                "v {} {} {} {:.4} {:.4} {:.4}",
                p[0],
                p[1],
                p[2],
                f32::from(c[0]) / 255.0,
                f32::from(c[1]) / 255.0,
                f32::from(c[2]) / 255.0
            )?;
        }
        for t in &self.triangles {
            writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?;
        }
        Ok(())
    }
}

/// Integrate the normals and write the mesh to `path` (`.ply` or `.obj`), atomically.
pub fn export_mesh(rgbn: &Rgbn, path: &Path, params: &MeshParams) -> Result<Mesh> {
    let depth = super::integrate::depth_from_normals(rgbn);
    let mesh = height_field_mesh(rgbn, &depth, params);
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let ply = match ext.as_deref() {
        Some("ply") => true,
        Some("obj") => false,
        _ => {
            return Err(Error::Invalid(format!(
                "mesh file must end in .ply or .obj: {}",
                path.display()
            )))
        }
    };
    crate::atomic::write_with(path, |f| {
        let mut b = BufWriter::new(f);
        if ply {
            mesh.write_ply(&mut b)?;
        } else {
            mesh.write_obj(&mut b)?;
        }
        b.flush()
    })?;
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rgbn::synthetic;

    #[test]
    fn ply_header_counts_match_the_body() {
        let s = synthetic::sphere(24, 20, 8.0);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.ply");
        let mesh = export_mesh(&s, &path, &MeshParams::default()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes);
        let end = text.find("end_header\n").unwrap() + "end_header\n".len();
        let body = bytes.len() - end;
        assert_eq!(body, mesh.positions.len() * 15 + mesh.triangles.len() * 13);
        assert!(text.contains(&format!("element vertex {}", s.mask.iter().filter(|&&m| m).count())));
        assert!(!mesh.triangles.is_empty());
    }

    #[test]
    fn steps_are_not_skinned_and_obj_is_one_based() {
        let s = synthetic::box_with_step(30, 24);
        // A 10 px cliff between columns 14 and 15.
        let depth = Plane::from_fn(30, 24, |i| if i % 30 < 15 { 0.0 } else { 10.0 });
        let all = height_field_mesh(
            &s,
            &depth,
            &MeshParams {
                max_step_px: 1e9,
                ..MeshParams::default()
            },
        );
        let cut = height_field_mesh(
            &s,
            &depth,
            &MeshParams {
                max_step_px: 4.0,
                ..MeshParams::default()
            },
        );
        // Exactly the two triangles per row of the block straddling the cliff are gone.
        assert_eq!(all.triangles.len() - cut.triangles.len(), 2 * 23);
        let mut obj = Vec::new();
        all.write_obj(&mut obj).unwrap();
        let text = String::from_utf8(obj).unwrap();
        assert!(text.lines().any(|l| l.starts_with("f 1 ")));
        assert!(export_mesh(&s, Path::new("/tmp/x.stl"), &MeshParams::default()).is_err());
    }
}
