//! The communication delay of the offline simulator: zero delay is the
//! undelayed simulator exactly; a full period is a one-tick shift of the command
//! stream; a fraction of a period switches the command part-way through it.

use formation_leader::pairs::ControllerKind;
use formation_sim::world::{Actuation, World};
use formation_sim::{
    offline::run, report::Report, report::run_batch, scenario::Scenario, trace::Trace,
};
use formation_wire::geometry::Twist;
use formation_wire::msg::Guard;
use formation_wire::msg::RobotId;

fn json(s: &Scenario, seed: u64) -> String {
    let report: Report = run_batch(
        s,
        &[ControllerKind::Standard, ControllerKind::Switching],
        &[seed],
        &Default::default(),
        None,
        &|| {},
    );
    report.to_json().to_string()
}

#[test]
fn zero_delay_is_the_undelayed_simulator() {
    let plain = Scenario::paper();
    let mut zero = Scenario::paper();
    zero.link.command_delay = 0.0;
    zero.link.eta_delay = 0.0;
    let text = crate::common::paper_toml() + "\n[link]\ncommand_delay = 0.0\neta_delay = 0.0\n";
    let from_file = Scenario::parse(&text, "with-link.toml").unwrap();
    assert_eq!(from_file, zero);
    assert_eq!(json(&plain, 4), json(&zero, 4));
    let mut late = Scenario::paper();
    late.link.command_delay = 0.3;
    assert_ne!(json(&plain, 4), json(&late, 4), "a delay changed nothing");
}

/// Replays the world of `trace` with each follower's commands applied from
/// `arrival(k)` = (tick, sub-step) on, and the leader's own commands at once.
fn replay(
    s: &Scenario,
    trace: &Trace,
    arrival: impl Fn(u64) -> (u64, u32),
) -> Vec<Vec<formation_wire::geometry::Pose>> {
    let mut world = World::new(s, trace.seed);
    let profile = s.profile();
    let mut poses = Vec::new();
    let q = trace.followers.len();
    for k in 0..s.ticks() {
        poses.push(world.poses().to_vec());
        let mut acts = vec![Actuation {
            robot: 0,
            twist: profile.at(k),
            stopped: false,
            from_substep: 0,
            guard: Guard::Clear,
        }];
        for f in 0..q {
            // Which command arrives during period k, if any.
            let due = (0..=k).rev().find(|j| arrival(*j).0 == k);
            let robot = (f + 1) as RobotId;
            match due {
                Some(j) => acts.push(Actuation {
                    robot,
                    twist: trace.followers[f][j as usize].estimate.command,
                    stopped: false,
                    from_substep: arrival(j).1,
                    guard: Guard::Clear,
                }),
                None if k < arrival(0).0 => acts.push(Actuation {
                    robot,
                    twist: Twist::ZERO,
                    stopped: true,
                    from_substep: 0,
                    guard: Guard::Clear,
                }),
                None => {}
            }
        }
        world.advance(&acts);
    }
    poses
}

fn assert_same_world(trace: &Trace, replayed: &[Vec<formation_wire::geometry::Pose>]) {
    for (k, poses) in replayed.iter().enumerate() {
        for (f, samples) in trace.followers.iter().enumerate() {
            assert_eq!(
                samples[k].pose,
                poses[f + 1],
                "follower {} differs at tick {k}",
                f + 1
            );
        }
        assert_eq!(trace.leader[k], poses[0], "leader differs at tick {k}");
    }
}

#[test]
fn one_period_of_delay_shifts_the_command_stream_by_one_tick() {
    let mut s = Scenario::paper();
    s.link.command_delay = 1.0;
    let trace = run(&s, ControllerKind::Switching, 5);
    assert_same_world(&trace, &replay(&s, &trace, |k| (k + 1, 0)));
}

#[test]
fn a_fraction_of_a_period_switches_part_way() {
    for (delay, arrival) in [(0.5, (0, 5)), (1.3, (1, 3))] {
        let mut s = Scenario::paper();
        s.link.command_delay = delay;
        let trace = run(&s, ControllerKind::Standard, 6);
        assert_same_world(&trace, &replay(&s, &trace, |k| (k + arrival.0, arrival.1)));
    }
}

#[test]
fn delay_degrades_tracking() {
    // Sanity of the mechanism's effect: a late loop tracks worse than a prompt one.
    let track = |delay: f64| {
        let mut s = Scenario::paper();
        s.link.command_delay = delay;
        s.link.eta_delay = delay;
        let t = run(&s, ControllerKind::Standard, 9);
        t.metrics().followers[0].track_psi_rms.all
    };
    assert!(
        track(3.0) > track(0.0),
        "3 periods of delay did not hurt psi tracking"
    );
}
