//! What a robot's panoramic camera sees, and what it makes of it: camera
//! models (a ray to a pixel and back, [`camera`]), the robots' colour codes
//! ([`code`]), a scenario's `[vision]` ([`config`]), the image a world of
//! robots makes ([`render`]), the colour blob detector that turns an image
//! into bearings ([`detect`]), how well the one reads the other
//! ([`accuracy`]) and what the detector's fuzz target checks ([`fuzz`]).
//! Pure functions and state machines: no IO, no clock.

pub mod accuracy;
pub mod camera;
pub mod code;
pub mod config;
pub mod detect;
pub mod fuzz;
pub mod image;
pub mod render;

#[cfg(test)]
mod tests;
