//! The simulated leader -> follower link of a lockstep run: a delay in
//! sub-steps, so that a command of tick k arrives at tick k + whole, part-way
//! through that period. The scenario's delay is constant and spares robot 0
//! (the leader's own body); an injected network delay may differ per command,
//! so commands can overtake each other.

use formation_wire::msg::{Command, Tick};

/// The link a robot's commands come through: the scenario's delay (and in lockstep the injected one) in sub-steps.
#[derive(Clone, Debug)]
pub struct CommandLink {
    /// The scenario's delay of follower commands, in sub-steps.
    delay: u64,
    substeps: u64,
    /// (arrival tick, sub-step within it, command), in order of arrival; equal
    /// arrivals keep the order they were sent in.
    in_flight: Vec<(Tick, u32, Command)>,
}

impl CommandLink {
    /// A link that delays follower commands by `delay_substeps` world sub-steps
    /// of `substeps` per period.
    pub fn new(delay_substeps: u64, substeps: u32) -> CommandLink {
        CommandLink {
            delay: delay_substeps,
            substeps: u64::from(substeps.max(1)),
            in_flight: Vec::new(),
        }
    }

    /// Sends `cmd` at tick `now`, with the scenario's delay.
    pub fn send(&mut self, cmd: Command, now: Tick) {
        self.send_after(cmd, now, 0);
    }

    /// Sends `cmd` at tick `now`, arriving `extra_substeps` later than the
    /// scenario's delay would have it (an injected network delay).
    pub fn send_after(&mut self, cmd: Command, now: Tick, extra_substeps: u64) {
        let delay = if cmd.robot == 0 { 0 } else { self.delay } + extra_substeps;
        let at = now + delay / self.substeps;
        let substep = (delay % self.substeps) as u32;
        let i = self
            .in_flight
            .partition_point(|(t, s, _)| (*t, *s) <= (at, substep));
        self.in_flight.insert(i, (at, substep, cmd));
    }

    /// The next command arriving during tick `now`, with its sub-step.
    pub fn arrival(&mut self, now: Tick) -> Option<(Command, u32)> {
        let (at, substep, cmd) = *self.in_flight.first()?;
        (at <= now).then(|| {
            self.in_flight.remove(0);
            (cmd, substep)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_wire::geometry::Twist;

    fn cmd(robot: u16, tick: Tick) -> Command {
        Command {
            tick,
            seq: tick + 1,
            robot,
            twist: Twist::ZERO,
            term: 1,
        }
    }

    #[test]
    fn delays_followers_only() {
        let mut link = CommandLink::new(13, 10);
        link.send(cmd(0, 0), 0);
        link.send(cmd(1, 0), 0);
        assert_eq!(link.arrival(0), Some((cmd(0, 0), 0)));
        assert_eq!(link.arrival(0), None);
        link.send(cmd(1, 1), 1);
        assert_eq!(link.arrival(1), Some((cmd(1, 0), 3)));
        assert_eq!(link.arrival(1), None);
        assert_eq!(link.arrival(2), Some((cmd(1, 1), 3)));
        let mut prompt = CommandLink::new(0, 10);
        prompt.send(cmd(2, 5), 5);
        assert_eq!(prompt.arrival(5), Some((cmd(2, 5), 0)));
    }

    #[test]
    fn a_faster_command_overtakes() {
        let mut link = CommandLink::new(0, 10);
        link.send_after(cmd(1, 0), 0, 25);
        link.send_after(cmd(1, 1), 1, 4);
        assert_eq!(link.arrival(1), Some((cmd(1, 1), 4)));
        assert_eq!(link.arrival(1), None);
        assert_eq!(link.arrival(2), Some((cmd(1, 0), 5)));
    }
}
