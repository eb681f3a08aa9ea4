//! The solver's accuracy bars on the simulator, in-process (frames rendered straight into a
//! stack, true lights, no calibration in the way): robust vs ls accuracy away from depth
//! edges, depth-edge F1 and occluder direction, near lights beating directional ones,
//! and `ls` being exactly the DiLiGenT baseline arithmetic.

mod common;

use rgbn::geom;
use rgbn::ps::{self, edge_eval, edges, Method, NearMode, SolveOptions};
use rgbn::rgbn::Rgbn;
use rgbn::sim::{eval, frames, truth, LightRig, SimConfig, SimWorld};
use rgbn::stack::Lights;
use rgbn::stack::Stack;

/// Render every light of `cfg`, dark-subtracted, with the true lights.
fn render(cfg: SimConfig) -> (Stack, Lights, Rgbn) {
    let world = SimWorld::new(cfg);
    let stack = frames::render_stack(&world, true).unwrap();
    (stack, truth::lights(&world), truth::rgbn(&world))
}

fn error_away_from_edges(est: &Rgbn, t: &Rgbn) -> eval::NormalError {
    let e = t.edges.as_ref().unwrap();
    let m = eval::away_from_edges(&t.mask, e, t.width, t.height, 2);
    eval::normal_error(est, &t.normal, &m)
}

fn solve(stack: &Stack, lights: &Lights, method: Method, near: NearMode) -> Rgbn {
    let opts = SolveOptions {
        method,
        near,
        ..Default::default()
    };
    ps::solve(stack, lights, None, &opts).unwrap().0
}

#[test]
fn default_scene_robust_beats_ls_and_depth_edges_are_found() {
    let (stack, lights, t) = render(SimConfig::default());
    let robust = solve(&stack, &lights, Method::Robust, NearMode::Auto);
    let ls = solve(&stack, &lights, Method::Ls, NearMode::Auto);
    let er = error_away_from_edges(&robust, &t);
    let el = error_away_from_edges(&ls, &t);
    eprintln!(
        "robust {:.3}° (p95 {:.2}), ls {:.3}° (p95 {:.2})",
        er.mean_deg, er.p95_deg, el.mean_deg, el.p95_deg
    );
    assert_eq!(er.unsolved, 0);
    assert!(er.mean_deg <= 1.5, "robust {}", er.mean_deg);
    assert!(
        el.mean_deg >= 3.0,
        "ls should be several degrees off, got {}",
        el.mean_deg
    );
    for i in 0..robust.pixels() {
        assert!(robust.normal[i].iter().chain(&robust.albedo[i]).all(|v| v.is_finite()));
    }

    let e = edges::depth_edges(&stack, &lights, &robust.mask, &edges::EdgeOptions::default()).unwrap();
    let s = edge_eval::score(&e, t.edges.as_ref().unwrap(), t.width, t.height, 1);
    eprintln!("edges {s:?}");
    assert!(s.f1 >= 0.9, "edge F1 {}", s.f1);
    assert!(s.direction_ok >= 0.95, "direction right on {}", s.direction_ok);
}

#[test]
fn near_light_solver_beats_the_directional_one_on_a_near_dome() {
    let cfg = SimConfig {
        rig: LightRig::NearDome { distance_widths: 3.0 },
        width: 256,
        height: 192,
        ..Default::default()
    };
    let (stack, lights, t) = render(cfg);
    assert!(lights.lights.iter().all(|l| l.position.is_some()));
    let near = solve(&stack, &lights, Method::Robust, NearMode::Auto);
    let far = solve(&stack, &lights, Method::Robust, NearMode::Off);
    let en = error_away_from_edges(&near, &t);
    let ef = error_away_from_edges(&far, &t);
    eprintln!("near {:.3}°, directional {:.3}°", en.mean_deg, ef.mean_deg);
    assert!(
        en.mean_deg < 0.6 * ef.mean_deg,
        "near {} vs directional {}",
        en.mean_deg,
        ef.mean_deg
    );
    assert!(en.mean_deg <= 1.5, "near {}", en.mean_deg);
}

#[test]
fn ls_is_the_diligent_baseline_arithmetic() {
    // A small synthetic stack with clipping and shadows; the baseline computed here in
    // f64 from its definition (divide by intensity, BT.601 grey, clip at 1, LS over all).
    let (stack, mut lights) = rgbn::sim::synth::stack(96, 64, 12, 3).unwrap();
    for (k, l) in lights.lights.iter_mut().enumerate() {
        l.intensity = [0.7 + 0.02 * k as f64, 0.8, 0.9 - 0.01 * k as f64];
    }
    let got = solve(&stack, &lights, Method::Ls, NearMode::Auto);
    let luma = [0.2989, 0.5870, 0.1140];
    let mut ata = [[0.0; 3]; 3];
    for l in &lights.lights {
        for a in 0..3 {
            for b in 0..3 {
                ata[a][b] += l.direction[a] * l.direction[b];
            }
        }
    }
    let inv = geom::invert3(ata).unwrap();
    let mut worst = 0.0f64;
    for i in 0..stack.pixels() {
        let mut atb = [0.0; 3];
        for (k, l) in lights.lights.iter().enumerate() {
            let p = stack.frames[k].image.rgb(i);
            let g: f64 = (0..3)
                .map(|c| luma[c] * f64::from(p[c]) / 65535.0 / l.intensity[c])
                .sum::<f64>()
                .min(1.0);
            for a in 0..3 {
                atb[a] += l.direction[a] * g;
            }
        }
        let b = [geom::dot(inv[0], atb), geom::dot(inv[1], atb), geom::dot(inv[2], atb)];
        match geom::normalize(b) {
            Some(n) => {
                assert!(got.mask[i], "pixel {i} should be solved");
                let e = geom::angle_deg_f32(got.normal[i], [n[0] as f32, n[1] as f32, n[2] as f32]);
                worst = worst.max(e);
            }
            None => assert!(!got.mask[i]),
        }
    }
    assert!(worst < 0.01, "worst {worst}°");
}

/// Every kernel build this CPU can run (AVX-512VL, AVX2 only, portable) gives the same
/// normals through the real binary: the environment switches reach kernels that the
/// default run on this machine would never take.
#[test]
fn every_kernel_build_gives_the_same_normals() {
    let args = [
        "bench", "solve", "--width", "203", "--height", "61", "--lights", "20", "--repeat", "1",
    ];
    let run = |env: &[(&str, &str)]| {
        let mut a: Vec<&str> = args.to_vec();
        a.push("--json");
        let mut cmd = common::rgbn();
        cmd.args(&a);
        for (k, v) in env {
            cmd.env(k, v);
        }
        let out = cmd.output().expect("run rgbn");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        (
            v["ls_normal_mae_deg"].as_f64().unwrap(),
            v["robust_normal_mae_deg"].as_f64().unwrap(),
        )
    };
    let best = run(&[]);
    for env in [[("RGBN_NO_AVX512", "1")], [("RGBN_PORTABLE", "1")]] {
        let other = run(&env);
        eprintln!("default {best:?}, {env:?} {other:?}");
        assert!((best.0 - other.0).abs() < 1e-3, "ls {best:?} vs {other:?} with {env:?}");
        assert!(
            (best.1 - other.1).abs() < 1e-2,
            "robust {best:?} vs {other:?} with {env:?}"
        );
    }
    // The errors are the solvers' own (a synthetic scene with shadows and speculars).
    assert!(best.1 < best.0, "robust {} should beat ls {}", best.1, best.0);
}
