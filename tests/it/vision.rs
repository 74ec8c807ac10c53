//! What a robot's camera sees (`formation camera`): the paper's leader at 10 s,
//! its image rendered from the run's truth and read back by the detector.

use std::process::Command;

use crate::cli::Scratch;

#[test]
fn the_leaders_camera_finds_both_followers_where_the_geometry_puts_them() {
    let dir = Scratch::new("camera");
    for (model, size) in [("strip", (1440, 192)), ("ring", (640, 640))] {
        let o = crate::common::formation_ok(&[
            "camera",
            "--model",
            model,
            "--at",
            "10",
            "--out",
            dir.0.to_str().unwrap(),
        ]);
        let text = String::from_utf8(o.stdout).unwrap();
        // Each follower's row: robot, range, centre, seen, marker, seen.
        for id in ["1", "2"] {
            let row: Vec<&str> = text
                .lines()
                .find(|l| l.split_whitespace().next() == Some(id))
                .unwrap_or_else(|| panic!("no row of follower {id}: {text}"))
                .split_whitespace()
                .collect();
            let n = |i: usize| -> f64 {
                row[i]
                    .parse()
                    .unwrap_or_else(|_| panic!("{model}: {row:?}"))
            };
            assert!((n(2) - n(3)).abs() < 0.005, "{model} centre: {row:?}");
            assert!((n(4) - n(5)).abs() < 0.005, "{model} marker: {row:?}");
        }
        let png = std::fs::read(dir.0.join(format!("camera-{model}-r0.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let be = |at: usize| u32::from_be_bytes(png[at..at + 4].try_into().unwrap());
        assert_eq!((be(16), be(20)), size);
    }
    let bad = Command::new(env!("CARGO_BIN_EXE_formation"))
        .args(["camera", "--robot", "9"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8(bad.stderr).unwrap();
    assert!(err.contains("robot 9 is not in paper"), "{err}");
}
