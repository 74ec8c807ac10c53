//! The wire contract: the angle wrap ([`angle`]) and values ([`geometry`]), one
//! message type per key ([`msg`]) with pooled lists ([`pool`]), every key
//! ([`keys`]), the versioned codec ([`codec`]), the node vocabulary ([`protocol`],
//! [`nodeset`]), the seeded impairment draws ([`impair`]), latency histograms
//! ([`latency`]), the formation tree ([`tree`]), the ROS 2 mapping ([`ros2`]) and
//! the decoders' fuzz properties ([`fuzz`]). No IO, no clock.
#![warn(missing_docs)]

pub mod angle;
pub mod codec;
pub mod fuzz;
pub mod geometry;
pub mod impair;
pub mod keys;
pub mod latency;
pub mod msg;
pub mod nodeset;
pub mod pool;
pub mod protocol;
pub mod ros2;
pub mod tree;
