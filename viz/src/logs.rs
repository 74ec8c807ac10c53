//! This process's `tracing` events for the watch's log panel: a layer that is
//! always installed and costs one check while no watch listens.

use std::fmt::Write as _;
use std::sync::{Arc, Mutex};

use foxglove::messages::log::Level;
use tokio::sync::mpsc;
use tracing::field::{Field, Visit};
use tracing_subscriber::layer::{Context, Layer};

/// One event: its level, where from, and its text.
#[derive(Clone, Debug)]
pub struct LogLine {
    /// Foxglove's level of the event.
    pub level: Level,
    /// The module that logged it.
    pub target: String,
    /// The message and its fields.
    pub message: String,
}

/// The layer to install in the process's subscriber; a clone kept by the
/// caller hands its events to a listener.
#[derive(Clone, Default)]
pub struct LogTap {
    listener: Arc<Mutex<Option<mpsc::Sender<LogLine>>>>,
}

impl LogTap {
    /// From now on, events go to the returned receiver as well (at most
    /// `capacity` waiting; more are dropped, never waited for).
    pub fn listen(&self, capacity: usize) -> mpsc::Receiver<LogLine> {
        let (tx, rx) = mpsc::channel(capacity);
        *self.listener.lock().expect("not poisoned") = Some(tx);
        rx
    }
}

struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?} ");
        } else {
            let _ = write!(self.0, "{}={value:?} ", field.name());
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value} ");
        } else {
            let _ = write!(self.0, "{}={value} ", field.name());
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for LogTap {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        let guard = self.listener.lock().expect("not poisoned");
        let Some(tx) = guard.as_ref() else { return };
        let level = match *event.metadata().level() {
            tracing::Level::ERROR => Level::Error,
            tracing::Level::WARN => Level::Warning,
            tracing::Level::INFO => Level::Info,
            _ => Level::Debug,
        };
        let mut text = Text(String::new());
        event.record(&mut text);
        let _ = tx.try_send(LogLine {
            level,
            target: event.metadata().target().to_string(),
            message: text.0.trim_end().to_string(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::prelude::*;

    #[test]
    fn events_reach_a_listener_with_their_fields() {
        let tap = LogTap::default();
        let subscriber = tracing_subscriber::registry().with(tap.clone());
        let mut rx = tap.listen(4);
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(robot = 3, "no command");
        });
        let line = rx.try_recv().unwrap();
        assert_eq!(line.level, Level::Warning);
        assert_eq!(line.message, "no command robot=3");
        assert!(line.target.ends_with("logs::tests"));
    }
}
