//! The one codec. The default wire format is a version byte, then the bincode 2
//! (serde, standard config) encoding of a [`Message`]; the JSON format is the
//! plain JSON of the same type, for generic tools, its version carried in the
//! sample's encoding. Decoding never panics: every failure is a [`CodecError`]
//! naming what was wrong. bincode and serde_json stay behind this module.

use thiserror::Error;

use crate::msg::Message;

/// Bumped whenever any wire type changes shape.
pub const WIRE_VERSION: u8 = 6;

/// Largest payload a decoder will allocate for; a garbage length prefix
/// must not make an agent reserve gigabytes.
const MAX_PAYLOAD: usize = 1 << 20;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_PAYLOAD>()
}

/// Why a payload could not be encoded or decoded.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum CodecError {
    /// The payload has no bytes.
    #[error("empty payload")]
    Empty,
    #[error("wire version {got}, expected {WIRE_VERSION}")]
    /// The payload's version byte is not this codec's.
    Version {
        /// The version byte found.
        got: u8,
    },
    #[error("undecodable {ty}: {reason}")]
    /// The bytes are not a `ty`.
    Malformed {
        /// The type expected.
        ty: &'static str,
        /// What the decoder said.
        reason: String,
    },
    #[error("{ty} has {extra} trailing bytes")]
    /// A whole `ty` and bytes left over.
    Trailing {
        /// The type decoded.
        ty: &'static str,
        /// How many bytes were left.
        extra: usize,
    },
    /// A field holds NaN or an infinity.
    #[error("{ty}.{field} is not finite")]
    NonFinite {
        /// The type decoded.
        ty: &'static str,
        /// The first field found not finite.
        field: &'static str,
    },
    #[error("cannot encode {ty}: {reason}")]
    /// A `ty` could not be encoded.
    Encode {
        /// The type.
        ty: &'static str,
        /// What the encoder said.
        reason: String,
    },
}

/// How a payload is laid out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Format {
    /// Version byte + bincode 2.
    #[default]
    Bincode,
    /// UTF-8 JSON; the version is in the encoding's schema.
    Json,
}

impl Format {
    /// The format a sample's Zenoh encoding (as text, e.g.
    /// `application/json;formation/Clock;v6`) says it is in: JSON, or else bincode.
    pub fn of_encoding(encoding: &str) -> Format {
        if encoding.starts_with("application/json") {
            Format::Json
        } else {
            Format::Bincode
        }
    }
}

/// The wire version a sample was written in: its first byte in bincode, the
/// `;v<N>` of its encoding's schema in JSON; `None` where neither says.
pub fn version_of(encoding: &str, payload: &[u8]) -> Option<u8> {
    match Format::of_encoding(encoding) {
        Format::Bincode => payload.first().copied(),
        Format::Json => encoding.rsplit_once(";v")?.1.parse().ok(),
    }
}

/// The schema a sample of `T` carries in its encoding, e.g. `formation/View;v6`.
pub fn encoding_name<T: Message>() -> String {
    schema(T::NAME)
}

/// The schema of the wire type named `name`, e.g. `formation/Clock;v6`.
pub fn schema(name: &str) -> String {
    format!("formation/{name};v{WIRE_VERSION}")
}

/// `msg` in `format`, behind the version byte.
pub fn encode_as<T: Message>(msg: &T, format: Format) -> Result<Vec<u8>, CodecError> {
    match format {
        Format::Bincode => encode(msg),
        Format::Json => serde_json::to_vec(msg).map_err(|e| CodecError::Encode {
            ty: T::NAME,
            reason: e.to_string(),
        }),
    }
}

/// A `T` from `bytes` in `format`, refused if not finite.
pub fn decode_as<T: Message>(bytes: &[u8], format: Format) -> Result<T, CodecError> {
    match format {
        Format::Bincode => decode(bytes),
        Format::Json => {
            if bytes.is_empty() {
                return Err(CodecError::Empty);
            }
            let msg: T = serde_json::from_slice(bytes).map_err(|e| CodecError::Malformed {
                ty: T::NAME,
                reason: e.to_string(),
            })?;
            checked(msg)
        }
    }
}

fn checked<T: Message>(msg: T) -> Result<T, CodecError> {
    match msg.non_finite() {
        Some(field) => Err(CodecError::NonFinite { ty: T::NAME, field }),
        None => Ok(msg),
    }
}

/// `msg` in bincode, behind the version byte.
pub fn encode<T: Message>(msg: &T) -> Result<Vec<u8>, CodecError> {
    let mut out = vec![WIRE_VERSION];
    bincode::serde::encode_into_std_write(msg, &mut out, config()).map_err(|e| {
        CodecError::Encode {
            ty: T::NAME,
            reason: e.to_string(),
        }
    })?;
    Ok(out)
}

/// A `T` from bincode `bytes`, refused if not finite.
pub fn decode<T: Message>(bytes: &[u8]) -> Result<T, CodecError> {
    let (&version, body) = bytes.split_first().ok_or(CodecError::Empty)?;
    if version != WIRE_VERSION {
        return Err(CodecError::Version { got: version });
    }
    let (msg, used): (T, usize) =
        bincode::serde::decode_from_slice(body, config()).map_err(|e| CodecError::Malformed {
            ty: T::NAME,
            reason: e.to_string(),
        })?;
    if used != body.len() {
        return Err(CodecError::Trailing {
            ty: T::NAME,
            extra: body.len() - used,
        });
    }
    match msg.non_finite() {
        Some(field) => Err(CodecError::NonFinite { ty: T::NAME, field }),
        None => Ok(msg),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Twist;
    use crate::msg::*;

    fn round_trip<T: Message + PartialEq + std::fmt::Debug>(m: &T) {
        let bytes = encode(m).unwrap();
        assert_eq!(bytes[0], WIRE_VERSION);
        assert_eq!(&decode::<T>(&bytes).unwrap(), m);
    }

    use crate::fuzz::samples;

    #[test]
    fn every_message_round_trips() {
        let s = samples();
        round_trip(&s.frame);
        round_trip(&s.view);
        let (c, w, e, t, k) = (s.cmd, s.wheels, s.est, s.truth, s.clock);
        round_trip(&c);
        round_trip(&w);
        round_trip(&e);
        round_trip(&t);
        round_trip(&k);
        assert_eq!(encoding_name::<Command>(), "formation/Command;v6");
    }

    #[test]
    fn json_round_trips_exactly_and_is_checked() {
        let s = samples();
        let (c, w, e, t, k) = (s.cmd, s.wheels, s.est, s.truth, s.clock);
        fn rt<T: Message + PartialEq + std::fmt::Debug>(m: &T) {
            let bytes = encode_as(m, Format::Json).unwrap();
            assert!(std::str::from_utf8(&bytes).is_ok());
            assert_eq!(&decode_as::<T>(&bytes, Format::Json).unwrap(), m);
        }
        rt(&s.frame);
        rt(&s.view);
        rt(&c);
        rt(&w);
        rt(&e);
        rt(&t);
        rt(&k);
        // Every f64 survives the text form bit for bit.
        let x = Clock {
            tick: 1,
            time: 0.1 + 0.2,
        };
        assert_eq!(
            decode_as::<Clock>(&encode_as(&x, Format::Json).unwrap(), Format::Json)
                .unwrap()
                .time
                .to_bits(),
            x.time.to_bits()
        );
        assert!(matches!(
            decode_as::<Command>(b"{", Format::Json),
            Err(CodecError::Malformed { .. })
        ));
        assert_eq!(
            decode_as::<Command>(b"", Format::Json),
            Err(CodecError::Empty)
        );
    }

    #[test]
    fn a_samples_version_is_its_first_byte_or_its_schemas() {
        let c = samples().cmd;
        assert_eq!(
            version_of("application/octet-stream", &encode(&c).unwrap()),
            Some(WIRE_VERSION)
        );
        let json = format!("application/json;{}", encoding_name::<Command>());
        assert_eq!(version_of(&json, b"{}"), Some(WIRE_VERSION));
        assert_eq!(
            version_of("application/json;formation/View;v4", b"{}"),
            Some(4)
        );
        assert_eq!(version_of("application/json", b"{}"), None);
        assert_eq!(version_of("application/octet-stream", &[]), None);
    }

    #[test]
    fn typed_errors() {
        let c = samples().cmd;
        let good = encode(&c).unwrap();
        assert_eq!(decode::<Command>(&[]), Err(CodecError::Empty));
        let mut wrong = good.clone();
        wrong[0] = 9;
        assert_eq!(
            decode::<Command>(&wrong),
            Err(CodecError::Version { got: 9 })
        );
        assert!(matches!(
            decode::<Command>(&good[..good.len() - 3]),
            Err(CodecError::Malformed { .. })
        ));
        let mut long = good.clone();
        long.push(0);
        assert_eq!(
            decode::<Command>(&long),
            Err(CodecError::Trailing {
                ty: "Command",
                extra: 1
            })
        );
        let nan = Command {
            twist: Twist::new(f64::NAN, 0.0),
            ..c
        };
        assert_eq!(
            decode::<Command>(&encode(&nan).unwrap()),
            Err(CodecError::NonFinite {
                ty: "Command",
                field: "v"
            })
        );
    }

    #[test]
    fn huge_length_prefix_is_refused_without_allocating() {
        // version, tick 0, robot 0, then a sightings length of u64::MAX.
        let bytes = [
            WIRE_VERSION,
            0,
            0,
            253,
            255,
            255,
            255,
            255,
            255,
            255,
            255,
            255,
        ];
        assert!(matches!(
            decode::<View>(&bytes),
            Err(CodecError::Malformed { .. })
        ));
    }
}
