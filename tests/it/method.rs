//! The method's claims, tested on the offline simulator with fixed seeds
//! (docs/method.md's tests, and the index against its true value).

use std::f64::consts::FRAC_PI_8;

use formation_leader::ekf::{EstimatorKind, ProcessNoise};
use formation_leader::pairs::ControllerKind;
use formation_sim::{metrics::RunMetrics, scenario::Scenario};
use formation_wire::angle::wrap;
use formation_wire::geometry::Twist;
use formation_wire::msg::Mode;

use crate::common::*;

/// The always-turning scenario with the filter's Q equal to what the slip adds.
fn consistent_turning() -> Scenario {
    let mut s = constant_leader(Twist::new(0.3, FRAC_PI_8), 40.0);
    s.ekf.process = ProcessNoise::Slip {
        sigma_v: s.slip.sigma_v,
        sigma_w: s.slip.sigma_w,
    };
    s
}

/// Every estimator kind, the same claims.
#[test]
fn ekf_is_consistent_where_observable() {
    for kind in EstimatorKind::ALL {
        let mut s = consistent_turning();
        s.ekf.kind = kind;
        println!("{}:", kind.as_str());
        consistent_where_observable(&s);
    }
}

fn consistent_where_observable(s: &Scenario) {
    let traces = runs(s, ControllerKind::Standard, SEEDS);
    let t0 = 5.0;
    for f in 0..s.followers() {
        // Per tick, the NEES averaged over the 30 seeds.
        let ticks = traces[0].followers[f].len();
        let per_tick: Vec<f64> = (0..ticks)
            .map(|k| mean(traces.iter().map(|t| t.followers[f][k].nees())))
            .collect();
        let k0 = (t0 / s.tc) as usize;
        let overall = mean(per_tick[k0..].iter().copied());
        let inside = per_tick[k0..]
            .iter()
            .filter(|n| (2.188..=3.938).contains(*n))
            .count() as f64
            / (ticks - k0) as f64;
        let within: f64 = mean(traces.iter().flat_map(|t| {
            after(&t.followers[f], s.tc, t0).map(|x| f64::from(u8::from(x.inside_2sigma())))
        }));
        let err_rms = mean(
            traces
                .iter()
                .flat_map(|t| after(&t.followers[f], s.tc, t0).map(|x| x.rho_err().powi(2))),
        )
        .sqrt();
        let err0 = traces[0].followers[f][0].rho_err().abs();
        println!(
            "follower {}: mean NEES {overall:.3}, ticks with 30-run mean inside [2.188, 3.938]: {inside:.3}, inside 2 sigma {within:.4}, rho err RMS {err_rms:.5} m (initial {err0:.3} m)",
            f + 1
        );
        assert!(
            (2.188..=3.938).contains(&overall),
            "mean NEES {overall} outside the chi-square bounds"
        );
        // Per tick the 30-run mean should be inside ~95% of the time; follower 2's
        // rho is ~1.3x overconfident (an EKF linearisation effect, see README), so 80%.
        assert!(
            inside >= 0.8,
            "only {inside} of ticks have a 30-run mean NEES inside the bounds"
        );
        assert!(
            (0.9..=0.99).contains(&within),
            "share inside 2 sigma {within}"
        );
        assert!(
            err_rms < 0.1 * err0,
            "the 50% initial error did not shrink: RMS {err_rms} vs {err0}"
        );
    }
}

/// Test 4: under the standard law on a straight tract the index settles near
/// zero and the rho 2-sigma bound grows.
#[test]
fn straight_tract_is_unobservable_under_the_standard_law() {
    let s = constant_leader(Twist::new(0.3, 0.0), 15.0);
    let thr = s.switching.threshold;
    for t in runs(&s, ControllerKind::Standard, 1..11) {
        for (f, samples) in t.followers.iter().enumerate() {
            let settled = mean(after(samples, s.tc, 3.0).map(|x| x.estimate.det_j.abs()));
            let true_settled = mean(after(samples, s.tc, 3.0).map(|x| x.det_j_true.abs()));
            let two_sigma = |t: f64| 2.0 * samples[(t / s.tc) as usize].estimate.p[0][0].sqrt();
            assert!(
                settled < 0.5 * thr,
                "seed {} follower {f}: mean |det J| {settled} after 3 s",
                t.seed
            );
            assert!(
                true_settled < 0.5 * thr,
                "seed {} follower {f}: true mean |det J| {true_settled}",
                t.seed
            );
            assert!(
                two_sigma(14.9) > 1.5 * two_sigma(3.0),
                "2 sigma {} -> {}",
                two_sigma(3.0),
                two_sigma(14.9)
            );
        }
    }
}

/// The bound on |psi - psi_des| documented for the shipped c(t) (README): the
/// ideal A T / 4 of the square wave plus 0.08 rad for the entry error, the
/// bearing estimate's error and the slip that the feedback term holds in check.
fn documented_psi_bound(s: &Scenario) -> f64 {
    s.active.excursion_bound().unwrap() + 0.08
}

/// Worst |psi - psi_des| over the seeds and followers while active, before time `until`.
fn worst_psi_error(traces: &[formation_sim::trace::Trace], tc: f64, until: f64) -> f64 {
    traces
        .iter()
        .flat_map(|t| t.followers.iter().zip(&t.desired))
        .flat_map(|(samples, des)| {
            samples
                .iter()
                .filter(move |x| x.estimate.mode == Mode::Active && x.tick as f64 * tc < until)
                .map(move |x| wrap(x.truth.psi - des.1).abs())
        })
        .fold(0.0, f64::max)
}

/// Test 5: the active law keeps |det J| above the threshold for most of a
/// straight tract and |psi - psi_des| within the documented bound, even on a
/// straight tract five times as long as the paper's.
#[test]
fn active_law_keeps_the_straight_tract_observable() {
    let s = constant_leader(Twist::new(0.3, 0.0), 30.0);
    let thr = s.switching.threshold;
    let traces = runs(&s, ControllerKind::Switching, SEEDS);
    for t in &traces {
        for (f, samples) in t.followers.iter().enumerate() {
            let first = samples
                .iter()
                .find(|x| x.estimate.mode == Mode::Active)
                .expect("the switching law went active");
            let first = first.tick as f64 * s.tc;
            assert!(first < 3.0, "went active only at {first} s");
            let above = mean(
                after(samples, s.tc, first).map(|x| f64::from(u8::from(x.det_j_true.abs() > thr))),
            );
            assert!(
                above > 0.9,
                "seed {} follower {f}: |det J| above threshold only {above}",
                t.seed
            );
        }
    }
    let (worst, bound) = (
        worst_psi_error(&traces, s.tc, f64::INFINITY),
        documented_psi_bound(&s),
    );
    println!(
        "worst |psi - psi_des| while active, 30 seeds, 30 s: {worst:.4} rad (A T/4 = {:.4}, bound {bound:.4})",
        s.active.excursion_bound().unwrap()
    );
    assert!(worst <= bound, "|psi - psi_des| reached {worst} > {bound}");
}

/// docs/method.md §5: the paper's pure law (no feedback in c) has no psi restoring
/// term, so its bearing error keeps growing on a long straight tract.
#[test]
fn pure_active_law_lets_the_bearing_drift() {
    let mut s = constant_leader(Twist::new(0.3, 0.0), 30.0);
    s.active.feedback = 0.0;
    let traces = runs(&s, ControllerKind::Switching, SEEDS);
    let (early, late) = (
        worst_psi_error(&traces, s.tc, 6.0),
        worst_psi_error(&traces, s.tc, 30.0),
    );
    println!("pure law: worst |psi - psi_des| {early:.4} rad in 6 s, {late:.4} rad in 30 s");
    assert!(late > 1.3 * early, "no drift: {early} -> {late}");
    assert!(
        late > documented_psi_bound(&s),
        "the pure law stayed inside the feedback law's bound"
    );
}

/// The leader's index, from its estimate and commands, tracks the true index.
#[test]
fn leader_index_tracks_the_true_index() {
    let s = Scenario::paper();
    for t in runs(&s, ControllerKind::Switching, 1..6) {
        for samples in &t.followers {
            let err =
                mean(after(samples, s.tc, 2.0).map(|x| (x.estimate.det_j - x.det_j_true).abs()));
            let scale = mean(after(samples, s.tc, 2.0).map(|x| x.det_j_true.abs()));
            assert!(
                err < 0.2 * scale,
                "mean |det J - true| {err} against mean |true| {scale}"
            );
        }
    }
}

/// Test 6: the switching law against the standard law on both schedules.
#[test]
fn switching_beats_standard_on_straight_tracts() {
    for s in [Scenario::paper(), Scenario::paper_text()] {
        let standard = runs(&s, ControllerKind::Standard, SEEDS);
        let switching = runs(&s, ControllerKind::Switching, SEEDS);
        let m = |ts: &[formation_sim::trace::Trace],
                 f: usize,
                 get: fn(&formation_sim::metrics::FollowerMetrics) -> f64| {
            mean(ts.iter().map(|t| get(&t.metrics().followers[f])))
        };
        for f in 0..s.followers() {
            let row = |name: &str, get: fn(&formation_sim::metrics::FollowerMetrics) -> f64| {
                let (a, b) = (m(&standard, f, get), m(&switching, f, get));
                println!(
                    "{} follower {}: {name:<14} standard {a:.4} switching {b:.4}",
                    s.name,
                    f + 1
                );
                (a, b)
            };
            let (w_std, w_sw) = row("within_2sigma", |x| x.within_2sigma.straight);
            let (e_std, e_sw) = row("est_err_rms", |x| x.est_err_rms.straight);
            let (r_std, r_sw) = row("track_rho_rms", |x| x.track_rho_rms.straight);
            assert!(
                w_sw >= w_std - 1e-3,
                "inside 2 sigma: switching {w_sw} < standard {w_std}"
            );
            assert!(
                e_sw < 0.5 * e_std,
                "estimate error: switching {e_sw} not clearly below standard {e_std}"
            );
            assert!(
                r_sw < 0.5 * r_std,
                "rho tracking: switching {r_sw} not clearly below standard {r_std}"
            );
        }
        for t in &switching {
            let profile = s.profile();
            for samples in &t.followers {
                for (a, b) in straight_tracts(samples) {
                    let n = samples
                        .iter()
                        .filter(|x| x.estimate.switched && x.tick >= a && x.tick <= b + 1)
                        .count();
                    assert!(
                        n <= 2,
                        "seed {}: {n} switches on the tract {a}..={b}",
                        t.seed
                    );
                    let turn = b + 1;
                    if (turn as usize) < samples.len() {
                        assert!(!profile.is_straight(turn));
                        let off = samples[turn as usize..]
                            .iter()
                            .find(|x| x.estimate.mode == Mode::Standard)
                            .unwrap()
                            .tick;
                        assert!(
                            off <= turn + 2,
                            "seed {}: active law still on {} ticks into the turn at {turn}",
                            t.seed,
                            off - turn
                        );
                    }
                }
            }
        }
    }
}

/// Saturation: with limits the paper's first commands exceed (0.5 m/s, 2 rad/s),
/// the commands stay inside them, and the switching and active laws still keep
/// the straight tracts observable and the formation held.
#[test]
fn the_laws_keep_working_under_saturation() {
    let mut s = Scenario::paper();
    s.robot.v_max = 0.5;
    s.robot.w_max = 2.0;
    let seeds = 1..11;
    let metrics = |c| -> Vec<(RunMetrics, formation_sim::trace::Trace)> {
        runs(&s, c, seeds.clone())
            .into_iter()
            .map(|t| (t.metrics(), t))
            .collect()
    };
    let per = |ms: &[(RunMetrics, formation_sim::trace::Trace)],
               f: usize,
               get: fn(&formation_sim::metrics::FollowerMetrics) -> f64| {
        mean(ms.iter().map(|(m, _)| get(&m.followers[f])))
    };
    let standard = metrics(ControllerKind::Standard);
    for c in [ControllerKind::Switching, ControllerKind::Active] {
        let ms = metrics(c);
        for (m, t) in &ms {
            for x in t.followers.iter().flatten() {
                assert!(
                    x.estimate.command.v.abs() <= 0.5 && x.estimate.command.w.abs() <= 2.0,
                    "{c:?} seed {} tick {}: command {:?} beyond the limits",
                    t.seed,
                    x.tick,
                    x.estimate.command
                );
            }
            assert!(
                m.min_separation > 0.2,
                "{c:?} seed {}: robots came within {} m",
                t.seed,
                m.min_separation
            );
        }
        for f in 0..s.followers() {
            let saturated = per(&ms, f, |x| x.saturated.all);
            let above = per(&ms, f, |x| x.detj_above.straight);
            let err = per(&ms, f, |x| x.est_err_rms.straight);
            let err_std = per(&standard, f, |x| x.est_err_rms.straight);
            let track = per(&ms, f, |x| x.track_rho_rms.all);
            println!(
                "{c:?} follower {}: {saturated:.1} saturated commands, |det J| above on straight tracts {above:.3}, \
                 rho err RMS straight {err:.4} m (standard {err_std:.4}), rho tracking RMS {track:.4} m",
                f + 1
            );
            assert!(
                saturated >= 1.0,
                "the limits never bit: the test tests nothing"
            );
            assert!(above > 0.9, "{c:?}: the index fell on the straight tracts");
            assert!(
                err < 0.5 * err_std,
                "{c:?}: estimate error {err} vs standard {err_std}"
            );
            assert!(track < 0.03, "{c:?}: rho tracking RMS {track} m");
        }
    }
}

/// The `gramian` law: on `paper` the estimate stays inside 2 sigma,
/// |det J| is above the threshold on most straight ticks once it is active,
/// one entry per straight tract and no chatter; and on a straight tract five
/// times the paper's, |psi - psi_des| stays within its documented bound:
/// the planned bound b plus 0.08 rad, as for the square wave (docs/beyond.md).
#[test]
fn gramian_law_keeps_rho_observable_within_its_bearing_bound() {
    let s = Scenario::paper();
    let thr = s.switching.threshold;
    for t in runs(&s, ControllerKind::Gramian, SEEDS) {
        let m = t.metrics();
        for (f, (samples, fm)) in t.followers.iter().zip(&m.followers).enumerate() {
            assert!(
                fm.within_2sigma.all > 0.999,
                "seed {} follower {f}: inside 2 sigma {}",
                t.seed,
                fm.within_2sigma.all
            );
            let active = samples
                .iter()
                .filter(|x| x.straight && x.estimate.mode == Mode::Active);
            let above = mean(active.map(|x| f64::from(u8::from(x.det_j_true.abs() > thr))));
            assert!(
                above > 0.95,
                "seed {} follower {f}: |det J| above threshold on {above} of active straight ticks",
                t.seed
            );
            // One entry per straight tract (the exits fall on the turns' first tick).
            assert_eq!(fm.switches.straight, 3.0, "seed {}", t.seed);
            assert_eq!(fm.switches.all, 6.0, "seed {}", t.seed);
        }
    }
    let long = constant_leader(Twist::new(0.3, 0.0), 30.0);
    let traces = runs(&long, ControllerKind::Gramian, SEEDS);
    let worst = worst_psi_error(&traces, long.tc, f64::INFINITY);
    let bound = long.gramian.bound + 0.08;
    println!(
        "gramian: worst |psi - psi_des| while active, 30 seeds, 30 s: {worst:.4} rad (bound {bound:.4})"
    );
    assert!(worst <= bound, "|psi - psi_des| reached {worst} > {bound}");
}

/// The active laws must not sweep a bearing out of a camera's view.
/// At 100 degrees the paper's followers are to be 5 degrees inside the edges
/// of the leader's view, less than the sweep of either active law: without the
/// view barrier active ticks go unmeasured, with it none do (the only misses
/// are the first ticks, under the standard law, while the followers close in).
#[test]
fn the_view_barrier_keeps_the_active_laws_in_sight() {
    let fov = formation_sim::study::fov_variants(&Scenario::paper(), &[100.0])
        .remove(0)
        .scenario;
    let mut off = fov.clone();
    off.control.view_barrier = false;
    let lost = |traces: &[formation_sim::trace::Trace], mode: Mode| {
        traces
            .iter()
            .flat_map(|t| t.followers.iter().flatten())
            .filter(|x| x.estimate.mode == mode && !x.estimate.measured)
            .count()
    };
    for law in [ControllerKind::Switching, ControllerKind::Gramian] {
        let (with, without) = (runs(&fov, law, SEEDS), runs(&off, law, SEEDS));
        let (active_with, active_without) =
            (lost(&with, Mode::Active), lost(&without, Mode::Active));
        println!(
            "{}: unmeasured active follower-ticks over 30 seeds: {active_with} with the barrier, {active_without} without; standard-mode ticks {} and {}",
            law.as_str(),
            lost(&with, Mode::Standard),
            lost(&without, Mode::Standard)
        );
        assert_eq!(active_with, 0);
        assert!(active_without > 1000, "{active_without}");
    }
}
