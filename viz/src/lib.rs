//! The Foxglove view of a formation fleet.
//!
//! - [`scene`]: sans-IO; decoded samples and presence in, Foxglove frames out
//!   (the scene, the plots, the logs), the same for a live view and a recording.
//! - [`follow`]: which fleet a view shows when it hears several.
//! - [`live`]: the WebSocket server a Foxglove app connects to, fed with frames.
//! - [`playback`]: a recording of `formation record` served to Foxglove, with
//!   play, pause, speed and seek from the app.
//! - [`layout`]: the app's layout for a view of a fleet, made for its size.
//! - [`schema`]: the JSON channels' schemas and messages in the form the app parses.
//! - [`raw`]: how a recording holds the raw samples, in a channel the app opens.
//! - [`logs`]: this process's `tracing` events, for the view's log panel.
//! - [`ros2`]: sans-IO; decoded samples in, the ROS 2 messages of the fleet's ROS 2 face out.
//!
//! No Zenoh here: the runtime feeds the view from the fleet.

pub mod follow;
pub mod layout;
pub mod live;
pub mod logs;
pub mod playback;
pub mod raw;
pub mod ros2;
pub mod scene;
pub mod schema;

pub use follow::Viewer;
pub use live::{LiveServer, VizError};
pub use scene::{FleetView, Frame};

/// Where the Foxglove server listens unless told otherwise (the app's default).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
