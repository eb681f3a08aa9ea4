//! rgbn: a capture-to-render photometric-stereo station.
//!
//! The flow of data is a chain of plain functions over owned values:
//!
//! ```text
//! Camera + Dome --capture--> Stack --calib::calibrate--> Lights
//! (Stack, Lights) --ps::solve--> Rgbn --render::render--> illustrations
//! ```
//!
//! * [`stack`] holds frames at their native bit depth ([`stack::Stack`]), the session
//!   directory layout, and the importers for RTI `.lp` and DiLiGenT folders.
//! * [`calib`] finds the mirror and white spheres and turns them into [`stack::Lights`].
//! * [`ps`] solves photometric stereo into an [`rgbn::Rgbn`] image.
//! * [`render`] draws illustrations from an [`rgbn::Rgbn`].
//! * [`camera`] and [`dome`] are the device traits; [`sim`] is the simulated station.
//! * [`capture`] runs a session: dark frame, then one frame per light, journaled.
//! * [`daemon`] is the station service: device ownership, job queue, pipeline threads,
//!   HTTP API and operator console.
//!
//! Conventions (see `docs/formats.md`): image x right, y up, z towards the camera;
//! light directions point from the surface towards the light; frames are linear.

pub mod atomic;
pub mod calib;
pub mod camera;
pub mod capture;
pub mod clock;
pub mod colour;
pub mod cpu;
pub mod daemon;
pub mod dome;
pub mod error;
pub mod geom;
pub mod huge_pages;
pub mod pipeline;
pub mod ps;
pub mod render;
pub mod rgbn;
pub mod sim;
pub mod stack;
pub mod station;

pub use error::{Error, Result};
