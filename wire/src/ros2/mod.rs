//! The fleet as ROS 2 sees it over rmw_zenoh: the messages in their CDR form
//! ([`msg`]), and how rmw_zenoh names things on Zenoh: data keys, the graph's
//! liveliness tokens and the attachment of every sample ([`graph`]). No IO: the
//! runtime's `ros2` puts and takes what this builds (rmw_zenoh 0.2.4 and later
//! on Jazzy, Kilted and Rolling; docs/ros2.md).

pub mod graph;
pub mod msg;

#[cfg(test)]
mod tests;

use thiserror::Error;

/// What cannot be read or named as ROS 2 wants it.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum Ros2Error {
    /// The payload does not start with the little-endian CDR encapsulation.
    #[error("not little-endian CDR: the payload starts with {0:02x?}")]
    Encapsulation(Vec<u8>),
    /// The CDR body does not decode as the message.
    #[error("CDR of {ty}: {why}")]
    Cdr {
        /// The message type.
        ty: &'static str,
        /// What went wrong.
        why: String,
    },
    /// The sample's attachment is missing or not rmw_zenoh's.
    #[error("{0}")]
    Attachment(String),
    /// A topic name or namespace ROS 2 would refuse.
    #[error("{name:?} is not a ROS 2 name: {why}")]
    Name {
        /// The name given.
        name: String,
        /// The rule it breaks.
        why: &'static str,
    },
}
