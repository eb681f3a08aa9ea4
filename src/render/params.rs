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

/// One light: a direction towards it (camera frame) and an RGB intensity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    pub dir: [f32; 3],
    pub rgb: [f32; 3],
}

/// Lights written `x,y,z[@i | @r,g,b];...`; empty means "the key light and a fill".
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Lights(pub Vec<Light>);

impl FromStr for Lights {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let mut out = Vec::new();
        for part in s.split(';').filter(|p| !p.trim().is_empty()) {
            let (d, i) = part.split_once('@').unwrap_or((part, "1"));
            let d = floats(d)?;
            let [x, y, z] = d.as_slice() else {
                return Err(format!("light direction {part:?} needs x,y,z"));
            };
            let len = (x * x + y * y + z * z).sqrt();
            if len <= 1e-6 {
                return Err(format!("light direction {part:?} has no length"));
            }
            let i = floats(i)?;
            let rgb = match i.as_slice() {
                [v] => [*v; 3],
                [r, g, b] => [*r, *g, *b],
                _ => return Err(format!("light intensity in {part:?} needs i or r,g,b")),
            };
            out.push(Light {
                dir: [x / len, y / len, z / len],
                rgb,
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
                format!(
                    "{},{},{}@{},{},{}",
                    l.dir[0], l.dir[1], l.dir[2], l.rgb[0], l.rgb[1], l.rgb[2]
                )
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
        assert_eq!("dark".parse::<ToneMode>().unwrap(), ToneMode::Dark);
    }
}
