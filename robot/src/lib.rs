//! What a wheeled robot is and does: unicycle kinematics and limits
//! ([`kinematics`]), camera geometry ([`camera`]), its body: frames and commands in,
//! views and wheel reports out ([`body`]), its node, the whole protocol sans IO
//! ([`node`]), its command link ([`link`]) and its safety filter ([`safety`]).
//! Nothing here does IO or reads a clock.
#![warn(missing_docs)]

pub mod body;
pub mod camera;
pub mod eye;
pub mod kinematics;
pub mod link;
pub mod node;
pub mod safety;
