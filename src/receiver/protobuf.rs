//! Protobuf wire encoding, as much of it as the recording's Foxglove messages need: doubles,
//! varints (integers, enums), length-delimited bytes, strings and nested messages. Fields are
//! written in the order given; a reader takes them in any order. The field numbers are those of
//! the schemas in `foxglove/` (tools/interop/foxglove_descriptors.py writes them).

/// A message being encoded.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Message {
    bytes: Vec<u8>,
}

/// Wire types.
const VARINT: u32 = 0;
const FIXED64: u32 = 1;
const LENGTH_DELIMITED: u32 = 2;

fn push_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

impl Message {
    /// An empty message.
    pub fn new() -> Self {
        Self::default()
    }

    fn key(&mut self, field: u32, wire: u32) {
        push_varint(&mut self.bytes, u64::from(field << 3 | wire));
    }

    /// A `double` field.
    pub fn double(mut self, field: u32, v: f64) -> Self {
        self.key(field, FIXED64);
        self.bytes.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// An `int64`, `uint32`, `int32` (non-negative) or enum field.
    pub fn varint(mut self, field: u32, v: u64) -> Self {
        self.key(field, VARINT);
        push_varint(&mut self.bytes, v);
        self
    }

    /// A `bytes` field.
    pub fn bytes(mut self, field: u32, v: &[u8]) -> Self {
        self.key(field, LENGTH_DELIMITED);
        push_varint(&mut self.bytes, v.len() as u64);
        self.bytes.extend_from_slice(v);
        self
    }

    /// A `string` field.
    pub fn string(self, field: u32, v: &str) -> Self {
        self.bytes(field, v.as_bytes())
    }

    /// A nested message field (once per element for a repeated one).
    pub fn message(self, field: u32, v: &Message) -> Self {
        self.bytes(field, &v.bytes)
    }

    /// The encoded message.
    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }
}

/// A `google.protobuf.Timestamp` of nanoseconds since the epoch.
pub fn timestamp(ns: u64) -> Message {
    Message::new()
        .varint(1, ns / 1_000_000_000)
        .varint(2, ns % 1_000_000_000)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The encodings of the protobuf documentation's examples ("Encoding": 150 in field 1,
    /// "testing" in field 2, a message holding the first in field 3) and a double.
    #[test]
    fn fields_encode_as_the_protobuf_documentation_says() {
        assert_eq!(
            Message::new().varint(1, 150).into_bytes(),
            [0x08, 0x96, 0x01]
        );
        assert_eq!(
            Message::new().string(2, "testing").into_bytes(),
            [0x12, 0x07, b't', b'e', b's', b't', b'i', b'n', b'g']
        );
        let inner = Message::new().varint(1, 150);
        assert_eq!(
            Message::new().message(3, &inner).into_bytes(),
            [0x1a, 0x03, 0x08, 0x96, 0x01]
        );
        let mut d = vec![0x09];
        d.extend_from_slice(&1.5f64.to_le_bytes());
        assert_eq!(Message::new().double(1, 1.5).into_bytes(), d);
        assert_eq!(
            timestamp(3_250_000_000).into_bytes(),
            [0x08, 0x03, 0x10, 0x80, 0xe5, 0x9a, 0x77]
        );
    }
}
