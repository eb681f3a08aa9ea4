//! Real photographs (`../shared/data/psmImages`, 12 lights, 8-bit): every object solves,
//! and the robust solver adds no speckle at shadow boundaries beyond the data's own
//! detail. Plain least squares never switches lights on and off, so its normal map is
//! the reference for how much pixel-to-pixel variation the surface itself has.

mod common;

use rgbn::geom;
use rgbn::ps::{self, Method, SolveOptions};
use rgbn::rgbn::Rgbn;
use rgbn::stack::input::{self, InputOptions};

/// Fraction of solved pixels (with all 8 neighbours solved) whose normal is more than 10°
/// from the mean normal of its neighbours: isolated flips, not smooth shape.
fn speckle(r: &Rgbn) -> f64 {
    let (w, h) = (r.width, r.height);
    let (mut n, mut bad) = (0usize, 0usize);
    for row in 1..h - 1 {
        for col in 1..w - 1 {
            let i = row * w + col;
            if !r.mask[i] {
                continue;
            }
            let mut acc = [0.0f64; 3];
            let mut all = true;
            for dr in -1i64..=1 {
                for dc in -1i64..=1 {
                    if dr == 0 && dc == 0 {
                        continue;
                    }
                    let j = (row as i64 + dr) as usize * w + (col as i64 + dc) as usize;
                    all &= r.mask[j];
                    for c in 0..3 {
                        acc[c] += f64::from(r.normal[j][c]);
                    }
                }
            }
            if !all {
                continue;
            }
            let Some(m) = geom::normalize(acc) else { continue };
            n += 1;
            if geom::angle_deg_f32(r.normal[i], [m[0] as f32, m[1] as f32, m[2] as f32]) > 10.0 {
                bad += 1;
            }
        }
    }
    bad as f64 / n.max(1) as f64
}

#[test]
fn every_object_solves_without_speckle_at_shadow_boundaries() {
    let Some(psm) = common::psm_images() else { return };
    let opts = InputOptions {
        lights: Some(psm.join("reference-lights.txt")),
        ..Default::default()
    };
    for obj in ["buddha", "cat", "horse", "owl", "rock", "gray"] {
        let inp = input::load(&psm.join(obj), &opts).unwrap();
        let lights = inp.lights.as_ref().unwrap();
        let mask = inp.stack.mask.clone().expect("mask");
        let solve = |method| {
            let o = SolveOptions {
                method,
                ..Default::default()
            };
            ps::solve(&inp.stack, lights, None, &o).unwrap()
        };
        let (robust, stats) = solve(Method::Robust);
        let (ls, _) = solve(Method::Ls);
        let (sr, sl) = (speckle(&robust), speckle(&ls));
        let holes = (0..robust.pixels())
            .filter(|&i| mask.data[i] && !robust.mask[i])
            .count();
        eprintln!(
            "{obj}: solved {}/{}, speckle robust {sr:.4} ls {sl:.4}, holes {holes}",
            stats.solved,
            mask.count()
        );
        // Pixels only one or two lights reach are solved from their shadows too
        // (`ps::pixel::few_lit`), unless their albedo says the shadow is cast: rock's underside
        // and the grey sphere's rim are filled (302 and 37 holes before), and what is left
        // is cast shadow (rock under its ledge, horse between its legs: 98 and 92).
        let allowed = match obj {
            "rock" | "horse" => 120,
            _ => 0,
        };
        assert!(holes <= allowed, "{obj}: {holes} unsolved pixels inside the mask");
        assert_eq!(holes + stats.solved, mask.count(), "{obj}: solved count");
        assert!(
            stats.solved as f64 >= 0.95 * mask.count() as f64,
            "{obj} solved {}",
            stats.solved
        );
        // Before the redundancy rule (12 lights dropping lights like 32 do) cat read 2.5x
        // and rock 5x the ls level in the same 8-bit metric; now about 2x at most.
        assert!(sr <= 2.5 * sl + 0.003, "{obj}: robust speckle {sr} vs ls {sl}");
        assert!(robust.normal.iter().flatten().all(|v| v.is_finite()));
    }
}
