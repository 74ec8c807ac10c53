//! The host beside the fleet: busy threads that load it (`formation chaos
//! --load`), and a probe of the stalls of the whole host, in which a robot's
//! stop says nothing of a fault.

use std::sync::atomic::Ordering;
use std::time::Duration;

use formation_wire::protocol::StopEvent;
use serde::Serialize;

use crate::driver::unix_ms;

/// Threads that each run a step over and over until dropped, then are joined.
pub struct Looping {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Looping {
    /// `threads` threads running `step` until dropped.
    pub fn start(threads: u32, step: impl Fn() + Clone + Send + 'static) -> Looping {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..threads)
            .map(|_| {
                let (stop, step) = (stop.clone(), step.clone());
                std::thread::spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        step();
                    }
                })
            })
            .collect();
        Looping { stop, threads }
    }
}

impl Drop for Looping {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// `threads` busy threads beside the campaign, until dropped.
pub fn busy_load(threads: u32) -> Looping {
    Looping::start(threads, || {
        std::hint::black_box((0..1000u64).fold(1u64, |x, _| {
            x.wrapping_mul(6364136223846793005).wrapping_add(1)
        }));
    })
}

/// A thread that sleeps 1 ms at a time and notes every wake-up later than
/// [`HOST_STALL_MS`]: when the whole host stood still (this machine's VM stalls
/// about 30 ms, twice, every other minute, a Python loop alike), so that robot
/// stops it caused are not taken for a fault's.
pub struct HostStalls {
    seen: std::sync::Arc<std::sync::Mutex<Vec<Stall>>>,
    _probe: Looping,
}

/// A wake-up later than [`HOST_STALL_MS`]: from when (Unix ms) and for how long (ms).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Stall {
    /// When it began (Unix ms).
    pub from_unix_ms: f64,
    /// How long it lasted (ms).
    pub ms: f64,
}

/// A sleep of 1 ms that takes longer than this is a stall of the host.
const HOST_STALL_MS: f64 = 15.0;

impl HostStalls {
    /// Starts the probe.
    pub fn start() -> HostStalls {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let into = seen.clone();
        let probe = Looping::start(1, move || {
            let t0 = std::time::Instant::now();
            std::thread::sleep(Duration::from_millis(1));
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            if ms > HOST_STALL_MS {
                let from_unix_ms = unix_ms() - ms;
                into.lock()
                    .expect("not poisoned")
                    .push(Stall { from_unix_ms, ms });
            }
        });
        HostStalls {
            seen,
            _probe: probe,
        }
    }

    /// The stalls seen so far.
    pub fn seen(&self) -> Vec<Stall> {
        self.seen.lock().expect("not poisoned").clone()
    }
}

/// Whether a host stall falls in the time `stop` went without a command.
pub fn in_a_host_stall(stop: &StopEvent, stalls: &[Stall]) -> bool {
    let without_from = stop.at_unix_ms - stop.ms_without_command;
    stalls
        .iter()
        .any(|s| s.from_unix_ms <= stop.at_unix_ms && s.from_unix_ms + s.ms >= without_from)
}
