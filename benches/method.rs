//! The pure state machines, one by one (`cargo bench`): EKF predict + update,
//! the observability index, the control laws, one plan of the gramian law, one leader tick for q = 2 to
//! 1000 followers, one world period, and the codec on every message.
//! `formation bench` measures the whole runtime; BENCHMARKS.md has both.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use formation_leader::control::{ActiveLaw, feedback_linearise, standard_p};
use formation_leader::ekf::{Ekf, EkfConfig, EstimatorKind};
use formation_leader::gramian::{GramianConfig, Planner, Plant};
use formation_leader::observability::{det_j, nominal_index};
use formation_leader::{pairs::ControllerKind, pairs::Pairs, pairs::PairsOutput};
use formation_robot::body::Robot;
use formation_robot::kinematics::Limits;
use formation_sim::scenario::Scenario;
use formation_sim::world::{Actuation, World};
use formation_wire::codec::{self, Format};
use formation_wire::geometry::{Polar, Twist};
use formation_wire::msg::RobotId;
use formation_wire::msg::{Clock, Estimate, Guard, Message, View, Wheels};

fn method(c: &mut Criterion) {
    let s = Scenario::paper();
    let cfg = s.pairs_config(ControllerKind::Switching, 0);
    let f = cfg.followers[0].clone();
    let (uf, ul) = (Twist::new(0.3, 0.1), Twist::new(0.3, 0.39));
    let s_hat = Polar {
        rho: 0.31,
        psi: 2.0,
        beta: 0.1,
    };

    c.bench_function("ekf: predict + update", |b| {
        let mut ekf = Ekf::new(cfg.ekf, &f.s0_hat, f.p0);
        b.iter(|| {
            ekf.predict(black_box(uf), ul, cfg.d, cfg.tc).unwrap();
            black_box(ekf.update(black_box(2.0), 0.1).unwrap());
        })
    });
    for kind in [
        EstimatorKind::InverseDistance,
        EstimatorKind::Ukf,
        EstimatorKind::Fej,
    ] {
        let name = format!("ekf: predict + update ({})", kind.as_str());
        c.bench_function(&name, |b| {
            let mut ekf = Ekf::new(EkfConfig { kind, ..cfg.ekf }, &f.s0_hat, f.p0);
            b.iter(|| {
                ekf.predict(black_box(uf), ul, cfg.d, cfg.tc).unwrap();
                black_box(ekf.update(black_box(2.0), 0.1).unwrap());
            })
        });
    }
    c.bench_function("observability: det J and the nominal index", |b| {
        b.iter(|| {
            black_box(det_j(black_box(&s_hat), uf, ul, cfg.d, cfg.rho_min));
            black_box(nominal_index(black_box(0.31), ul, 0.0, cfg.rho_min));
        })
    });
    c.bench_function("control: standard law", |b| {
        b.iter(|| {
            let p = standard_p(black_box(&s_hat), &f.desired, cfg.gains);
            black_box(feedback_linearise(&s_hat, p, ul, cfg.d, cfg.rho_min))
        })
    });
    c.bench_function("control: active law", |b| {
        let mut law = ActiveLaw::new(cfg.gains, cfg.signal, cfg.tc);
        law.start(0.0);
        let mut t = 0.0;
        b.iter(|| {
            t += cfg.tc;
            black_box(law.step(t, black_box(&s_hat), &f.desired, ul))
        })
    });

    c.bench_function(
        "gramian: one plan (5 amplitudes, 10 forecast steps each)",
        |b| {
            // rho unknown to 10 cm: no amplitude meets the target, so all five are forecast.
            let ekf = Ekf::new(cfg.ekf, &s_hat, [1e-2, 1e-4, 1e-4]);
            let gramian = GramianConfig {
                replan_ticks: 1,
                ..cfg.gramian
            };
            let mut planner = Planner::new(gramian);
            planner.start(&s_hat, &f.desired);
            let plant = Plant {
                desired: f.desired,
                ul: Twist::new(0.3, 0.0),
                gains: cfg.gains,
                d: cfg.d,
                tc: cfg.tc,
                rho_min: cfg.rho_min,
                limits: f.limits,
            };
            b.iter(|| black_box(planner.c(black_box(&ekf), &plant)))
        },
    );

    let mut group = c.benchmark_group("leader tick");
    for q in [2usize, 10, 100, 1000] {
        let s = Scenario::paper().with_generated_followers(q);
        // The views of the scenario's first tick, through the robots.
        let mut world = World::new(&s, 1);
        let mut frames = Vec::new();
        world.cameras(&mut frames);
        let mut robots: Vec<Robot> = (0..=q)
            .map(|id| Robot::new(id as RobotId, 5, Limits::NONE))
            .collect();
        let views: Vec<View> = frames
            .iter()
            .zip(&mut robots)
            .map(|(f, r)| r.view(f.clone()))
            .collect();
        let mut leader = Pairs::new(s.pairs_config(ControllerKind::Switching, 0));
        let mut out = PairsOutput::default();
        let mut tick = 0;
        group.throughput(Throughput::Elements(q as u64));
        group.bench_with_input(BenchmarkId::from_parameter(q), &q, |b, _| {
            b.iter(|| {
                leader.step(tick, Twist::ZERO, black_box(&views), &mut out);
                tick += 1;
            })
        });
    }
    group.finish();

    c.bench_function(
        "world: one period (3 robots, 10 sub-steps, slip, cameras)",
        |b| {
            let mut world = World::new(&s, 1);
            let mut frames = Vec::new();
            let u: Vec<Actuation> = (0..3)
                .map(|robot| Actuation {
                    robot,
                    twist: Twist::new(0.3, 0.2),
                    stopped: false,
                    from_substep: 0,
                    guard: Guard::Clear,
                })
                .collect();
            b.iter(|| {
                world.cameras(&mut frames);
                world.advance(black_box(&u));
            })
        },
    );

    let mut world = World::new(&s, 1);
    let mut frames = Vec::new();
    world.cameras(&mut frames);
    let views: Vec<View> = frames
        .iter()
        .map(|f| Robot::new(f.robot, 5, Limits::NONE).view(f.clone()))
        .collect();
    let mut leader = Pairs::new(cfg.clone());
    let mut out = PairsOutput::default();
    leader.step(0, Twist::ZERO, &views, &mut out);
    codec_bench(
        c,
        "Clock",
        &Clock {
            tick: 7,
            time: 0.07,
        },
    );
    codec_bench(c, "CameraFrame", &frames[0]);
    codec_bench(c, "View", &views[0]);
    codec_bench(c, "Command", &out.commands[1]);
    codec_bench(
        c,
        "Wheels",
        &Wheels {
            tick: 7,
            robot: 1,
            twist: uf,
            stopped: false,
            from_substep: 3,
            guard: Guard::Clear,
        },
    );
    codec_bench::<Estimate>(c, "Estimate", &out.estimate);
    codec_bench(c, "Truth", &world.truth());
}

fn codec_bench<T: Message>(c: &mut Criterion, name: &str, msg: &T) {
    for format in [Format::Bincode, Format::Json] {
        let bytes = codec::encode_as(msg, format).unwrap();
        let tag = format!("{format:?}").to_lowercase();
        c.bench_function(
            &format!("codec: encode {name} ({tag}, {} B)", bytes.len()),
            |b| b.iter(|| black_box(codec::encode_as(black_box(msg), format).unwrap())),
        );
        c.bench_function(&format!("codec: decode {name} ({tag})"), |b| {
            b.iter(|| black_box(codec::decode_as::<T>(black_box(&bytes), format).unwrap()))
        });
    }
}

criterion_group!(benches, method);
criterion_main!(benches);
