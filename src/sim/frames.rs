//! A whole simulated stack in memory (dark-subtracted like a session), for tests and
//! tools that do not need the capture runner and a session on disk.

use super::SimWorld;
use crate::stack::{session, Frame, FrameKind, FrameMeta, Stack};
use crate::Result;

/// Render every light of `world` into a stack. With `subtract_dark` the dark frame is
/// taken and subtracted, as a capture session does; without it the frames are as a
/// folder of photographs would hold them.
pub fn render_stack(world: &SimWorld, subtract_dark: bool) -> Result<Stack> {
    let frames = (0..world.lights.len())
        .map(|k| Frame {
            meta: FrameMeta {
                file: session::light_file_name(k),
                kind: FrameKind::Light,
                light_id: Some(k),
                exposure_us: 0,
                timestamp_us: 0,
            },
            image: world.render(Some(k), 1.0),
        })
        .collect();
    let mut stack = Stack::new(frames, world.sensor.white_level())?;
    if subtract_dark {
        stack.subtract_dark(world.render(None, 1.0))?;
    }
    stack.focal_px = match world.config.projection {
        super::Projection::Orthographic => None,
        super::Projection::Perspective { focal_px } => Some(focal_px),
    };
    Ok(stack)
}
