//! The hand-held flash: there is no dome to switch, so the operator is asked to fire (or
//! move) the flash for each frame and confirms on the terminal. Light directions then come
//! from the spheres in each frame, never from the channel number.

use std::io::{BufRead, Write};

use super::{Dome, DomeInfo};
use crate::error::DeviceErrorKind;
use crate::{Error, Result};

/// A "dome" whose lights are the operator's flash positions.
pub struct ManualDome {
    positions: usize,
    input: Box<dyn BufRead + Send>,
    prompt: Box<dyn Write + Send>,
}

impl std::fmt::Debug for ManualDome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ManualDome")
            .field("positions", &self.positions)
            .finish()
    }
}

impl ManualDome {
    /// Prompt on stderr and read confirmations from stdin.
    pub fn interactive(positions: usize) -> Self {
        Self::with_io(
            positions,
            Box::new(std::io::BufReader::new(std::io::stdin())),
            Box::new(std::io::stderr()),
        )
    }

    pub fn with_io(positions: usize, input: Box<dyn BufRead + Send>, prompt: Box<dyn Write + Send>) -> Self {
        Self {
            positions,
            input,
            prompt,
        }
    }
}

impl Dome for ManualDome {
    fn info(&self) -> DomeInfo {
        DomeInfo {
            backend: "manual".into(),
            name: "hand-held flash".into(),
            channels: self.positions,
            firmware: None,
            protocol_version: None,
        }
    }

    fn light_on(&mut self, channel: usize, _level: u16) -> Result<()> {
        if channel >= self.positions {
            return Err(Error::device(
                DeviceErrorKind::Refused,
                format!("position {channel} is beyond the {} planned", self.positions),
            ));
        }
        write!(
            self.prompt,
            "Move the flash to position {} of {} (keep both spheres lit), then press Enter (q to stop): ",
            channel + 1,
            self.positions
        )
        .and_then(|()| self.prompt.flush())
        .map_err(|e| Error::device(DeviceErrorKind::Other, format!("cannot prompt: {e}")))?;
        let mut line = String::new();
        let n = self.input.read_line(&mut line).map_err(|e| {
            Error::device(
                DeviceErrorKind::Other,
                format!("cannot read the operator's answer: {e}"),
            )
        })?;
        if n == 0 || line.trim().eq_ignore_ascii_case("q") {
            return Err(Error::Cancelled);
        }
        Ok(())
    }

    fn all_off(&mut self) -> Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prompts_per_position_and_stops_on_q() {
        let input = std::io::Cursor::new(b"\n\nq\n".to_vec());
        let mut d = ManualDome::with_io(3, Box::new(input), Box::new(Vec::new()));
        d.light_on(0, 0).unwrap();
        d.light_on(1, 0).unwrap();
        assert!(matches!(d.light_on(2, 0), Err(Error::Cancelled)));
        assert!(d.light_on(3, 0).is_err());
    }
}
