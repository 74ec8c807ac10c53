//! The scheduling class of a realtime agent's process: where the host allows it,
//! the round-robin realtime class SCHED_RR at a low priority, so that a control
//! loop does not wait behind unrelated work on a busy machine.

use thread_priority::{
    NormalThreadSchedulePolicy, RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
    ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
};

/// The realtime priority the agents take (1 to 99): above every ordinary
/// thread, below the kernel's own realtime threads (threaded IRQs at 50).
pub const PRIORITY: u8 = 10;

/// How an agent's threads are scheduled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sched {
    /// With the realtime clock, SCHED_RR where the host allows it; the
    /// ordinary class otherwise (said once in the log).
    #[default]
    Realtime,
    /// The ordinary class, whatever the clock.
    Normal,
}

/// What [`enter`] did.
#[derive(Debug, PartialEq, Eq)]
pub enum Entered {
    /// This thread, and every thread it makes from now on, runs in SCHED_RR
    /// at [`PRIORITY`].
    Realtime,
    /// The ordinary class, as asked or as the clock needs.
    Ordinary,
    /// The host refused the realtime class; the ordinary class it is.
    Refused(String),
}

/// Moves the calling thread to SCHED_RR when `sched` asks for it and the
/// clock is the wall clock (lockstep waits for every robot: nothing to gain).
/// Call it first in `main`, before any other thread is made: those already
/// running keep their class.
pub fn enter(sched: Sched, realtime_clock: bool) -> Entered {
    if sched == Sched::Normal || !realtime_clock {
        return Entered::Ordinary;
    }
    match set_round_robin() {
        Ok(()) => Entered::Realtime,
        Err(why) => Entered::Refused(why),
    }
}

/// [`enter`], told in the log.
pub fn enter_and_say(sched: Sched, realtime_clock: bool) -> Entered {
    let entered = enter(sched, realtime_clock);
    match &entered {
        Entered::Realtime => tracing::info!(
            "this process's threads run in the realtime class (SCHED_RR, priority {PRIORITY}); --sched normal keeps the ordinary one"
        ),
        Entered::Refused(why) => tracing::info!(
            "the ordinary scheduling class: the host refused SCHED_RR ({why}); as root, with CAP_SYS_NICE or an rtprio limit, its loops would not wait behind other work"
        ),
        Entered::Ordinary => {}
    }
    entered
}

/// The class the calling thread runs in, as a report names it:
/// `round-robin` (SCHED_RR), `fifo` or `ordinary`.
pub fn current() -> &'static str {
    use thread_priority::thread_schedule_policy;
    match thread_schedule_policy() {
        Ok(ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::RoundRobin)) => {
            "round-robin"
        }
        Ok(ThreadSchedulePolicy::Realtime(_)) => "fifo",
        _ => "ordinary",
    }
}

/// Puts the calling thread (and the threads it makes) back in the ordinary
/// class, behind every realtime loop: what watches a fleet must not delay it.
pub fn leave_realtime() -> Result<(), String> {
    if current() == "ordinary" {
        return Ok(());
    }
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    )
    .map_err(|e| format!("{e:?}"))
}

fn set_round_robin() -> Result<(), String> {
    let priority = ThreadPriorityValue::try_from(PRIORITY).map_err(|e| e.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(priority),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::RoundRobin),
    )
    .map_err(|e| format!("{e:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use thread_priority::thread_schedule_policy;

    #[test]
    fn the_ordinary_class_is_kept_unless_asked_with_the_wall_clock() {
        assert_eq!(enter(Sched::Normal, true), Entered::Ordinary);
        assert_eq!(enter(Sched::Realtime, false), Entered::Ordinary);
        assert_eq!(current(), "ordinary");
    }

    /// In a thread of its own, so that the test harness's threads keep their
    /// class: it enters the realtime class (ignored where the host cannot), and
    /// a thread it then makes is in that class too.
    #[test]
    #[ignore = "needs root, CAP_SYS_NICE or an rtprio limit, for SCHED_RR"]
    fn a_thread_made_after_entering_inherits_the_class() {
        let round_robin = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::RoundRobin);
        std::thread::spawn(move || match enter(Sched::Realtime, true) {
            Entered::Realtime => {
                assert_eq!(thread_schedule_policy().unwrap(), round_robin);
                assert_eq!(current(), "round-robin");
                let child = std::thread::spawn(thread_schedule_policy).join().unwrap();
                assert_eq!(
                    child.unwrap(),
                    round_robin,
                    "a new thread inherits SCHED_RR"
                );
                // A watch's thread leaves it, and so do the threads it makes.
                let left = std::thread::spawn(|| {
                    leave_realtime().unwrap();
                    (current(), std::thread::spawn(current).join().unwrap())
                });
                assert_eq!(left.join().unwrap(), ("ordinary", "ordinary"));
            }
            Entered::Refused(why) => {
                panic!("this test needs SCHED_RR, which the host refuses: {why}")
            }
            Entered::Ordinary => panic!("asked for the realtime class"),
        })
        .join()
        .unwrap();
    }
}
