//! What a person watches of a fleet in Foxglove, no Zenoh: the scene and plots
//! from decoded samples ([`scene`]), which fleet a watch shows ([`watch`]), the
//! WebSocket server ([`live`]), recordings with the app's playback ([`playback`]),
//! the layouts ([`layout`]), the app's JSON schemas ([`schema`]), raw samples in a
//! recording ([`raw`]), the log panel ([`logs`]), the ROS 2 face ([`ros2`]) and
//! how often a live watch sends ([`pace`]).

pub mod layout;
pub mod live;
pub mod logs;
pub mod pace;
pub mod playback;
pub mod raw;
pub mod relay;
pub mod ros2;
pub mod scene;
pub mod schema;
pub mod watch;

/// Where the Foxglove server listens unless told otherwise (the app's default).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
