//! Typed style parameters with defaults, and the `group.key=value` pass-through that
//! `rgbn render --param` uses, so that every parameter of every style is reachable from
//! the command line without one flag per parameter.

use std::fmt;
use std::str::FromStr;

use crate::colour::srgb_to_linear;
use crate::{Error, Result};

/// Declare a parameter struct: fields with a type, a default and a doc line. Generates
/// `Default`, `set(key, value)`, `KEYS` and `describe()`.
#[macro_export]
#[doc(hidden)]
macro_rules! style_params {
    ($(#[$m:meta])* pub struct $name:ident { $( #[doc = $doc:expr] $field:ident : $ty:ty = $def:expr ),* $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name { $( #[doc = $doc] pub $field: $ty ),* }
        impl Default for $name {
            fn default() -> Self { Self { $( $field: $def ),* } }
        }
        impl $name {
            pub const KEYS: &'static [&'static str] = &[$(stringify!($field)),*];
            /// Set one parameter from its text form.
            pub fn set(&mut self, key: &str, value: &str) -> $crate::Result<()> {
                match key {
                    $( stringify!($field) => { self.$field = $crate::render::params::parse(key, value)?; Ok(()) } )*
                    _ => Err($crate::Error::Invalid(format!(
                        "unknown parameter {key:?}; known: {}", Self::KEYS.join(", ")))),
                }
            }
            /// (key, current value, doc) for every parameter.
            pub fn describe(&self) -> Vec<(&'static str, String, &'static str)> {
                vec![$( (stringify!($field), self.$field.to_string(), $doc.trim()) ),*]
            }
        }
    };
}

/// Parse one value, with an error that names the parameter.
pub fn parse<T: FromStr>(key: &str, value: &str) -> Result<T>
where
    T::Err: fmt::Display,
{
    value
        .trim()
        .parse::<T>()
        .map_err(|e| Error::Invalid(format!("bad value {value:?} for {key}: {e}")))
}

/// A linear RGB colour, written `r,g,b` (0..1, linear) or `#rrggbb` (sRGB).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Colour(pub [f32; 3]);

impl FromStr for Colour {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let s = s.trim();
        if let Some(hex) = s.strip_prefix('#') {
            if hex.len() != 6 {
                return Err("expected #rrggbb".into());
            }
            let mut c = [0.0; 3];
            for k in 0..3 {
                let v = u8::from_str_radix(&hex[2 * k..2 * k + 2], 16).map_err(|e| e.to_string())?;
                c[k] = srgb_to_linear(f32::from(v) / 255.0);
            }
            return Ok(Colour(c));
        }
        let v = floats(s)?;
        match v.as_slice() {
            [g] => Ok(Colour([*g; 3])),
            [r, g, b] => Ok(Colour([*r, *g, *b])),
            _ => Err("expected r,g,b or #rrggbb".into()),
        }
    }
}

impl fmt::Display for Colour {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{},{},{}", self.0[0], self.0[1], self.0[2])
    }
}

fn floats(s: &str) -> std::result::Result<Vec<f32>, String> {
    s.split(',')
        .filter(|t| !t.trim().is_empty())
        .map(|t| {
            let v: f32 = t.trim().parse().map_err(|e| format!("{t:?}: {e}"))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(format!("{t:?} is not finite"))
            }
        })
        .collect()
}

/// A list of numbers, written `a,b,c`; empty means "use the default rule".
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Numbers(pub Vec<f32>);

impl FromStr for Numbers {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Ok(Numbers(floats(s)?))
    }
}

impl fmt::Display for Numbers {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v: Vec<String> = self.0.iter().map(f32::to_string).collect();
        write!(f, "{}", v.join(","))
    }
}

/// One light: a direction towards it (camera frame) and an RGB intensity, and for a point
/// light its position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit direction towards the light. For a point light, the direction from the image
    /// centre at depth 0, used by styles that light without depth.
    pub dir: [f32; 3],
    pub rgb: [f32; 3],
    /// A point light's image column, image row (row down) and depth in depth pixels
    /// (the frame of the integrated depth, whose mean over the object is 0); `None` for a
    /// directional light.
    pub position_px: Option<[f32; 3]>,
}

impl Light {
    /// A directional light towards `dir` (need not be unit length).
    pub fn directional(dir: [f32; 3], rgb: [f32; 3]) -> Option<Self> {
        let len = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
        (len > 1e-6 && len.is_finite()).then(|| Self {
            dir: dir.map(|v| v / len),
            rgb,
            position_px: None,
        })
    }

    /// A point light at image (col, row) and depth `z_px`, seen from an image of
    /// `width` × `height` pixels.
    pub fn point(position_px: [f32; 3], rgb: [f32; 3], width: usize, height: usize) -> Self {
        Self {
            dir: point_direction(position_px, width, height),
            rgb,
            position_px: Some(position_px),
        }
    }

    /// Unit direction from the surface point at image (col, row) and depth `z_px`
    /// towards the light.
    pub fn direction_at(&self, col: f32, row: f32, z_px: f32) -> [f32; 3] {
        match self.position_px {
            None => self.dir,
            Some([pc, pr, pz]) => {
                // Image y is up: a light at a smaller row is above the pixel.
                let v = [pc - col, row - pr, pz - z_px];
                let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                if len > 1e-6 {
                    v.map(|c| c / len)
                } else {
                    [0.0, 0.0, 1.0]
                }
            }
        }
    }

    /// The same light with its direction taken from the centre of a `width` × `height`
    /// image (point lights are parsed before the image size is known).
    pub fn for_image(self, width: usize, height: usize) -> Self {
        match self.position_px {
            Some(p) => Self::point(p, self.rgb, width, height),
            None => self,
        }
    }
}

/// Direction from the centre of a `width` × `height` image at depth 0 to a point light.
fn point_direction(p: [f32; 3], width: usize, height: usize) -> [f32; 3] {
    let (cc, cr) = ((width as f32 - 1.0) * 0.5, (height as f32 - 1.0) * 0.5);
    let v = [p[0] - cc, cr - p[1], p[2]];
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if len > 1e-6 {
        v.map(|c| c / len)
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Lights written `LIGHT[@i | @r,g,b];...`, each `LIGHT` one of
/// * `x,y,z` or `dir:x,y,z`: directional, towards (x, y, z) in the camera frame;
/// * `pos:col,row,z`: a point light at image column and row (row down) and depth z in
///   depth pixels (0 is the mean depth of the object).
///
/// Empty means "the style's default lights".
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Lights(pub Vec<Light>);

impl Lights {
    /// The lights with point-light directions taken from the centre of the image.
    pub fn for_image(&self, width: usize, height: usize) -> Vec<Light> {
        self.0.iter().map(|l| l.for_image(width, height)).collect()
    }
}

impl FromStr for Lights {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let mut out = Vec::new();
        for part in s.split(';').filter(|p| !p.trim().is_empty()) {
            let (d, i) = part.split_once('@').unwrap_or((part, "1"));
            let i = floats(i)?;
            let rgb = match i.as_slice() {
                [v] => [*v; 3],
                [r, g, b] => [*r, *g, *b],
                _ => return Err(format!("light intensity in {part:?} needs i or r,g,b")),
            };
            let d = d.trim();
            let (kind, coords) = match d.split_once(':') {
                Some((k, c)) => (k.trim(), c),
                None => ("dir", d),
            };
            let v = floats(coords)?;
            let [x, y, z] = v.as_slice() else {
                return Err(format!("light {part:?} needs three numbers"));
            };
            out.push(match kind {
                "dir" => Light::directional([*x, *y, *z], rgb)
                    .ok_or_else(|| format!("light direction {part:?} has no length"))?,
                // The direction is provisional until the image size is known.
                "pos" => Light::point([*x, *y, *z], rgb, 1, 1),
                _ => return Err(format!("light {part:?}: expected dir:x,y,z or pos:col,row,z")),
            });
        }
        Ok(Lights(out))
    }
}

impl fmt::Display for Lights {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v: Vec<String> = self
            .0
            .iter()
            .map(|l| {
                let [r, g, b] = l.rgb;
                match l.position_px {
                    Some([c, row, z]) => format!("pos:{c},{row},{z}@{r},{g},{b}"),
                    None => format!("{},{},{}@{r},{g},{b}", l.dir[0], l.dir[1], l.dir[2]),
                }
            })
            .collect();
        write!(f, "{}", v.join(";"))
    }
}

/// Which way curvature shading may move the tone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToneMode {
    Both,
    /// Only lighten convex regions.
    Light,
    /// Only darken concave regions.
    Dark,
}

impl FromStr for ToneMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "both" => Ok(Self::Both),
            "light" | "light-only" => Ok(Self::Light),
            "dark" | "dark-only" => Ok(Self::Dark),
            _ => Err("expected both, light or dark".into()),
        }
    }
}

impl fmt::Display for ToneMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Both => "both",
            Self::Light => "light",
            Self::Dark => "dark",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_parse_and_print_back() {
        let c: Colour = "0.1,0.2,0.3".parse().unwrap();
        assert_eq!(c.to_string().parse::<Colour>().unwrap(), c);
        let w: Colour = "#ffffff".parse().unwrap();
        assert!((w.0[0] - 1.0).abs() < 1e-6);
        let l: Lights = "0,0,2@0.5;1,0,0@1,0.5,0.25".parse().unwrap();
        assert_eq!(l.0.len(), 2);
        assert_eq!(l.0[0].dir, [0.0, 0.0, 1.0]);
        assert!("0,0,0".parse::<Lights>().is_err());
        assert!("nan,1".parse::<Numbers>().is_err());
        // Point lights and the explicit directional form, printed back and parsed again.
        let p: Lights = "pos:165,240,450@0.8;dir:1,0,1".parse().unwrap();
        assert_eq!(p.0[0].position_px, Some([165.0, 240.0, 450.0]));
        assert_eq!(p.0[0].rgb, [0.8; 3]);
        assert_eq!(p.0[1].position_px, None);
        assert!((p.0[1].dir[0] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6);
        let back = p.to_string().parse::<Lights>().unwrap();
        for (a, b) in back.0.iter().zip(&p.0) {
            assert_eq!((a.position_px, a.rgb), (b.position_px, b.rgb));
            assert!((0..3).all(|k| (a.dir[k] - b.dir[k]).abs() < 1e-6));
        }
        assert!("pos:1,2".parse::<Lights>().is_err());
        assert!("spot:1,2,3".parse::<Lights>().is_err());
        // A point light up and to the right of a pixel, above it in depth.
        let l = p.for_image(400, 300)[0];
        let d = l.direction_at(100.0, 300.0, 0.0);
        assert!(d[0] > 0.0 && d[1] > 0.0 && d[2] > 0.0, "{d:?}");
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((n - 1.0).abs() < 1e-5);
        assert!((d[0] / d[2] - 65.0 / 450.0).abs() < 1e-5 && (d[1] / d[2] - 60.0 / 450.0).abs() < 1e-5);
        assert_eq!("dark".parse::<ToneMode>().unwrap(), ToneMode::Dark);
    }
}
