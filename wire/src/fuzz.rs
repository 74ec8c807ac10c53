//! What the fuzz targets of `fuzz/` and this crate's bounded proptest twins
//! check of every decoder, of keys and of a sample on any key: any bytes in and
//! no panic out; what decodes is finite and re-encodes to itself. Also the
//! sample messages of the committed seed corpus.

use std::fmt::Debug;

use crate::codec::{Format, decode_as, encode_as};
use crate::geometry::Polar;
use crate::geometry::{Pose, Twist};
use crate::msg::*;

/// The fuzz target of each message type, by name.
pub const TARGETS: [&str; 9] = [
    "key",
    "sample",
    "decode_clock",
    "decode_camera_frame",
    "decode_view",
    "decode_command",
    "decode_wheels",
    "decode_estimate",
    "decode_truth",
];

/// The decoder property for one message type: never panics, and what decodes
/// round-trips. Panics (which is what a fuzzer looks for) when it does not hold.
pub fn decoder<T: Message + PartialEq + Debug>(bytes: &[u8]) {
    for format in [Format::Bincode, Format::Json] {
        if let Ok(msg) = decode_as::<T>(bytes, format) {
            assert_eq!(
                msg.non_finite(),
                None,
                "a decoded {} holds a non-finite number",
                T::NAME
            );
            let again = encode_as(&msg, format).expect("a decoded message encodes");
            let back = decode_as::<T>(&again, format).expect("a re-encoded message decodes");
            assert_eq!(back, msg, "{} does not round-trip in {format:?}", T::NAME);
        }
    }
}

/// The key property: any text, as a full key of any fleet and relative to the
/// default one, never panics; a key that parses builds back to the same text.
pub fn key(text: &str) {
    use crate::keys::{Fleet, Key};
    if let Some((fleet, key)) = Key::split(text) {
        assert_eq!(
            format!("{fleet}/{}", key.relative()),
            text,
            "{key:?} does not round-trip"
        );
    }
    let fleet = Fleet::default();
    if let Some(key) = fleet.parse(text) {
        assert_eq!(fleet.key(&key), text, "{key:?} does not round-trip");
    }
    if let Some(key) = Key::parse_relative(text) {
        assert_eq!(key.relative(), text, "{key:?} does not round-trip");
    }
}

/// The sample property: the first byte picks a data key and a format, the rest
/// is the payload; decoding it as the key's type never panics, and what
/// decodes re-encodes to the same message. The same bytes read as a sample's
/// lateness attachment never panic either, and what reads writes back as itself.
pub fn sample(bytes: &[u8]) {
    use crate::keys::Key;
    use crate::protocol::{Late, Payload};
    if let Some(late) = Late::from_attachment(bytes) {
        let again = late
            .to_attachment()
            .expect("an attachment says some lateness");
        assert_eq!(&again[..], bytes, "{late:?} does not round-trip");
    }
    let Some((&pick, payload)) = bytes.split_first() else {
        return;
    };
    let keys: Vec<Key> = Key::data_keys(3).collect();
    let key = &keys[pick as usize % keys.len()];
    let format = if pick & 0x80 == 0 {
        Format::Bincode
    } else {
        Format::Json
    };
    let Some(Ok(decoded)) = Payload::decode(key, payload, format) else {
        return;
    };
    let again = decoded.encode(format).expect("a decoded payload encodes");
    let back = Payload::decode(key, &again, format).expect("a data key");
    assert_eq!(
        back,
        Ok(decoded),
        "a payload on {key:?} does not round-trip"
    );
}

/// The property of the target named `target` (one of [`TARGETS`]).
pub fn target(target: &str, bytes: &[u8]) {
    match target {
        "key" => key(&String::from_utf8_lossy(bytes)),
        "sample" => sample(bytes),
        "decode_clock" => decoder::<Clock>(bytes),
        "decode_camera_frame" => decoder::<CameraFrame>(bytes),
        "decode_view" => decoder::<View>(bytes),
        "decode_command" => decoder::<Command>(bytes),
        "decode_wheels" => decoder::<Wheels>(bytes),
        "decode_estimate" => decoder::<Estimate>(bytes),
        "decode_truth" => decoder::<Truth>(bytes),
        other => panic!("no fuzz target {other}"),
    }
}

/// One message of every type, as the agents send them.
pub struct Samples {
    /// A camera frame.
    pub frame: CameraFrame,
    /// A view.
    pub view: View,
    /// A command.
    pub cmd: Command,
    /// A wheel report.
    pub wheels: Wheels,
    /// An estimate.
    pub est: Estimate,
    /// The truth.
    pub truth: Truth,
    /// A clock.
    pub clock: Clock,
}

/// One message of every type, every field set, as the agents send them.
pub fn samples() -> Samples {
    let sightings = || {
        vec![
            Sighting {
                target: 1,
                centre: 2.0,
                marker: Some(2.1),
            },
            Sighting {
                target: 2,
                centre: -2.0,
                marker: None,
            },
        ]
    };
    let frame = CameraFrame {
        tick: 7,
        robot: 0,
        sightings: sightings().into(),
        proximity: vec![Echo {
            range: 0.4,
            bearing: 1.0,
            heading: -0.5,
        }]
        .into(),
        scene: Some(Scene {
            noise_seed: 9,
            robots: vec![SceneRobot {
                robot: 2,
                x: 0.3,
                y: -0.2,
                heading: 1.5,
            }]
            .into(),
        }),
    };
    let view = View {
        tick: 7,
        robot: 0,
        sightings: sightings().into(),
        applied: Some(Twist::new(0.1, -0.2)),
    };
    let cmd = Command {
        tick: 7,
        seq: 8,
        robot: 1,
        twist: Twist::new(0.3, -1.0),
        term: 2,
    };
    let wheels = Wheels {
        tick: 7,
        robot: 1,
        twist: Twist::new(0.3, -1.0),
        stopped: false,
        from_substep: 4,
        guard: Guard::Limited,
    };
    let est = Estimate {
        tick: 7,
        term: 2,
        seq: 8,
        frame_offset: 0.0,
        followers: vec![FollowerEstimate {
            robot: 1,
            present: true,
            measured: true,
            s_hat: Polar::new(0.3, 2.3, 1.0),
            p: [[1e-2, 1e-4, 0.0], [1e-4, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
            det_j: 0.5,
            nominal_index: 0.0,
            mode: Mode::Active,
            switched: false,
            command: Twist::new(0.3, -0.2),
            saturated: true,
            c: 0.4,
            eps: 0.01,
            filter_error: false,
            resume: Resume {
                prior: Polar::new(0.31, 2.29, 1.0),
                since: 3,
                started: 0.03,
                eps: 0.012,
                ul: Twist::new(0.3, 0.0),
                commanded: true,
                governed: Some([0.5, 2.0]),
                ..Resume::default()
            },
        }]
        .into(),
    };
    let truth = Truth {
        tick: 7,
        time: 0.07,
        poses: vec![Pose::new(0.0, 0.0, 0.0), Pose::new(-0.2, 0.2, 1.0)].into(),
        polar: vec![Polar::new(0.3, 2.3, 1.0)].into(),
        guards: vec![Guard::Clear, Guard::BackingOut].into(),
    };
    let clock = Clock {
        tick: 7,
        time: 0.07,
    };
    Samples {
        frame,
        view,
        cmd,
        wheels,
        est,
        truth,
        clock,
    }
}

/// The seed corpus: (target, file name, payload) for each sample in each format.
pub fn seed_corpus() -> Vec<(&'static str, String, Vec<u8>)> {
    fn both<T: Message>(target: &'static str, msg: &T) -> Vec<(&'static str, String, Vec<u8>)> {
        [(Format::Bincode, "bincode"), (Format::Json, "json")]
            .into_iter()
            .map(|(format, name)| {
                let bytes = encode_as(msg, format).expect("the samples encode");
                (target, format!("sample-{name}"), bytes)
            })
            .collect()
    }
    let s = samples();
    let keys = crate::keys::Key::data_keys(3).map(|k| {
        (
            "key",
            k.relative().replace('/', "-"),
            crate::keys::Fleet::default().key(&k).into_bytes(),
        )
    });
    let on_key =
        |pick: u8, msg: Vec<u8>| ("sample", format!("pick-{pick}"), [vec![pick], msg].concat());
    let frames = vec![
        on_key(
            3,
            encode_as(&s.frame, Format::Bincode).expect("the samples encode"),
        ),
        on_key(
            0x80 | 5,
            encode_as(&s.cmd, Format::Json).expect("the samples encode"),
        ),
    ];
    [
        keys.collect(),
        frames,
        both("decode_clock", &s.clock),
        both("decode_camera_frame", &s.frame),
        both("decode_view", &s.view),
        both("decode_command", &s.cmd),
        both("decode_wheels", &s.wheels),
        both("decode_estimate", &s.est),
        both("decode_truth", &s.truth),
    ]
    .concat()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A sample's payload with a few bytes overwritten, inserted or cut off:
    /// mostly near-valid inputs, which reach deeper than random bytes.
    fn mutated() -> impl Strategy<Value = (usize, Vec<u8>)> {
        let corpus = seed_corpus();
        let n = corpus.len();
        (
            0..n,
            proptest::collection::vec((any::<usize>(), any::<u8>(), 0..3u8), 0..6),
            any::<usize>(),
        )
            .prop_map(move |(i, edits, cut)| {
                let mut bytes = corpus[i].2.clone();
                for (at, byte, kind) in edits {
                    let at = at % (bytes.len() + 1);
                    match kind {
                        0 if at < bytes.len() => bytes[at] = byte,
                        1 => bytes.insert(at, byte),
                        _ => {}
                    }
                }
                if cut % 4 == 0 {
                    bytes.truncate(cut % (bytes.len() + 1));
                }
                (i, bytes)
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn every_decoder_survives_mutated_samples((i, bytes) in mutated()) {
            target(seed_corpus()[i].0, &bytes);
        }

        #[test]
        fn every_decoder_survives_random_bytes(
            bytes in proptest::collection::vec(any::<u8>(), 0..256),
            leading_version in any::<bool>(),
        ) {
            let mut bytes = bytes;
            if leading_version && !bytes.is_empty() {
                bytes[0] = crate::codec::WIRE_VERSION;
            }
            for t in TARGETS {
                target(t, &bytes);
            }
        }

        #[test]
        fn a_lateness_attachment_survives_any_tag_and_delay(tag in 0u8..4, nanos in any::<u64>()) {
            target("sample", &[&[tag][..], &nanos.to_le_bytes()].concat());
        }
    }
}
