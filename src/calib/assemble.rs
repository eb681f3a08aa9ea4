//! From resolved spheres to per-light results: highlight directions on every mirror,
//! near-light positions where two mirrors see the light, intensities and the
//! Lambertian cross-check from the white sphere, dome cross-check from a station file,
//! and the refusal to guess a light whose highlight is missing.

use serde_json::{json, Map, Value};

use super::highlight::{self, Highlight};
use super::near::{self, MirrorGeom};
use super::station_file::DomeSpec;
use super::view::ViewModel;
use super::{stats, white, CalibOptions, Calibration, FoundSphere, Resolved, SphereOrigins, SpheresReport};
use crate::geom::{self, Vec3};
use crate::stack::Stack;
use crate::stack::{Light, LightSource, Lights};
use crate::{Error, Result};

pub(super) fn lights(
    stack: &Stack,
    white_src: &Stack,
    opts: &CalibOptions,
    view: &ViewModel,
    spheres: Resolved,
) -> Result<Calibration> {
    let k_n = stack.len();
    let dome = opts.station.as_ref().and_then(|s| s.dome.as_ref());
    if let Some(d) = dome {
        if d.lights.len() != k_n {
            return Err(Error::Calibration(format!(
                "the station's dome has {} lights but the stack has {k_n} frames",
                d.lights.len()
            )));
        }
    }
    let ev = evidence(stack, white_src, opts, view, &spheres, dome);
    if let Some(((m, how), v)) = spheres.mirrors.first().zip(ev.hls.first()) {
        refuse_a_false_sphere(m, v, how)?;
    }
    let mut notes = Vec::new();
    if spheres.white.is_none() {
        notes.push("no white sphere: intensities are taken as equal".to_string());
    }
    let mut out = Vec::new();
    let mut skipped = Vec::new();
    let mut missing = Vec::new();
    let mut marks = Vec::new();
    for (k, frame) in stack.frames.iter().enumerate() {
        let file = frame.meta.file.clone();
        if opts.drop.contains(&k) {
            skipped.push((file, "dropped by the operator".to_string()));
            continue;
        }
        match ev.light(k, &file, &spheres, &mut marks) {
            Ok(light) => out.push(light),
            Err(reason) => {
                missing.push(format!("frame {file} (light {k}): {reason}"));
                skipped.push((file, reason));
            }
        }
    }
    if !missing.is_empty() && !opts.allow_missing {
        return Err(Error::Calibration(format!(
            "{} light(s) unusable, first {}; use --allow-missing to leave them out or --drop to drop them",
            missing.len(),
            missing[0]
        )));
    }
    if out.len() < 3 {
        return Err(Error::Calibration(format!(
            "only {} usable lights; photometric stereo needs at least 3",
            out.len()
        )));
    }
    if spheres.white.is_some() {
        // Relative to the brightest channel of the brightest light.
        let max = out.iter().flat_map(|l| l.intensity).fold(0.0, f64::max);
        if max <= 0.0 {
            return Err(Error::Calibration("the white sphere is black in every frame".into()));
        }
        for l in &mut out {
            l.intensity = l.intensity.map(|v| (v / max).max(1e-6));
        }
    }
    let positions_frame = ev
        .geoms
        .as_ref()
        .filter(|_| ev.positions.iter().any(Option::is_some))
        .map(|g| g.describe.clone());
    for n in &notes {
        tracing::warn!("{n}");
    }
    Ok(Calibration {
        lights: Lights { lights: out },
        spheres: SpheresReport {
            mirrors: spheres.mirrors.iter().map(|m| m.0).collect(),
            white: spheres.white.as_ref().map(|w| w.0),
            focal_px: view.focal_px,
            principal_px: view.focal_px.map(|_| view.principal),
            origin: SphereOrigins {
                mirrors: spheres.mirrors.iter().map(|m| m.1.clone()).collect(),
                white: spheres.white.as_ref().map(|w| w.1.clone()),
            },
            positions: positions_frame,
            notes,
        },
        skipped,
        marks,
        white_elsewhere: opts.white_stack.is_some(),
    })
}

/// A highlight looked for in one frame on one mirror (`None`: the frame is dropped).
type Located = Option<std::result::Result<Highlight, highlight::Missing>>;

/// Everything measured about every light, before any light is assembled.
struct Evidence<'a> {
    /// Highlights per mirror per frame.
    hls: Vec<Vec<Located>>,
    /// Directions from the scene centre (mirror, triangulation or dome).
    dirs: Vec<Option<Vec3>>,
    positions: Vec<Option<near::Triangulated>>,
    /// Positions put on the common dome radius rather than triangulated.
    on_dome: Vec<bool>,
    /// A near light's direction from the white sphere and its inverse-square scale
    /// from there to the scene centre.
    near_white: Vec<Option<(Vec3, f64)>>,
    /// The direction each light shines on the white sphere from.
    white_dirs: Vec<Option<Vec3>>,
    wfits: Vec<Option<white::WhiteFit>>,
    geoms: Option<Geoms>,
    dome: Option<&'a DomeSpec>,
}

fn evidence<'a>(
    stack: &Stack,
    white_src: &Stack,
    opts: &CalibOptions,
    view: &ViewModel,
    spheres: &Resolved,
    dome: Option<&'a DomeSpec>,
) -> Evidence<'a> {
    let k_n = stack.len();
    let background = stats::median(stack);
    let noise = stats::noise_sigma(&background, stack.width, stack.height);
    let hls: Vec<Vec<Located>> = spheres
        .mirrors
        .iter()
        .map(|(m, _)| {
            (0..k_n)
                .map(|k| {
                    (!opts.drop.contains(&k))
                        .then(|| highlight::locate_against(stack, k, m.circle, view, Some(&background), noise))
                })
                .collect()
        })
        .collect();
    let geoms = mirror_geoms(spheres, opts, view);
    // Directions first (the white sphere's intensities need them).
    let mut dirs: Vec<Option<Vec3>> = vec![None; k_n];
    let mut positions: Vec<Option<near::Triangulated>> = vec![None; k_n];
    for k in 0..k_n {
        if opts.drop.contains(&k) {
            continue;
        }
        dirs[k] = first_highlight(&hls, k).map(|d| d.0);
        if let Some(g) = &geoms {
            if let Some(t) = triangulate(&hls, k, g, view) {
                positions[k] = Some(t);
                // With a position, the direction is the one from the scene centre.
                dirs[k] = geom::normalize(geom::sub(t.position, g.scene_center)).or(dirs[k]);
            }
        }
        if dirs[k].is_none() && spheres.mirrors.is_empty() {
            dirs[k] = dome.and_then(|d| d.lights[k].unit_direction());
        }
    }
    let on_dome = match &geoms {
        Some(g) => place_on_common_dome(&hls, g, view, opts, &mut positions, &mut dirs),
        None => vec![false; k_n],
    };
    let near_white = near_white_scales(stack, spheres, geoms.as_ref(), &positions);
    let white_dirs: Vec<Option<Vec3>> = (0..k_n).map(|k| near_white[k].map(|n| n.0).or(dirs[k])).collect();
    let wfits = match &spheres.white {
        Some((w, _)) => white::fit_all(white_src, w.circle, view, &white_dirs),
        None => vec![None; k_n],
    };
    Evidence {
        hls,
        dirs,
        positions,
        on_dome,
        near_white,
        white_dirs,
        wfits,
        geoms,
        dome,
    }
}

/// The first mirror's highlight direction for light `k` (direction, mirror, confidence).
fn first_highlight(hls: &[Vec<Located>], k: usize) -> Option<(Vec3, usize, f64)> {
    hls.iter().enumerate().find_map(|(s, v)| match &v[k] {
        Some(Ok(h)) => Some((h.direction, s, h.confidence)),
        _ => None,
    })
}

/// Light `k`'s position where at least two mirrors' reflected rays cross steeply enough.
fn triangulate(hls: &[Vec<Located>], k: usize, g: &Geoms, view: &ViewModel) -> Option<near::Triangulated> {
    let rays: Vec<(Vec3, Vec3)> = hls
        .iter()
        .zip(&g.mirrors)
        .filter_map(|(v, m)| match &v[k] {
            Some(Ok(h)) => near::reflected_ray(view, *m, h.x, h.y, g.per_px),
            _ => None,
        })
        .collect();
    if rays.len() < 2 {
        return None;
    }
    let radii: Vec<f64> = g.mirrors.iter().map(|m| m.circle.r).collect();
    let least = near::min_baseline_deg(&radii);
    near::closest_point(&rays).filter(|t| t.baseline_deg >= least)
}

/// Lights whose rays crossed too shallowly: when the others stand on a common dome, put
/// them on it along their primary mirror ray. Returns which lights were so placed.
fn place_on_common_dome(
    hls: &[Vec<Located>],
    g: &Geoms,
    view: &ViewModel,
    opts: &CalibOptions,
    positions: &mut [Option<near::Triangulated>],
    dirs: &mut [Option<Vec3>],
) -> Vec<bool> {
    let mut on_dome = vec![false; positions.len()];
    let Some(radius) = common_dome_radius(positions, g.scene_center) else {
        return on_dome;
    };
    for k in 0..positions.len() {
        if positions[k].is_some() || opts.drop.contains(&k) {
            continue;
        }
        let Some(Ok(h)) = &hls[0][k] else { continue };
        let Some((o, d)) = near::reflected_ray(view, g.mirrors[0], h.x, h.y, g.per_px) else {
            continue;
        };
        if let Some(p) = near::ray_sphere(o, d, g.scene_center, radius) {
            positions[k] = Some(near::Triangulated {
                position: p,
                miss: f64::NAN,
                baseline_deg: 0.0,
            });
            dirs[k] = geom::normalize(geom::sub(p, g.scene_center)).or(dirs[k]);
            on_dome[k] = true;
        }
    }
    on_dome
}

/// A near light shines on the white sphere from its own direction and distance: fit
/// along the direction from the white sphere, then carry the intensity to the scene
/// centre by inverse squares, where the solvers expect it to hold.
fn near_white_scales(
    stack: &Stack,
    spheres: &Resolved,
    geoms: Option<&Geoms>,
    positions: &[Option<near::Triangulated>],
) -> Vec<Option<(Vec3, f64)>> {
    match (&spheres.white, geoms) {
        (Some((w, _)), Some(g)) => positions
            .iter()
            .map(|t| {
                let p = g.to_solver_px((*t)?.position);
                let at_white = geom::sub(p, [w.circle.x, -w.circle.y, 0.0]);
                let reference = crate::stack::lights::reference_point(stack.width, stack.height);
                let at_center = geom::sub(p, reference);
                let scale = geom::dot(at_white, at_white) / geom::dot(at_center, at_center).max(f64::MIN_POSITIVE);
                Some((geom::normalize(at_white)?, scale))
            })
            .collect(),
        _ => vec![None; positions.len()],
    }
}

impl Evidence<'_> {
    /// Light `k` (frame `file`) from its evidence, or why it has none; its highlights go
    /// into `marks` for the overlay.
    fn light(
        &self,
        k: usize,
        file: &str,
        spheres: &Resolved,
        marks: &mut Vec<(f64, f64)>,
    ) -> std::result::Result<Light, String> {
        let wf = self.wfits[k].as_ref();
        let (direction, source, confidence) = match (first_highlight(&self.hls, k), self.dirs[k]) {
            (Some((_, _, conf)), Some(d)) => (d, LightSource::Mirror, conf),
            (None, _) if !spheres.mirrors.is_empty() => {
                return Err(self
                    .hls
                    .iter()
                    .find_map(|v| match &v[k] {
                        Some(Err(m)) => Some(m.reason.clone()),
                        _ => None,
                    })
                    .unwrap_or_else(|| "no highlight".into()));
            }
            (_, Some(d)) if self.dome.is_some() => (d, LightSource::Dome, 1.0),
            _ => match wf.and_then(|f| f.fit_direction) {
                Some(d) => (d, LightSource::White, white_confidence(wf)),
                None => return Err("the white sphere gives no direction (too dark or clipped)".to_string()),
            },
        };
        let mut diag = Map::new();
        for (s, v) in self.hls.iter().enumerate() {
            match &v[k] {
                Some(Ok(h)) => {
                    marks.push((h.x, h.y));
                    let key = if s == 0 {
                        "highlight".to_string()
                    } else {
                        format!("highlight_{s}")
                    };
                    diag.insert(key, serde_json::to_value(h).unwrap_or_default());
                }
                Some(Err(m)) if s > 0 => {
                    diag.insert(format!("highlight_{s}_missing"), m.reason.clone().into());
                }
                _ => {}
            }
        }
        let intensity = match wf {
            Some(f) => {
                if let Some(fd) = f.fit_direction {
                    let seen_from_white = self.white_dirs[k].unwrap_or(direction);
                    diag.insert(
                        "white_fit_angle_deg".into(),
                        geom::angle_deg(fd, seen_from_white).into(),
                    );
                }
                diag.insert("white_fit_residual_rel".into(), f.fit_residual_rel.into());
                diag.insert("white_pixels".into(), f.pixels.into());
                match self.near_white[k] {
                    Some((_, scale)) => {
                        diag.insert("white_distance_scale".into(), scale.into());
                        f.rgb.map(|v| v * scale)
                    }
                    None => f.rgb,
                }
            }
            None if spheres.white.is_some() => {
                return Err("the white sphere is too dark or clipped under this light".to_string());
            }
            None => [1.0; 3],
        };
        if let Some(dl) = self.dome.and_then(|d| d.lights[k].unit_direction()) {
            diag.insert("dome_angle_deg".into(), geom::angle_deg(dl, direction).into());
        }
        if let Some(t) = self.positions[k] {
            let mut how = if self.on_dome[k] {
                json!({"from": "the dome radius of the triangulated lights, along the first mirror's ray"})
            } else {
                json!({"from": "two mirror rays", "miss": t.miss, "baseline_deg": t.baseline_deg})
            };
            if let Some(g) = &self.geoms {
                how["physical"] = json!(t.position);
                how["frame"] = json!(g.describe);
            }
            diag.insert("position".into(), how);
        }
        Ok(Light {
            id: k,
            file: file.to_string(),
            direction,
            intensity,
            // The solvers' frame; the physical position is in the diagnostics.
            position: self.positions[k]
                .zip(self.geoms.as_ref())
                .map(|(t, g)| g.to_solver_px(t.position)),
            confidence,
            source,
            diagnostics: Some(Value::Object(diag)),
        })
    }
}

/// Refuse a mirror sphere the finder took from the picture when most frames show no
/// highlight on it: such a circle is part of the object, not a sphere, and leaving the
/// lights out would leave none.
fn refuse_a_false_sphere(m: &FoundSphere, highlights: &[Located], how: &str) -> Result<()> {
    let tried = highlights.iter().flatten().count();
    let seen = highlights.iter().flatten().filter(|h| h.is_ok()).count();
    if how != "auto" || tried < 3 || 2 * seen >= tried {
        return Ok(());
    }
    let c = m.circle;
    Err(Error::Calibration(format!(
        "found no mirror sphere: the circle taken for one at ({:.0}, {:.0}), r {:.0} px, shows a highlight \
         in only {seen} of {tried} frames, so these frames likely hold no spheres; calibrate the sphere frames \
         with `rgbn calibrate SPHERES --for INPUT --out DIR` and pass --lights DIR/lights.lp, \
         or pin the sphere with --mirror X,Y,R|MASK.png",
        c.x, c.y, c.r
    )))
}

/// The common distance of the triangulated lights from the scene centre, when at least
/// three were triangulated and their distances agree to 10% (a dome).
fn common_dome_radius(positions: &[Option<near::Triangulated>], center: Vec3) -> Option<f64> {
    let mut d: Vec<f64> = positions
        .iter()
        .flatten()
        .map(|t| geom::norm(geom::sub(t.position, center)))
        .collect();
    if d.len() < 3 {
        return None;
    }
    d.sort_by(f64::total_cmp);
    let med = d[d.len() / 2];
    let mut dev: Vec<f64> = d.iter().map(|x| (x - med).abs()).collect();
    dev.sort_by(f64::total_cmp);
    (1.4826 * dev[dev.len() / 2] <= 0.1 * med).then_some(med)
}

fn white_confidence(f: Option<&white::WhiteFit>) -> f64 {
    // A white sphere pins a direction to a degree or two at best.
    f.map_or(0.0, |f| (0.5 * (1.0 - 5.0 * f.fit_residual_rel)).clamp(0.05, 0.5))
}

/// Mirror geometry in output units, when there are two or more mirrors.
struct Geoms {
    mirrors: Vec<MirrorGeom>,
    /// Output units per image pixel (orthographic only).
    per_px: f64,
    scene_center: Vec3,
    describe: String,
    /// The scene centre in the solvers' frame (image frame, pixels, z = 0 on the object
    /// plane) and image pixels per output unit there: the photometric-stereo solvers
    /// work in pixels, whatever units the positions are reported in.
    scene_center_px: Vec3,
    px_per_unit: f64,
}

impl Geoms {
    /// A position in output units, in the solvers' pixel frame. Under a pinhole this is
    /// the scaled-orthographic approximation about the scene centre, which is what the
    /// (orthographic) solvers assume of the object.
    fn to_solver_px(&self, p: Vec3) -> Vec3 {
        geom::add(
            self.scene_center_px,
            geom::scale(geom::sub(p, self.scene_center), self.px_per_unit),
        )
    }
}

fn mirror_geoms(spheres: &Resolved, opts: &CalibOptions, view: &ViewModel) -> Option<Geoms> {
    if spheres.mirrors.len() < 2 {
        return None;
    }
    let first = spheres.mirrors[0].0.circle;
    let mm = |s: usize| opts.sphere_mm.get(s).copied();
    match view.focal_px {
        None => {
            // Image pixels, or mm when the first mirror's diameter is known.
            let per_px = mm(0).map_or(1.0, |d| 0.5 * d / first.r);
            let mirrors = spheres
                .mirrors
                .iter()
                .map(|(m, _)| MirrorGeom {
                    circle: m.circle,
                    radius: m.circle.r * per_px,
                })
                .collect();
            let (w, h) = (2.0 * view.principal.0, 2.0 * view.principal.1);
            let units = if mm(0).is_some() { "mm" } else { "px" };
            Some(Geoms {
                mirrors,
                per_px,
                scene_center: geom::scale([0.5 * w, -0.5 * h, 0.0], per_px),
                scene_center_px: [0.5 * w, -0.5 * h, 0.0],
                px_per_unit: 1.0 / per_px,
                describe: format!(
                    "image frame (x = col, y = -row, z towards the camera, z = 0 on the plane of the sphere centres), {units}"
                ),
            })
        }
        Some(focal_px) => {
            // Camera frame in radii of the first mirror, or mm with known diameters.
            let with_mm = spheres.mirrors.iter().enumerate().all(|(s, _)| mm(s).is_some());
            let mirrors: Vec<MirrorGeom> = spheres
                .mirrors
                .iter()
                .enumerate()
                .map(|(s, (m, _))| MirrorGeom {
                    circle: m.circle,
                    radius: if with_mm { 0.5 * mm(s).unwrap_or(1.0) } else { 1.0 },
                })
                .collect();
            // The scene centre: on the optical axis at the mean depth of the sphere centres.
            let depth = mirrors
                .iter()
                .filter_map(|m| view.sphere_center(m.circle).map(|c| c[2] * m.radius))
                .sum::<f64>()
                / mirrors.len() as f64;
            let ray = view.ray(view.principal.0, view.principal.1);
            let center = geom::scale(ray, depth / ray[2]);
            let units = if with_mm {
                "mm"
            } else {
                "radii of the first mirror sphere"
            };
            Some(Geoms {
                mirrors,
                per_px: 1.0,
                scene_center: center,
                scene_center_px: [view.principal.0, -view.principal.1, 0.0],
                px_per_unit: focal_px / center[2].abs().max(f64::MIN_POSITIVE),
                describe: format!("camera frame (camera at the origin, x right, y up, z towards the camera), {units}"),
            })
        }
    }
}
