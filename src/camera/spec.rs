//! The option part of a camera spec, `DEVICE?key=value&key=value`, shared by every
//! backend: each backend names its own keys, the syntax and the error wording are one.

use super::convert::PixelFormat;
use crate::{Error, Result};

/// A spec split into its device part and its `key=value` options, in order.
pub fn split(spec: &str) -> Result<(&str, Vec<SpecOption<'_>>)> {
    let (device, query) = spec.split_once('?').unwrap_or((spec, ""));
    let options = query
        .split('&')
        .filter(|p| !p.is_empty())
        .map(|pair| {
            let (key, value) = pair
                .split_once('=')
                .ok_or_else(|| Error::Invalid(format!("camera option {pair:?} is not key=value")))?;
            Ok(SpecOption { key, value })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((device, options))
}

/// One `key=value` option of a camera spec.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpecOption<'a> {
    pub key: &'a str,
    pub value: &'a str,
}

impl SpecOption<'_> {
    /// The error for a value that is not `what`.
    pub fn bad(&self, what: &str) -> Error {
        Error::Invalid(format!("camera option {}={:?}: expected {what}", self.key, self.value))
    }

    /// A non-negative integer.
    pub fn u32(&self, what: &str) -> Result<u32> {
        self.value.parse().map_err(|_| self.bad(what))
    }

    /// A signed integer.
    pub fn i64(&self, what: &str) -> Result<i64> {
        self.value.parse().map_err(|_| self.bad(what))
    }

    /// `WIDTHxHEIGHT`.
    pub fn size(&self) -> Result<(u32, u32)> {
        let (w, h) = self.value.split_once('x').ok_or_else(|| self.bad("WIDTHxHEIGHT"))?;
        Ok((
            w.parse().map_err(|_| self.bad("WIDTHxHEIGHT"))?,
            h.parse().map_err(|_| self.bad("WIDTHxHEIGHT"))?,
        ))
    }

    /// A comma-separated preference of pixel formats, best first.
    pub fn formats(&self) -> Result<Vec<PixelFormat>> {
        self.value.split(',').map(str::parse).collect()
    }

    /// `1`, `true` or `yes` (anything else is no).
    pub fn flag(&self) -> bool {
        matches!(self.value, "1" | "true" | "yes")
    }

    /// The error for a key the backend does not know, listing the ones it does.
    pub fn unknown(&self, known: &str) -> Error {
        Error::Invalid(format!("unknown camera option {:?}: expected {known}", self.key))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_split_in_order_and_malformed_ones_are_named() {
        let (device, options) = split("/dev/video0?size=640x480&fps=30").unwrap();
        assert_eq!(device, "/dev/video0");
        assert_eq!(options.len(), 2);
        assert_eq!(options[0].size().unwrap(), (640, 480));
        assert_eq!(options[1].u32("frames per second").unwrap(), 30);
        assert_eq!(split("3").unwrap(), ("3", Vec::new()));
        assert!(split("0?fps").unwrap_err().to_string().contains("not key=value"));
        let (_, o) = split("0?size=big&gain=-3&allow_auto=yes").unwrap();
        assert!(o[0].size().unwrap_err().to_string().contains("WIDTHxHEIGHT"));
        assert_eq!(o[1].i64("an integer").unwrap(), -3);
        assert!(o[1]
            .u32("microseconds")
            .unwrap_err()
            .to_string()
            .contains("microseconds"));
        assert!(o[2].flag());
    }
}
