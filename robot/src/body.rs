//! A robot's body: turns its camera frames into views, applies the
//! commands it receives within its velocity limits, stops itself when commands
//! time out, and reports the velocity it applies. Where it has a safety
//! filter, every command goes through it against the neighbours of the
//! latest proximity frame, and without a frame of this tick it holds still.
//! It is the same code on the offline bus and on Zenoh.

use crate::kinematics::Limits;
use crate::safety::{Neighbour, SafetyConfig, filter};
use formation_wire::geometry::Twist;
use formation_wire::msg::{CameraFrame, Command, Guard, RobotId, Tick, View, Wheels};

/// Why a command was not taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandRejected {
    /// Addressed to another robot.
    WrongRobot,
    /// Not newer than the last command taken (duplicate or reordered).
    Stale,
    /// From a leader of an older term than one already heard: replaced.
    OldTerm,
    /// NaN or infinite velocities.
    NonFinite,
}

/// The last command taken: when it arrived (tick, sub-step), its sequence number and velocity.
#[derive(Clone, Copy, Debug)]
struct Arrival {
    tick: Tick,
    substep: u32,
    seq: u64,
    twist: Twist,
}

/// A robot's command handling: which commands it takes, its timeout, its limits.
#[derive(Clone, Debug)]
pub struct Robot {
    id: RobotId,
    /// Ticks without a new command after which the robot stops.
    timeout_ticks: u64,
    /// What the wheels can do: a command beyond it is applied clipped.
    limits: Limits,
    last: Option<Arrival>,
    /// The highest leader term heard; a stop does not forget it.
    term: u64,
    /// The safety filter, and the neighbours of the latest proximity frame
    /// with its tick.
    safety: Option<SafetyConfig>,
    neighbours: Vec<Neighbour>,
    proximity_tick: Option<Tick>,
}

impl Robot {
    /// Robot `id`, stopping after `timeout_ticks` without a command.
    pub fn new(id: RobotId, timeout_ticks: u64, limits: Limits) -> Robot {
        Robot {
            id,
            timeout_ticks,
            limits,
            last: None,
            term: 0,
            safety: None,
            neighbours: Vec::new(),
            proximity_tick: None,
        }
    }

    /// The robot with a safety filter between its commands and its wheels.
    pub fn with_safety(mut self, safety: Option<SafetyConfig>) -> Robot {
        self.safety = safety;
        // Bodies within a sensor's reach, a few dozen where a formation packs
        // them densest: reserved once, so that a denser frame later does not
        // allocate in the loop.
        self.neighbours
            .reserve(if safety.is_some() { 64 } else { 0 });
        self
    }

    /// Its id.
    pub fn id(&self) -> RobotId {
        self.id
    }

    /// The view to publish for a camera frame. A real robot would extract its
    /// angles from an image; here the camera already gives bearings. The
    /// frame's proximity stays with the robot, for its filter: a view holds
    /// bearings only.
    pub fn view(&mut self, camera: CameraFrame) -> View {
        if self.safety.is_some() {
            self.neighbours.clear();
            self.neighbours.extend(
                camera
                    .proximity
                    .iter()
                    .map(|e| Neighbour::seen(e.range, e.bearing, e.heading)),
            );
            self.proximity_tick = Some(camera.tick);
        }
        View {
            tick: camera.tick,
            robot: self.id,
            sightings: camera.sightings,
            applied: None,
        }
    }

    /// Takes a command that arrived at sub-step `substep` of tick `tick` (the
    /// robot's own clock, not the command's stamp: a delayed command is still
    /// fresh when it arrives). The velocity is clipped to the robot's limits
    /// (the leader already clips what it sends: this guards the wheels).
    pub fn on_command(
        &mut self,
        cmd: &Command,
        tick: Tick,
        substep: u32,
    ) -> Result<(), CommandRejected> {
        if cmd.robot != self.id {
            return Err(CommandRejected::WrongRobot);
        }
        if !cmd.twist.is_finite() {
            return Err(CommandRejected::NonFinite);
        }
        if cmd.term < self.term {
            return Err(CommandRejected::OldTerm);
        }
        // A new term starts its own sequence.
        if cmd.term == self.term && self.last.is_some_and(|a| cmd.seq <= a.seq) {
            return Err(CommandRejected::Stale);
        }
        self.term = cmd.term;
        self.last = Some(Arrival {
            tick,
            substep,
            seq: cmd.seq,
            twist: self.limits.saturate(cmd.twist).0,
        });
        Ok(())
    }

    /// Forgets the last command, so the robot stops: what a robot does when
    /// its own watchdog (not the tick count) says the commands stopped coming.
    pub fn halt(&mut self) {
        self.last = None;
    }

    /// What the robot applies over tick `tick`: the last command, or a stop if
    /// none came within the timeout, through the safety filter if it runs one
    /// ([`Wheels::guard`] says what the filter did).
    pub fn wheels(&self, tick: Tick) -> Wheels {
        let fresh = self
            .last
            .filter(|a| tick.saturating_sub(a.tick) < self.timeout_ticks);
        let nominal = fresh.map_or(Twist::ZERO, |a| a.twist);
        let (twist, guard) = match &self.safety {
            None => (nominal, Guard::Clear),
            // Fail closed: no frame of this tick, no motion.
            Some(_) if self.proximity_tick != Some(tick) => {
                let guard = if nominal == Twist::ZERO {
                    Guard::Clear
                } else {
                    Guard::Held
                };
                (Twist::ZERO, guard)
            }
            Some(cfg) => {
                let f = filter(cfg, nominal, &self.neighbours);
                let guard = match (f.changed, f.inside) {
                    (false, _) => Guard::Clear,
                    (true, false) => Guard::Limited,
                    (true, true) => Guard::BackingOut,
                };
                (f.twist, guard)
            }
        };
        Wheels {
            tick,
            robot: self.id,
            twist,
            stopped: fresh.is_none(),
            from_substep: fresh.filter(|a| a.tick == tick).map_or(0, |a| a.substep),
            guard,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(tick: Tick, seq: u64) -> Command {
        Command {
            tick,
            seq,
            robot: 1,
            twist: Twist::new(0.2, 0.1),
            term: 1,
        }
    }

    #[test]
    fn only_the_highest_term_heard_commands() {
        let mut r = Robot::new(1, 5, Limits::NONE);
        let of_term = |term, seq, v| Command {
            term,
            twist: Twist::new(v, 0.0),
            ..cmd(seq, seq)
        };
        r.on_command(&of_term(1, 40, 0.1), 40, 0).unwrap();
        // A new leader starts its own sequence, lower than the old one's.
        r.on_command(&of_term(2, 1, 0.2), 41, 0).unwrap();
        assert_eq!(r.wheels(41).twist.v, 0.2);
        // The old leader, cut off and back, can no longer command, whatever its seq.
        assert_eq!(
            r.on_command(&of_term(1, 41, 0.9), 41, 5),
            Err(CommandRejected::OldTerm)
        );
        assert_eq!(r.wheels(41).twist.v, 0.2);
        // Within a term the sequence rule holds.
        assert_eq!(
            r.on_command(&of_term(2, 1, 0.3), 42, 0),
            Err(CommandRejected::Stale)
        );
        r.on_command(&of_term(2, 2, 0.3), 42, 0).unwrap();
        // A stop forgets the command, not the term.
        r.halt();
        assert_eq!(
            r.on_command(&of_term(1, 99, 0.9), 50, 0),
            Err(CommandRejected::OldTerm)
        );
        assert!(r.wheels(50).stopped);
    }

    #[test]
    fn applies_then_times_out() {
        let mut r = Robot::new(1, 5, Limits::NONE);
        assert!(r.wheels(0).stopped);
        r.on_command(&cmd(0, 1), 0, 0).unwrap();
        assert_eq!(r.wheels(0).twist, Twist::new(0.2, 0.1));
        assert!(!r.wheels(4).stopped);
        let w = r.wheels(5);
        assert!(w.stopped && w.twist == Twist::ZERO);
    }

    #[test]
    fn a_late_command_is_fresh_when_it_arrives() {
        let mut r = Robot::new(1, 5, Limits::NONE);
        r.on_command(&cmd(0, 1), 8, 3).unwrap();
        assert_eq!(r.wheels(8).from_substep, 3);
        assert_eq!(r.wheels(9).from_substep, 0);
        assert!(
            !r.wheels(12).stopped,
            "timed out on the command's stamp, not its arrival"
        );
        assert!(r.wheels(13).stopped);
    }

    #[test]
    fn rejects_stale_foreign_and_nan() {
        let mut r = Robot::new(1, 5, Limits::NONE);
        r.on_command(&cmd(3, 3), 3, 0).unwrap();
        assert_eq!(r.on_command(&cmd(3, 3), 3, 0), Err(CommandRejected::Stale));
        assert_eq!(r.on_command(&cmd(2, 2), 3, 0), Err(CommandRejected::Stale));
        assert_eq!(
            r.on_command(
                &Command {
                    robot: 2,
                    ..cmd(4, 4)
                },
                4,
                0
            ),
            Err(CommandRejected::WrongRobot)
        );
        let nan = Command {
            twist: Twist::new(f64::NAN, 0.0),
            ..cmd(4, 4)
        };
        assert_eq!(r.on_command(&nan, 4, 0), Err(CommandRejected::NonFinite));
        assert_eq!(r.wheels(3).twist, Twist::new(0.2, 0.1));
    }

    #[test]
    fn a_halted_robot_stops_until_the_next_command() {
        let mut r = Robot::new(1, 5, Limits::NONE);
        r.on_command(&cmd(0, 1), 0, 0).unwrap();
        r.halt();
        assert!(r.wheels(1).stopped);
        r.on_command(&cmd(2, 2), 2, 0).unwrap();
        assert!(!r.wheels(2).stopped);
    }

    #[test]
    fn applies_commands_within_its_limits() {
        let limits = Limits {
            v_max: 0.5,
            w_max: 2.0,
        };
        let mut r = Robot::new(1, 5, limits);
        let fast = Command {
            twist: Twist::new(-3.0, 40.0),
            ..cmd(0, 1)
        };
        r.on_command(&fast, 0, 0).unwrap();
        assert_eq!(r.wheels(0).twist, Twist::new(-0.5, 2.0));
    }
}
