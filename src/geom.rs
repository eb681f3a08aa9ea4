//! Small 3-vector helpers on `[f64; 3]`. Normalisation returns `None` instead of NaN.

pub type Vec3 = [f64; 3];

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Unit vector along `a`, or `None` when `a` is too short (or not finite) to have a direction.
pub fn normalize(a: Vec3) -> Option<Vec3> {
    let n = norm(a);
    if n.is_finite() && n > 1e-12 {
        Some(scale(a, 1.0 / n))
    } else {
        None
    }
}

/// Angle between two directions in degrees, robust near 0° and 180° (atan2 form).
pub fn angle_deg(a: Vec3, b: Vec3) -> f64 {
    norm(cross(a, b)).atan2(dot(a, b)).to_degrees()
}

/// Same as [`angle_deg`] for f32 normals.
pub fn angle_deg_f32(a: [f32; 3], b: [f32; 3]) -> f64 {
    angle_deg(
        [f64::from(a[0]), f64::from(a[1]), f64::from(a[2])],
        [f64::from(b[0]), f64::from(b[1]), f64::from(b[2])],
    )
}

/// How far the directions behind the normal equations `a` = Σ w·l·lᵀ (packed: xx, xy,
/// xz, yy, yz, zz) leave their best plane: det / (trace · Σ principal 2×2 minors), which
/// for eigenvalues λ1 ≥ λ2 ≥ λ3 is close to λ3 / (λ1 + λ2). 0 for directions in one
/// plane through the origin, 1/9 for directions spread evenly over the sphere, sin²θ/4
/// for a narrow cone of half-angle θ. Scale-free, so the same test holds for any light
/// count and albedo.
pub fn off_plane(a: [f64; 6]) -> f64 {
    let [xx, xy, xz, yy, yz, zz] = a;
    let c0 = yy * zz - yz * yz;
    let c3 = xx * zz - xz * xz;
    let c5 = xx * yy - xy * xy;
    let det = xx * c0 + xy * (xz * yz - xy * zz) + xz * (xy * yz - xz * yy);
    let scale = (xx + yy + zz) * (c0 + c3 + c5);
    if scale > 0.0 && det.is_finite() {
        (det / scale).max(0.0)
    } else {
        0.0
    }
}

/// Solve the symmetric 3x3 system `a x = b`; `None` when it is (nearly) singular.
pub fn solve3(a: [[f64; 3]; 3], b: Vec3) -> Option<Vec3> {
    let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    let scale_ref = a[0][0].abs() + a[1][1].abs() + a[2][2].abs();
    if !det.is_finite() || det.abs() <= 1e-12 * scale_ref.powi(3).max(1e-300) {
        return None;
    }
    let inv = invert3_with_det(a, det);
    Some([
        inv[0][0] * b[0] + inv[0][1] * b[1] + inv[0][2] * b[2],
        inv[1][0] * b[0] + inv[1][1] * b[1] + inv[1][2] * b[2],
        inv[2][0] * b[0] + inv[2][1] * b[1] + inv[2][2] * b[2],
    ])
}

/// Inverse of a 3x3 matrix; `None` when singular.
pub fn invert3(a: [[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    if !det.is_finite() || det.abs() < 1e-300 {
        return None;
    }
    Some(invert3_with_det(a, det))
}

fn invert3_with_det(a: [[f64; 3]; 3], det: f64) -> [[f64; 3]; 3] {
    let d = 1.0 / det;
    [
        [
            (a[1][1] * a[2][2] - a[1][2] * a[2][1]) * d,
            (a[0][2] * a[2][1] - a[0][1] * a[2][2]) * d,
            (a[0][1] * a[1][2] - a[0][2] * a[1][1]) * d,
        ],
        [
            (a[1][2] * a[2][0] - a[1][0] * a[2][2]) * d,
            (a[0][0] * a[2][2] - a[0][2] * a[2][0]) * d,
            (a[0][2] * a[1][0] - a[0][0] * a[1][2]) * d,
        ],
        [
            (a[1][0] * a[2][1] - a[1][1] * a[2][0]) * d,
            (a[0][1] * a[2][0] - a[0][0] * a[2][1]) * d,
            (a[0][0] * a[1][1] - a[0][1] * a[1][0]) * d,
        ],
    ]
}

/// A sphere's image circle, in pixel coordinates (col, row of the centre; radius in px).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Circle {
    pub x: f64,
    pub y: f64,
    pub r: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Σ l·lᵀ over `dirs`, packed as [`off_plane`] takes it.
    fn packed(dirs: &[Vec3]) -> [f64; 6] {
        let mut a = [0.0; 6];
        for l in dirs {
            for (v, (i, j)) in a.iter_mut().zip([(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]) {
                *v += l[i] * l[j];
            }
        }
        a
    }

    /// 0 in one plane, 1/9 for the three axes, about sin²θ/4 for a ring of half-angle θ,
    /// whatever the scale; and between, growing as the lights leave the plane.
    #[test]
    fn off_plane_measures_the_lights_spread_out_of_their_plane() {
        let arc: Vec<Vec3> = (0..6)
            .map(|i| normalize([1.0, i as f64 - 2.0, 0.5 * i as f64]).unwrap())
            .collect();
        let in_plane = off_plane(packed(&arc));
        assert!(in_plane.abs() < 1e-12, "{in_plane}");
        let axes = packed(&[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!((off_plane(axes) - 1.0 / 9.0).abs() < 1e-12);
        assert!((off_plane(axes.map(|v| 40.0 * v)) - 1.0 / 9.0).abs() < 1e-12);
        for deg in [2.0f64, 10.0] {
            let t = deg.to_radians();
            let ring: Vec<Vec3> = (0..12)
                .map(|i| {
                    let a = f64::from(i) * std::f64::consts::TAU / 12.0;
                    [t.sin() * a.cos(), t.sin() * a.sin(), t.cos()]
                })
                .collect();
            let want = t.sin().powi(2) / 4.0;
            let got = off_plane(packed(&ring));
            assert!((got / want - 1.0).abs() < 0.05, "{deg}°: {got} vs {want}");
        }
        let mut last = 0.0;
        for lift in [1e-3, 1e-2, 1e-1] {
            let mut lifted = arc.clone();
            lifted[3] = normalize(add(lifted[3], [0.0, 0.0, lift])).unwrap();
            let v = off_plane(packed(&lifted));
            assert!(v > last, "{lift}: {v} after {last}");
            last = v;
        }
    }

    #[test]
    fn angle_is_exact_at_extremes() {
        assert!(angle_deg([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]).abs() < 1e-12);
        assert!((angle_deg([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]) - 90.0).abs() < 1e-12);
        assert!((angle_deg([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]) - 180.0).abs() < 1e-12);
    }

    #[test]
    fn solve3_inverts() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x = [1.0, -2.0, 0.5];
        let b = [dot(a[0], x), dot(a[1], x), dot(a[2], x)];
        let got = solve3(a, b).unwrap();
        for i in 0..3 {
            assert!((got[i] - x[i]).abs() < 1e-12);
        }
        assert!(solve3([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]], b).is_none());
        assert!(normalize([0.0, 0.0, 0.0]).is_none());
        assert!(normalize([f64::NAN, 0.0, 1.0]).is_none());
    }
}
