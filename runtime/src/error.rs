//! The runtime's errors: what can go wrong between a node and the network,
//! typed, each one plain sentence that names what the user gave.

use formation_wire::codec::CodecError;
use formation_wire::protocol::NodeError;
use thiserror::Error;

/// Why the runtime could not do what it was asked.
#[derive(Debug, Error)]
pub enum RuntimeError {
    /// An endpoint is not of the form this build can use.
    #[error("{0}")]
    Endpoint(String),
    /// A Zenoh setting, configuration file or TLS file was refused.
    #[error("{0}")]
    Config(String),
    /// Zenoh would not open the session.
    #[error("cannot open a Zenoh session: {0}")]
    Open(String),
    /// A publisher, subscriber or liveliness token could not be declared.
    #[error("cannot {what} {key}: {reason}")]
    Declare {
        /// `subscribe to`, `declare a publisher on`, ...
        what: &'static str,
        /// The key expression.
        key: String,
        /// What Zenoh said.
        reason: String,
    },
    /// A sample could not be sent.
    #[error("cannot publish on {key}: {reason}")]
    Publish {
        /// The key.
        key: String,
        /// What Zenoh said, or that the node never declared the key.
        reason: String,
    },
    /// The session did not close cleanly.
    #[error("closing the Zenoh session: {0}")]
    Close(String),
    /// An impairment rule (a file, a flag, a program's) is invalid.
    #[error("{0}")]
    Rules(String),
    /// A payload could not be encoded.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The node gave up.
    #[error(transparent)]
    Node(#[from] NodeError),
    /// The watch's Foxglove server could not start or send.
    #[error(transparent)]
    Watch(#[from] formation_viz::live::VizError),
}

impl RuntimeError {
    /// For `map_err`: Zenoh refused to `what` (`subscribe to`, `watch`, ...) `key`.
    pub(crate) fn declare(
        what: &'static str,
        key: impl Into<String>,
    ) -> impl FnOnce(zenoh::Error) -> RuntimeError {
        let key = key.into();
        move |e| RuntimeError::Declare {
            what,
            key,
            reason: e.to_string(),
        }
    }
}

/// A result with a [`RuntimeError`].
pub type Result<T, E = RuntimeError> = std::result::Result<T, E>;
