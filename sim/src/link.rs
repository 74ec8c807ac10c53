//! The simulated leader -> follower link of a lockstep run: a constant delay in
//! sub-steps, so that a command of tick k arrives at tick k + whole, part-way
//! through that period. Commands to robot 0 (the leader's own body) are local.

use std::collections::VecDeque;

use formation_robot::Tick;
use formation_robot::msg::Command;

#[derive(Clone, Debug)]
pub struct CommandLink {
    /// (whole periods, sub-step of arrival within the period).
    delay: (Tick, u32),
    in_flight: VecDeque<(Tick, Command)>,
}

impl CommandLink {
    /// A link that delays by `delay_substeps` world sub-steps of `substeps` per period.
    pub fn new(delay_substeps: u64, substeps: u32) -> CommandLink {
        let per = u64::from(substeps.max(1));
        CommandLink {
            delay: (delay_substeps / per, (delay_substeps % per) as u32),
            in_flight: VecDeque::new(),
        }
    }

    /// Sends `cmd` at tick `now`.
    pub fn send(&mut self, cmd: Command, now: Tick) {
        let at = if cmd.robot == 0 {
            now
        } else {
            now + self.delay.0
        };
        self.in_flight.push_back((at, cmd));
    }

    /// The next command arriving during tick `now`, with its sub-step.
    pub fn arrival(&mut self, now: Tick) -> Option<(Command, u32)> {
        let (at, cmd) = *self.in_flight.front()?;
        (at <= now).then(|| {
            self.in_flight.pop_front();
            (cmd, if cmd.robot == 0 { 0 } else { self.delay.1 })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation_robot::Twist;

    fn cmd(robot: u16, tick: Tick) -> Command {
        Command {
            tick,
            seq: tick + 1,
            robot,
            twist: Twist::ZERO,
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
}
