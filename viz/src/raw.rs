//! How a recording holds the fleet's raw samples: each sample's bytes, exactly as
//! published, in a protobuf `formation.RawSample { bytes payload = 1; }` on a
//! channel `raw/<key>` whose metadata names the key and the encoding (two to
//! four bytes a sample, and a channel the Foxglove app opens).

use std::collections::BTreeMap;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// The channel metadata entry of the sample's Zenoh key.
pub const META_KEY: &str = "zenoh.key";
/// The channel metadata entry of the sample's Zenoh encoding.
pub const META_ENCODING: &str = "zenoh.encoding";
/// The message encoding of a raw channel.
pub const ENCODING: &str = "protobuf";
/// The message encoding of a raw channel in recordings before the wrapper.
const BARE_ENCODING: &str = "zenoh";
/// The schema's name: the protobuf message's full name.
pub const SCHEMA_NAME: &str = "formation.RawSample";

/// The schema of a raw channel: a `FileDescriptorSet` holding `formation.RawSample`.
pub fn schema() -> foxglove::Schema {
    let payload = FieldDescriptorProto {
        name: Some("payload".into()),
        number: Some(1),
        label: Some(Label::Optional as i32),
        r#type: Some(Type::Bytes as i32),
        json_name: Some("payload".into()),
        ..FieldDescriptorProto::default()
    };
    let file = FileDescriptorProto {
        name: Some("formation/RawSample.proto".into()),
        package: Some("formation".into()),
        message_type: vec![DescriptorProto {
            name: Some("RawSample".into()),
            field: vec![payload],
            ..DescriptorProto::default()
        }],
        syntax: Some("proto3".into()),
        ..FileDescriptorProto::default()
    };
    let set = FileDescriptorSet { file: vec![file] };
    foxglove::Schema::new(SCHEMA_NAME, "protobuf", set.encode_to_vec())
}

/// The channel metadata of the raw samples of `key` in `encoding`.
pub fn metadata(key: &str, encoding: &str) -> BTreeMap<String, String> {
    BTreeMap::from([
        (META_KEY.to_string(), key.to_string()),
        (META_ENCODING.to_string(), encoding.to_string()),
    ])
}

/// A `RawSample` holding `payload`.
pub fn wrap(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + 4);
    prost::encoding::bytes::encode(1, &payload.to_vec(), &mut out);
    out
}

/// The sample's bytes of a message on a raw channel of `message_encoding`
/// (`None` if it is no raw sample).
pub fn payload(message_encoding: &str, data: &[u8]) -> Option<Vec<u8>> {
    match message_encoding {
        BARE_ENCODING => Some(data.to_vec()),
        ENCODING => {
            let mut payload = Vec::new();
            let mut buf = data;
            while !buf.is_empty() {
                let (tag, wire) = prost::encoding::decode_key(&mut buf).ok()?;
                let ctx = prost::encoding::DecodeContext::default();
                if tag == 1 {
                    prost::encoding::bytes::merge(wire, &mut payload, &mut buf, ctx).ok()?;
                } else {
                    prost::encoding::skip_field(wire, tag, &mut buf, ctx).ok()?;
                }
            }
            Some(payload)
        }
        _ => None,
    }
}

/// Whether a channel with this metadata holds raw samples.
pub fn is_raw(metadata: &BTreeMap<String, String>) -> bool {
    metadata.contains_key(META_KEY) && metadata.contains_key(META_ENCODING)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_comes_back_as_it_went_in_either_form() {
        for bytes in [&[][..], &[2, 0, 7], &[0xAB; 300]] {
            assert_eq!(payload(ENCODING, &wrap(bytes)).unwrap(), bytes);
            assert_eq!(payload("zenoh", bytes).unwrap(), bytes);
        }
        assert!(payload("json", b"{}").is_none());
        // A field that is no payload is skipped; a cut one is no sample.
        let mut with_extra = wrap(&[1, 2]);
        prost::encoding::uint32::encode(2, &5, &mut with_extra);
        assert_eq!(payload(ENCODING, &with_extra).unwrap(), [1, 2]);
        assert!(payload(ENCODING, &wrap(&[1, 2, 3])[..3]).is_none());
    }

    #[test]
    fn the_schema_names_a_message_with_one_bytes_field() {
        let s = schema();
        let set = FileDescriptorSet::decode(s.data.as_ref()).unwrap();
        let file = &set.file[0];
        let full = format!("{}.{}", file.package(), file.message_type[0].name());
        assert_eq!(full, s.name);
        let field = &file.message_type[0].field[0];
        assert_eq!((field.number(), field.r#type()), (1, Type::Bytes));
    }
}
