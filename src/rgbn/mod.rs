//! The RGBN image (colour plus a normal per pixel) and its toolbox.
//!
//! Normals are unit vectors in the camera frame: x right, y up, z towards the camera.
//! Pixel `i = row * width + col`, row 0 at the top. Outside the mask every field is
//! zero (never NaN), so kernels may read any pixel without checking for NaN.

pub mod accuracy;
pub mod bilateral;
pub mod bilateral_lanes;
pub mod counting_sort;
pub mod curvature;
pub mod depth_edges;
pub mod depth_layers;
pub mod domain_transform;
pub mod exr_io;
pub mod fft;
pub mod filter;
pub mod integrate;
pub mod lab;
pub mod mesh;
pub mod plane;
pub mod png_out;
pub mod pyramid;
pub mod reuse;
pub mod segment;
pub mod synthetic;
pub mod visibility;

/// A directional discontinuity map (Raskar et al. 2004): how strongly each pixel is a
/// depth edge, and the image-plane unit vector (x right, y up) towards the occluder.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthEdges {
    pub strength: Vec<f32>,
    pub occluder_dir: Vec<[f32; 2]>,
}

/// Colour and normal per pixel, with the solver's bookkeeping.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgbn {
    pub width: usize,
    pub height: usize,
    /// Linear albedo per channel, relative to the brightest light's intensity.
    pub albedo: Vec<[f32; 3]>,
    /// Unit normal in the camera frame, `[0, 0, 0]` outside the mask.
    pub normal: Vec<[f32; 3]>,
    pub mask: Vec<bool>,
    /// 0 (no trust) to 1 (full trust): how well the inliers fit the Lambertian model.
    pub confidence: Vec<f32>,
    /// How many lights the solver kept at each pixel.
    pub inliers: Vec<u16>,
    pub edges: Option<DepthEdges>,
}

impl Rgbn {
    /// An all-masked-out image of the given size.
    pub fn empty(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            albedo: vec![[0.0; 3]; n],
            normal: vec![[0.0; 3]; n],
            mask: vec![false; n],
            confidence: vec![0.0; n],
            inliers: vec![0; n],
            edges: None,
        }
    }

    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// A robust white point for albedo display: the 99th percentile of the masked
    /// albedo's brightest channel, so that a few specular outliers do not make
    /// everything dark (1 when nothing is lit).
    pub fn white_point(&self) -> f32 {
        use rayon::prelude::*;
        let mut v: Vec<f32> = self
            .albedo
            .par_iter()
            .zip(self.mask.par_iter())
            .filter(|(_, &m)| m)
            .map(|(a, _)| a[0].max(a[1]).max(a[2]))
            .filter(|v| v.is_finite() && *v > 0.0)
            .collect();
        if v.is_empty() {
            return 1.0;
        }
        let k = ((v.len() - 1) as f32 * 0.99) as usize;
        let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
        x.max(1e-6)
    }

    /// Index of pixel (col, row).
    #[inline]
    pub fn index(&self, col: usize, row: usize) -> usize {
        row * self.width + col
    }
}
