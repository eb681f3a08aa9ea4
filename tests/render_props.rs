//! Property tests: no NaN or Inf in any style's output (checked in linear floats, before
//! 8-bit conversion hides them) nor in the toolbox, for any valid input: masks with holes,
//! normals at grazing angles or slightly back-facing, zero albedo, huge albedo, depth
//! edges or none.

use proptest::prelude::*;

use rgbn::render::{render_linear, RenderOptions, STYLES};
use rgbn::rgbn::curvature::CurvatureField;
use rgbn::rgbn::filter::{Gradient, NZ_MIN};
use rgbn::rgbn::integrate::depth_from_normals;
use rgbn::rgbn::{DepthEdges, Rgbn};

fn arb_rgbn() -> impl Strategy<Value = Rgbn> {
    (6usize..20, 5usize..16)
        .prop_flat_map(|(w, h)| {
            let n = w * h;
            (
                Just((w, h)),
                prop::collection::vec(any::<bool>(), n),
                prop::collection::vec((-1.0f32..1.0, -1.0f32..1.0, -0.05f32..1.0), n),
                prop::collection::vec((0.0f32..3.0, 0.0f32..3.0, 0.0f32..3.0), n),
                prop::option::of(prop::collection::vec((0.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0), n)),
                0u8..3,
            )
        })
        .prop_map(|((w, h), mask, normals, albedo, edges, grazing)| {
            let mut r = Rgbn::empty(w, h);
            for i in 0..w * h {
                if !mask[i] {
                    continue;
                }
                let (mut x, mut y, mut z) = normals[i];
                if grazing == 1 {
                    // Everything at grazing incidence.
                    z = z.abs() * 1e-3;
                }
                let len = (x * x + y * y + z * z).sqrt();
                if len < 1e-3 {
                    (x, y, z) = (0.0, 0.0, 1.0);
                } else {
                    (x, y, z) = (x / len, y / len, z / len);
                }
                r.mask[i] = true;
                r.normal[i] = [x, y, z];
                r.albedo[i] = [albedo[i].0, albedo[i].1, albedo[i].2];
                r.confidence[i] = 1.0;
            }
            if let Some(e) = edges {
                r.edges = Some(DepthEdges {
                    strength: e.iter().map(|t| t.0).collect(),
                    occluder_dir: e.iter().map(|t| [t.1, t.2]).collect(),
                });
            }
            r
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn no_style_ever_outputs_nan(r in arb_rgbn()) {
        let opts = RenderOptions::default();
        for style in STYLES {
            let c = render_linear(&r, style, &opts).unwrap();
            prop_assert!(c.is_finite(), "{} produced a non-finite value", style);
        }
    }

    #[test]
    fn toolbox_stays_finite(r in arb_rgbn()) {
        let g = Gradient::from_rgbn(&r, NZ_MIN);
        for sigma in [0.0f32, 1.5, 6.0] {
            let c = CurvatureField::from_smoothed(&g.smooth(sigma)).full(r.width, r.height);
            for p in [&c.mean, &c.gauss, &c.k1, &c.k2, &c.radial, &c.e1x, &c.e2y] {
                prop_assert!(p.is_finite());
            }
        }
        prop_assert!(depth_from_normals(&r).is_finite());
    }
}
