//! The encodings against fixtures made by independent code (rosbags' CDR and
//! RIHS01, zenoh-ext's serialiser; `tests/ros2/fixtures.py`), and the names
//! against rmw_zenoh's own examples.

use serde_json::Value;

use super::graph::*;
use super::msg::*;

static FIXTURES: &str = include_str!("fixtures.json");

fn fixtures() -> Value {
    serde_json::from_str(FIXTURES).expect("fixtures.json is JSON")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
    Header {
        stamp: Time { sec, nanosec },
        frame_id: frame.to_string(),
    }
}

fn quat(z: f64, w: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z,
        w,
    }
}

fn pose(x: f64, y: f64, qz: f64, qw: f64) -> Pose {
    Pose {
        position: Point::planar(x, y),
        orientation: quat(qz, qw),
    }
}

fn color(r: f32, g: f32, b: f32, a: f32) -> ColorRgba {
    ColorRgba { r, g, b, a }
}

fn marker(
    ns: &str,
    id: i32,
    kind: i32,
    points: Vec<Point>,
    colors: Vec<ColorRgba>,
    text: &str,
) -> Marker {
    Marker {
        header: header(9, 750, "world"),
        ns: ns.to_string(),
        id,
        kind,
        action: Marker::ADD,
        pose: pose(1.0, -1.0, 0.6, 0.8),
        scale: Vector3 {
            x: 0.2,
            y: 0.2,
            z: 0.1,
        },
        color: color(0.25, 0.5, 0.75, 1.0),
        points,
        colors,
        text: text.to_string(),
        ..Marker::default()
    }
}

fn transform(child: &str, x: f64, y: f64) -> TransformStamped {
    TransformStamped {
        header: header(1, 2, "world"),
        child_frame_id: child.to_string(),
        transform: Transform {
            translation: Vector3 { x, y, z: 0.0 },
            rotation: quat(0.6, 0.8),
        },
    }
}

/// `name`'s message encodes to the fixture's bytes and decodes back; its
/// type and hash are the fixture's.
fn check<M: RosMessage + PartialEq + std::fmt::Debug>(name: &str, m: M) {
    let f = fixtures();
    let fixture = &f["messages"][name];
    assert_eq!(fixture["type"], M::TYPE, "{name}");
    assert_eq!(f["hashes"][M::TYPE], M::HASH, "{name}");
    let bytes = encode(&m);
    assert_eq!(hex(&bytes), fixture["cdr"].as_str().unwrap(), "{name}");
    assert_eq!(decode::<M>(&bytes).unwrap(), m, "{name}");
}

#[test]
fn every_message_is_the_bytes_rosbags_makes_of_it() {
    let twist = Twist::unicycle(0.25, -0.125);
    check("twist", twist);
    check(
        "twist_stamped",
        TwistStamped {
            header: header(12, 500_000_000, "robot_1"),
            twist,
        },
    );
    check(
        "pose_stamped",
        PoseStamped {
            header: header(3, 250_000_000, "world"),
            pose: pose(1.5, -2.25, 0.6, 0.8),
        },
    );
    let mut covariance = [0.0; 36];
    for (i, c) in covariance.iter_mut().enumerate() {
        *c = 0.5 * i as f64;
    }
    check(
        "pose_with_covariance_stamped",
        PoseWithCovarianceStamped {
            header: header(7, 1, "robot_0"),
            pose: PoseWithCovariance {
                pose: pose(0.75, 0.5, 0.28, 0.96),
                covariance: Covariance(covariance),
            },
        },
    );
    check(
        "tf_message",
        TfMessage {
            transforms: vec![
                transform("robot_0", 1.0, 2.0),
                transform("robot_1", -0.5, 0.25),
            ],
        },
    );
    check(
        "marker_array",
        MarkerArray {
            markers: vec![
                marker("robots", 1, Marker::CYLINDER, vec![], vec![], "robot_1"),
                marker(
                    "links",
                    0,
                    Marker::LINE_LIST,
                    vec![Point::planar(0.0, 0.0), Point::planar(1.0, 1.0)],
                    vec![color(1.0, 0.0, 0.0, 1.0), color(0.0, 1.0, 0.0, 0.5)],
                    "",
                ),
            ],
        },
    );
    check(
        "clock",
        Clock {
            clock: Time { sec: 5, nanosec: 5 },
        },
    );
}

#[test]
fn the_type_hashes_are_those_of_jazzy() {
    // The values, as ROS 2 Jazzy publishes them.
    assert_eq!(
        Twist::HASH,
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    );
    assert_eq!(
        TwistStamped::HASH,
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
    );
    assert_eq!(
        PoseStamped::HASH,
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    );
}

#[test]
fn a_twist_is_52_bytes_and_anything_but_little_endian_cdr_is_refused() {
    let bytes = encode(&Twist::unicycle(1.0, 0.5));
    assert_eq!(bytes.len(), 52);
    assert_eq!(bytes[..4], [0, 1, 0, 0]);
    let mut big = bytes.clone();
    big[1] = 0;
    assert!(matches!(
        decode::<Twist>(&big),
        Err(super::Ros2Error::Encapsulation(_))
    ));
    assert!(decode::<Twist>(&bytes[..20]).is_err(), "a short body");
    assert!(decode::<Twist>(&[]).is_err());
}

#[test]
fn the_attachment_is_what_zenoh_ext_serialises() {
    let f = fixtures();
    let a = &f["attachment"];
    let mut gid = [0u8; 16];
    for (i, b) in gid.iter_mut().enumerate() {
        *b = i as u8;
    }
    let att = Attachment {
        sequence_number: a["sequence_number"].as_i64().unwrap(),
        source_timestamp: a["source_timestamp"].as_i64().unwrap(),
        source_gid: gid,
    };
    assert_eq!(hex(&gid), a["source_gid"].as_str().unwrap());
    let bytes = att.encode();
    assert_eq!(hex(&bytes), a["bytes"].as_str().unwrap());
    assert_eq!(Attachment::decode(&bytes).unwrap(), att);
    assert!(Attachment::decode(&bytes[..32]).is_err());
    let mut bad = bytes;
    bad[16] = 15;
    assert!(Attachment::decode(&bad).is_err());
}

#[test]
fn keys_and_tokens_are_rmw_zenohs() {
    assert_eq!(
        topic_key::<Twist>(0, "/cmd_vel"),
        "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/\
         RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    );
    assert_eq!(
        key_type(&topic_key::<TwistStamped>(3, "/a/cmd_vel")).as_deref(),
        Some("geometry_msgs/msg/TwistStamped")
    );
    assert_eq!(
        topic_selector(0, "/robot_1/cmd_vel"),
        "0/robot_1/cmd_vel/*/*"
    );
    // rmw_zenoh's docs/design.md: the listener node and its subscription.
    let listener = RosNode {
        domain: 2,
        zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
        id: 0,
        namespace: "/".into(),
        name: "listener".into(),
    };
    assert_eq!(
        listener.token(),
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    );
    let sub = listener.endpoint_token(
        10,
        EntityKind::Subscription,
        "/chatter",
        "std_msgs/msg/String",
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        Qos::DEFAULT,
    );
    assert_eq!(
        sub,
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/\
         std_msgs::msg::dds_::String_/\
         RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,"
    );
    let parsed = Token::parse(&sub).unwrap();
    assert_eq!(parsed.kind, "MS");
    assert_eq!(parsed.node, "listener");
    assert_eq!(parsed.namespace, "/");
    let (topic, ty, _) = parsed.topic.unwrap();
    assert_eq!(
        (topic.as_str(), ty.as_str()),
        ("/chatter", "std_msgs/msg/String")
    );
    // Best effort, and a namespaced node.
    let fleet = RosNode {
        namespace: "/fleet/a".into(),
        name: "formation".into(),
        ..listener
    };
    let pose = fleet.token_of::<PoseStamped>(
        3,
        EntityKind::Publisher,
        "/fleet/a/robot_1/pose",
        Qos {
            reliable: false,
            depth: 5,
        },
    );
    assert!(pose.contains(
        "/MP/%/%fleet%a/formation/%fleet%a%robot_1%pose/geometry_msgs::msg::dds_::PoseStamped_/"
    ));
    assert!(pose.ends_with("/2::,5:,:,:,,"), "{pose}");
    assert_eq!(Token::parse(&pose).unwrap().namespace, "/fleet/a");
}

#[test]
fn names_are_qualified_and_checked_as_rcl_does() {
    assert_eq!(qualify("", "robot_1/pose").unwrap(), "/robot_1/pose");
    assert_eq!(qualify("/", "tf").unwrap(), "/tf");
    assert_eq!(qualify("fleet", "cmd_vel").unwrap(), "/fleet/cmd_vel");
    assert_eq!(qualify("/fleet/", "/tf").unwrap(), "/tf", "absolute stays");
    for bad in ["", "/", "a//b", "1robot", "cmd-vel", "a/"] {
        assert!(qualify("", bad).is_err(), "{bad:?}");
    }
    assert_eq!(namespace("").unwrap(), "/");
    assert_eq!(namespace("fleet/").unwrap(), "/fleet");
    assert!(namespace("fle et").is_err());
    assert_eq!(
        dds_type("tf2_msgs/msg/TFMessage"),
        "tf2_msgs::msg::dds_::TFMessage_"
    );
    assert_eq!(
        ros_type("tf2_msgs::msg::dds_::TFMessage_").as_deref(),
        Some("tf2_msgs/msg/TFMessage")
    );
    assert_ne!(gid([7; 16], 1), gid([7; 16], 2));
}

#[test]
fn time_is_whole_seconds_and_nanoseconds() {
    let t = Time::from_secs(12.5);
    assert_eq!(
        t,
        Time {
            sec: 12,
            nanosec: 500_000_000
        }
    );
    assert_eq!(Time::from_secs(-1.0), Time::default());
    assert!((Time::from_secs(3.000_000_001).secs() - 3.000_000_001).abs() < 1e-12);
}
