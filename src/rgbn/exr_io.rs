//! `rgbn.exr`: one multi-channel float OpenEXR holding every field of an [`Rgbn`], so
//! nothing is lost between stages. Channels: `R G B` (albedo, so any viewer shows the
//! colour), `normal.X normal.Y normal.Z`, `mask`, `confidence`, `inliers`, and, when
//! depth edges exist, `edge.strength edge.dirX edge.dirY`.

use std::io::Cursor;
use std::path::Path;

use exr::prelude::*;

use super::{DepthEdges, Rgbn};
use crate::{atomic, Error as RgbnError, Result};

/// Write named f32 channels of a `width` x `height` image as one EXR layer, atomically.
pub fn write_channels(path: &Path, width: usize, height: usize, channels: &[(&str, &[f32])]) -> Result<()> {
    for (name, data) in channels {
        if data.len() != width * height {
            return Err(RgbnError::Invalid(format!(
                "EXR channel {name} has {} samples, expected {}",
                data.len(),
                width * height
            )));
        }
    }
    let list: Vec<AnyChannel<FlatSamples>> = channels
        .iter()
        .map(|(name, data)| AnyChannel::new(*name, FlatSamples::F32(data.to_vec())))
        .collect();
    // Blocks compress in parallel; in increasing order they are written in image order
    // whatever order they finish in, so the same image always gives the same bytes.
    let encoding = Encoding {
        line_order: LineOrder::Increasing,
        ..Encoding::FAST_LOSSLESS
    };
    let layer = Layer::new(
        (width, height),
        LayerAttributes::named("rgbn"),
        encoding,
        AnyChannels::sort(list.into()),
    );
    let mut buf = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut buf)
        .map_err(|e| RgbnError::Invalid(format!("cannot encode {}: {e}", path.display())))?;
    atomic::write(path, &buf.into_inner())
}

/// Named channels of one image, each `width * height` samples.
pub type Channels = Vec<(String, Vec<f32>)>;

/// Read every channel of the first layer as f32: (width, height, channels).
pub fn read_channels(path: &Path) -> Result<(usize, usize, Channels)> {
    let image = read_first_flat_layer_from_file(path).map_err(|e| RgbnError::Image {
        message: e.to_string(),
        path: path.to_path_buf(),
    })?;
    let layer = image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let chans = layer
        .channel_data
        .list
        .into_iter()
        .map(|c| {
            let data: Vec<f32> = match c.sample_data {
                FlatSamples::F16(v) => v.into_iter().map(f16::to_f32).collect(),
                FlatSamples::F32(v) => v,
                FlatSamples::U32(v) => v.into_iter().map(|x| x as f32).collect(),
            };
            (c.name.to_string(), data)
        })
        .collect();
    Ok((w, h, chans))
}

/// Write an [`Rgbn`] as `rgbn.exr`.
pub fn write_rgbn(path: &Path, r: &Rgbn) -> Result<()> {
    let col = |f: &dyn Fn(usize) -> f32| -> Vec<f32> { (0..r.pixels()).map(f).collect() };
    let red = col(&|i| r.albedo[i][0]);
    let green = col(&|i| r.albedo[i][1]);
    let blue = col(&|i| r.albedo[i][2]);
    let nx = col(&|i| r.normal[i][0]);
    let ny = col(&|i| r.normal[i][1]);
    let nz = col(&|i| r.normal[i][2]);
    let mask = col(&|i| if r.mask[i] { 1.0 } else { 0.0 });
    let inliers = col(&|i| f32::from(r.inliers[i]));
    let mut chans: Vec<(&str, &[f32])> = vec![
        ("R", &red),
        ("G", &green),
        ("B", &blue),
        ("normal.X", &nx),
        ("normal.Y", &ny),
        ("normal.Z", &nz),
        ("mask", &mask),
        ("confidence", &r.confidence),
        ("inliers", &inliers),
    ];
    let (ex, ey);
    if let Some(e) = &r.edges {
        ex = e.occluder_dir.iter().map(|d| d[0]).collect::<Vec<_>>();
        ey = e.occluder_dir.iter().map(|d| d[1]).collect::<Vec<_>>();
        chans.push(("edge.strength", &e.strength));
        chans.push(("edge.dirX", &ex));
        chans.push(("edge.dirY", &ey));
    }
    write_channels(path, r.width, r.height, &chans)
}

/// Read an `rgbn.exr`. Missing optional channels (confidence, inliers, edges) get
/// defaults; non-finite samples are zeroed so no NaN enters a renderer.
pub fn read_rgbn(path: &Path) -> Result<Rgbn> {
    let (w, h, chans) = read_channels(path)?;
    let find = |name: &str| chans.iter().find(|(n, _)| n == name).map(|(_, d)| d.as_slice());
    let need = |name: &str| {
        find(name).ok_or_else(|| RgbnError::format(format!("not an RGBN image: no {name} channel"), path, None))
    };
    let (red, green, blue) = (need("R")?, need("G")?, need("B")?);
    let (nx, ny, nz) = (need("normal.X")?, need("normal.Y")?, need("normal.Z")?);
    let mask = need("mask")?;
    let clean = |v: f32| if v.is_finite() { v } else { 0.0 };
    let mut r = Rgbn::empty(w, h);
    for i in 0..w * h {
        let n = [clean(nx[i]), clean(ny[i]), clean(nz[i])];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let inside = mask[i] > 0.5 && len > 0.5;
        r.mask[i] = inside;
        if inside {
            r.normal[i] = [n[0] / len, n[1] / len, n[2] / len];
            r.albedo[i] = [
                clean(red[i]).max(0.0),
                clean(green[i]).max(0.0),
                clean(blue[i]).max(0.0),
            ];
            r.confidence[i] = find("confidence").map_or(1.0, |c| clean(c[i]));
            r.inliers[i] = find("inliers").map_or(0, |c| clean(c[i]).clamp(0.0, 65535.0) as u16);
        }
    }
    if let (Some(s), Some(dx), Some(dy)) = (find("edge.strength"), find("edge.dirX"), find("edge.dirY")) {
        r.edges = Some(DepthEdges {
            strength: s.iter().map(|&v| clean(v)).collect(),
            occluder_dir: dx.iter().zip(dy).map(|(&a, &b)| [clean(a), clean(b)]).collect(),
        });
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_with_edges() {
        let mut r = Rgbn::empty(5, 3);
        for i in 0..15 {
            if i % 3 != 0 {
                r.mask[i] = true;
                let a = i as f32 * 0.1;
                let n = [a.sin() * 0.5, a.cos() * 0.5, 0.0];
                let nz = (1.0 - n[0] * n[0] - n[1] * n[1]).sqrt();
                r.normal[i] = [n[0], n[1], nz];
                r.albedo[i] = [a, 0.5, 1.0 - a * 0.5];
                r.confidence[i] = 0.25;
                r.inliers[i] = i as u16;
            }
        }
        r.edges = Some(DepthEdges {
            strength: vec![0.5; 15],
            occluder_dir: vec![[1.0, 0.0]; 15],
        });
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("rgbn.exr");
        write_rgbn(&p, &r).unwrap();
        let back = read_rgbn(&p).unwrap();
        assert_eq!(back.mask, r.mask);
        assert_eq!(back.inliers, r.inliers);
        assert_eq!(back.edges, r.edges);
        for i in 0..15 {
            for c in 0..3 {
                assert!((back.normal[i][c] - r.normal[i][c]).abs() < 1e-6);
                assert!((back.albedo[i][c] - r.albedo[i][c]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn the_same_image_always_gives_the_same_bytes() {
        // Enough blocks that the parallel compression finishes them out of order.
        let (w, h) = (512, 384);
        let noise: Vec<f32> = (0..w * h)
            .map(|i| ((i as f32 * 12.9898).sin() * 43758.547).fract())
            .collect();
        let d = tempfile::tempdir().unwrap();
        let first = d.path().join("first.exr");
        write_channels(&first, w, h, &[("a", &noise), ("b", &noise)]).unwrap();
        let want = std::fs::read(&first).unwrap();
        for k in 0..6 {
            let p = d.path().join(format!("again-{k}.exr"));
            write_channels(&p, w, h, &[("a", &noise), ("b", &noise)]).unwrap();
            assert!(std::fs::read(&p).unwrap() == want, "write {k} differs from the first");
        }
    }
}
