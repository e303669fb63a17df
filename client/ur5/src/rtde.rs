//! RTDE (Real-Time Data Exchange, UR controller TCP 30004): framing, messages, data
//! packages, and a blocking client (docs/reference.md "UR5 and RTDE").
//!
//! A packet is `u16 size` (including the 3 header bytes) + `u8 type` + payload, all
//! big-endian. [`FrameDecoder`] turns an arbitrary byte stream (split or coalesced TCP
//! reads) into packets; the `encode_*`/`parse_*` functions are shared by the client and the
//! emulator so both sides speak the same bytes.
//!
//! This file is the codec both sides share; the client alone ([`RtdeClient`],
//! [`RtdeStream`]) is in `rtde/client.rs`.

use thiserror::Error;

mod client;
pub use client::{ControllerVersion, DataPackage, RtdeClient, RtdeStream};

/// Default RTDE port of a UR controller.
pub const RTDE_PORT: u16 = 30004;
/// The protocol version this client asks for.
pub const PROTOCOL_VERSION: u16 = 2;
/// Bytes of the packet header (size + type).
pub const HEADER_LEN: usize = 3;

/// Packet type bytes.
pub mod kind {
    pub const REQUEST_PROTOCOL_VERSION: u8 = b'V';
    pub const GET_URCONTROL_VERSION: u8 = b'v';
    pub const TEXT_MESSAGE: u8 = b'M';
    pub const DATA_PACKAGE: u8 = b'U';
    pub const SETUP_OUTPUTS: u8 = b'O';
    pub const SETUP_INPUTS: u8 = b'I';
    pub const START: u8 = b'S';
    pub const PAUSE: u8 = b'P';
}

/// Severity levels of an RTDE text message (protocol v2).
pub mod level {
    pub const EXCEPTION: u8 = 0;
    pub const ERROR: u8 = 1;
    pub const WARNING: u8 = 2;
    pub const INFO: u8 = 3;
}

/// Errors of the RTDE layer.
#[derive(Debug, Error)]
pub enum RtdeError {
    #[error("RTDE I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("RTDE protocol: {0}")]
    Protocol(String),
    #[error("RTDE variable {variable:?} is not known to the controller (NOT_FOUND)")]
    NotFound { variable: String },
    #[error("RTDE input {variable:?} is owned by another client (IN_USE)")]
    InUse { variable: String },
    #[error("RTDE controller refused {what}")]
    Refused { what: String },
    #[error("RTDE timed out waiting for {what}")]
    Timeout { what: String },
    #[error("RTDE connection closed by the controller")]
    Closed,
}

fn protocol(msg: impl Into<String>) -> RtdeError {
    RtdeError::Protocol(msg.into())
}

/// One RTDE packet: its type byte and payload (header stripped).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    pub kind: u8,
    pub payload: Vec<u8>,
}

/// Encodes a packet with its header. Fails if the payload does not fit in the u16 size.
pub fn encode_packet(kind: u8, payload: &[u8]) -> Result<Vec<u8>, RtdeError> {
    let size = payload.len() + HEADER_LEN;
    let size16 = u16::try_from(size)
        .map_err(|_| protocol(format!("packet of {size} bytes exceeds the u16 size field")))?;
    let mut out = Vec::with_capacity(size);
    out.extend_from_slice(&size16.to_be_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    Ok(out)
}

/// Incremental packet decoder over a byte buffer: feed it whatever `read` returned, then
/// pop complete packets. Survives packets split across reads and several packets per read.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buffer: Vec<u8>,
    start: usize,
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        // Compact before growing so the buffer stays bounded by one packet.
        if self.start > 0 && self.start == self.buffer.len() {
            self.buffer.clear();
            self.start = 0;
        } else if self.start > 4096 {
            self.buffer.drain(..self.start);
            self.start = 0;
        }
        self.buffer.extend_from_slice(bytes);
    }

    /// Bytes buffered but not yet returned as a packet.
    pub fn pending(&self) -> usize {
        self.buffer.len() - self.start
    }

    /// The next complete packet, `Ok(None)` if more bytes are needed, or an error for a
    /// size field below the header length (the stream cannot be resynchronised).
    pub fn next_packet(&mut self) -> Result<Option<Packet>, RtdeError> {
        let avail = &self.buffer[self.start..];
        if avail.len() < HEADER_LEN {
            return Ok(None);
        }
        let size = usize::from(u16::from_be_bytes([avail[0], avail[1]]));
        if size < HEADER_LEN {
            return Err(protocol(format!(
                "packet size field {size} is smaller than the 3-byte header"
            )));
        }
        if avail.len() < size {
            return Ok(None);
        }
        let packet = Packet {
            kind: avail[2],
            payload: avail[HEADER_LEN..size].to_vec(),
        };
        self.start += size;
        Ok(Some(packet))
    }
}

/// RTDE data types (type codes: docs/reference.md "UR5 and RTDE"), named as the
/// controller names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl DataType {
    /// The type name used in recipe replies.
    pub fn name(self) -> &'static str {
        match self {
            DataType::Bool => "BOOL",
            DataType::Uint8 => "UINT8",
            DataType::Uint32 => "UINT32",
            DataType::Uint64 => "UINT64",
            DataType::Int32 => "INT32",
            DataType::Double => "DOUBLE",
            DataType::Vector3d => "VECTOR3D",
            DataType::Vector6d => "VECTOR6D",
            DataType::Vector6Int32 => "VECTOR6INT32",
            DataType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "BOOL" => DataType::Bool,
            "UINT8" => DataType::Uint8,
            "UINT32" => DataType::Uint32,
            "UINT64" => DataType::Uint64,
            "INT32" => DataType::Int32,
            "DOUBLE" => DataType::Double,
            "VECTOR3D" => DataType::Vector3d,
            "VECTOR6D" => DataType::Vector6d,
            "VECTOR6INT32" => DataType::Vector6Int32,
            "VECTOR6UINT32" => DataType::Vector6Uint32,
            _ => return None,
        })
    }

    /// Encoded size in bytes.
    pub fn size(self) -> usize {
        match self {
            DataType::Bool | DataType::Uint8 => 1,
            DataType::Uint32 | DataType::Int32 => 4,
            DataType::Uint64 | DataType::Double => 8,
            DataType::Vector3d => 24,
            DataType::Vector6d => 48,
            DataType::Vector6Int32 | DataType::Vector6Uint32 => 24,
        }
    }
}

/// A value in a data package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    pub fn data_type(&self) -> DataType {
        match self {
            Value::Bool(_) => DataType::Bool,
            Value::Uint8(_) => DataType::Uint8,
            Value::Uint32(_) => DataType::Uint32,
            Value::Uint64(_) => DataType::Uint64,
            Value::Int32(_) => DataType::Int32,
            Value::Double(_) => DataType::Double,
            Value::Vector3d(_) => DataType::Vector3d,
            Value::Vector6d(_) => DataType::Vector6d,
            Value::Vector6Int32(_) => DataType::Vector6Int32,
            Value::Vector6Uint32(_) => DataType::Vector6Uint32,
        }
    }

    /// Appends the big-endian encoding.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Value::Bool(b) => out.push(u8::from(b)),
            Value::Uint8(v) => out.push(v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    /// Decodes one value of type `ty` from the front of `bytes` (which must be long enough).
    fn decode(ty: DataType, b: &[u8]) -> Value {
        let f64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            f64::from_be_bytes(a)
        };
        let u32_at = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        match ty {
            DataType::Bool => Value::Bool(b[0] != 0),
            DataType::Uint8 => Value::Uint8(b[0]),
            DataType::Uint32 => Value::Uint32(u32_at(0)),
            DataType::Uint64 => {
                let mut a = [0u8; 8];
                a.copy_from_slice(&b[..8]);
                Value::Uint64(u64::from_be_bytes(a))
            }
            DataType::Int32 => Value::Int32(u32_at(0) as i32),
            DataType::Double => Value::Double(f64_at(0)),
            DataType::Vector3d => Value::Vector3d(std::array::from_fn(|k| f64_at(8 * k))),
            DataType::Vector6d => Value::Vector6d(std::array::from_fn(|k| f64_at(8 * k))),
            DataType::Vector6Int32 => {
                Value::Vector6Int32(std::array::from_fn(|k| u32_at(4 * k) as i32))
            }
            DataType::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(|k| u32_at(4 * k))),
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Double(v) => Some(v),
            Value::Int32(v) => Some(f64::from(v)),
            Value::Uint32(v) => Some(f64::from(v)),
            Value::Uint8(v) => Some(f64::from(v)),
            _ => None,
        }
    }

    pub fn as_vec6(&self) -> Option<[f64; 6]> {
        match *self {
            Value::Vector6d(v) => Some(v),
            _ => None,
        }
    }
}

/// Encodes a data package payload: recipe id then the values in recipe order.
pub fn encode_data_package(recipe_id: u8, values: &[Value]) -> Vec<u8> {
    let mut out =
        Vec::with_capacity(1 + values.iter().map(|v| v.data_type().size()).sum::<usize>());
    out.push(recipe_id);
    values.iter().for_each(|v| v.encode(&mut out));
    out
}

/// Decodes a data package payload against the recipe's types; checks the exact length.
pub fn decode_data_package(
    payload: &[u8],
    types: &[DataType],
) -> Result<(u8, Vec<Value>), RtdeError> {
    let Some((&id, mut rest)) = payload.split_first() else {
        return Err(protocol("empty data package (no recipe id)"));
    };
    let expected: usize = types.iter().map(|t| t.size()).sum();
    if rest.len() != expected {
        return Err(protocol(format!(
            "data package for recipe {id} has {} value bytes, its recipe needs {expected}",
            rest.len()
        )));
    }
    let mut values = Vec::with_capacity(types.len());
    for &ty in types {
        values.push(Value::decode(ty, rest));
        rest = &rest[ty.size()..];
    }
    Ok((id, values))
}

/// Payload of an output setup request. Protocol v2 prefixes the frequency.
pub fn encode_setup_outputs(protocol_version: u16, frequency: f64, names: &[&str]) -> Vec<u8> {
    let mut out = Vec::new();
    if protocol_version >= 2 {
        out.extend_from_slice(&frequency.to_be_bytes());
    }
    out.extend_from_slice(names.join(",").as_bytes());
    out
}

/// Parses an output setup request: (frequency, names); v1 has no frequency (None).
pub fn parse_setup_outputs(
    protocol_version: u16,
    payload: &[u8],
) -> Result<(Option<f64>, Vec<String>), RtdeError> {
    let (freq, names) = if protocol_version >= 2 {
        if payload.len() < 8 {
            return Err(protocol("output setup shorter than its 8-byte frequency"));
        }
        let mut a = [0u8; 8];
        a.copy_from_slice(&payload[..8]);
        (Some(f64::from_be_bytes(a)), &payload[8..])
    } else {
        (None, payload)
    };
    Ok((freq, split_names(names)?))
}

/// Splits a comma-joined ASCII name list.
pub fn split_names(bytes: &[u8]) -> Result<Vec<String>, RtdeError> {
    let text = std::str::from_utf8(bytes).map_err(|_| protocol("variable names are not UTF-8"))?;
    // Clients such as ur_rtde end the list with a comma; the controller ignores it.
    let text = text.strip_suffix(',').unwrap_or(text);
    if text.is_empty() {
        return Ok(Vec::new());
    }
    Ok(text.split(',').map(|s| s.trim().to_string()).collect())
}

/// Payload of a setup reply: recipe id then comma-joined type names.
pub fn encode_setup_reply(recipe_id: u8, type_names: &[&str]) -> Vec<u8> {
    let mut out = vec![recipe_id];
    out.extend_from_slice(type_names.join(",").as_bytes());
    out
}

/// Payload of a protocol-v2 text message: u8 length + message, u8 length + source, u8
/// level (longer strings are cut at 255 bytes).
pub fn encode_text_message(message: &str, source: &str, level: u8) -> Vec<u8> {
    let m = &message.as_bytes()[..message.len().min(255)];
    let s = &source.as_bytes()[..source.len().min(255)];
    let mut out = Vec::with_capacity(3 + m.len() + s.len());
    out.push(m.len() as u8);
    out.extend_from_slice(m);
    out.push(s.len() as u8);
    out.extend_from_slice(s);
    out.push(level);
    out
}

/// Parses a v2 text message: (message, source, level).
pub fn parse_text_message(payload: &[u8]) -> Result<(String, String, u8), RtdeError> {
    let bad = || protocol("malformed text message");
    let (&mlen, rest) = payload.split_first().ok_or_else(bad)?;
    let mlen = usize::from(mlen);
    if rest.len() < mlen + 1 {
        return Err(bad());
    }
    let message = String::from_utf8_lossy(&rest[..mlen]).into_owned();
    let rest = &rest[mlen..];
    let slen = usize::from(rest[0]);
    if rest.len() < 1 + slen + 1 {
        return Err(bad());
    }
    let source = String::from_utf8_lossy(&rest[1..1 + slen]).into_owned();
    Ok((message, source, rest[1 + slen]))
}

/// A recipe the controller accepted.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    pub id: u8,
    pub names: Vec<String>,
    pub types: Vec<DataType>,
}

impl Recipe {
    /// The payload of an input data package of `values`, which must match the recipe's
    /// types one for one.
    pub fn encode_inputs(&self, values: &[Value]) -> Result<Vec<u8>, RtdeError> {
        let matches = values.len() == self.types.len()
            && values
                .iter()
                .zip(&self.types)
                .all(|(v, t)| v.data_type() == *t);
        if !matches {
            return Err(protocol(format!(
                "values do not match input recipe {}",
                self.id
            )));
        }
        Ok(encode_data_package(self.id, values))
    }
}

/// Checks a setup reply: NOT_FOUND / IN_USE name the variable.
pub fn parse_setup_reply(payload: &[u8], names: &[&str]) -> Result<Recipe, RtdeError> {
    let Some((&id, rest)) = payload.split_first() else {
        return Err(protocol("empty recipe setup reply"));
    };
    let type_names = split_names(rest)?;
    if type_names.len() != names.len() {
        return Err(protocol(format!(
            "recipe reply lists {} types for {} variables",
            type_names.len(),
            names.len()
        )));
    }
    let mut types = Vec::with_capacity(names.len());
    for (name, ty) in names.iter().zip(&type_names) {
        match ty.as_str() {
            "NOT_FOUND" => {
                return Err(RtdeError::NotFound {
                    variable: name.to_string(),
                });
            }
            "IN_USE" => {
                return Err(RtdeError::InUse {
                    variable: name.to_string(),
                });
            }
            other => types.push(DataType::from_name(other).ok_or_else(|| {
                protocol(format!("unknown type {other:?} for variable {name:?}"))
            })?),
        }
    }
    if id == 0 {
        return Err(RtdeError::Refused {
            what: format!("recipe {}", names.join(",")),
        });
    }
    Ok(Recipe {
        id,
        names: names.iter().map(|s| s.to_string()).collect(),
        types,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_request_protocol_version_2() {
        let bytes = encode_packet(
            kind::REQUEST_PROTOCOL_VERSION,
            &PROTOCOL_VERSION.to_be_bytes(),
        )
        .unwrap();
        assert_eq!(bytes, [0x00, 0x05, 0x56, 0x00, 0x02]);
    }

    #[test]
    fn golden_setup_outputs_v2() {
        let payload = encode_setup_outputs(2, 125.0, &["timestamp", "actual_q"]);
        let bytes = encode_packet(kind::SETUP_OUTPUTS, &payload).unwrap();
        let mut expected = vec![0x00, 0x1D, 0x4F, 0x40, 0x5F, 0x40, 0, 0, 0, 0, 0];
        expected.extend_from_slice(b"timestamp,actual_q");
        assert_eq!(bytes, expected);
        let (freq, names) = parse_setup_outputs(2, &payload).unwrap();
        assert_eq!(freq, Some(125.0));
        assert_eq!(names, ["timestamp", "actual_q"]);
        assert_eq!(
            split_names(b"timestamp,actual_q,").unwrap(),
            ["timestamp", "actual_q"]
        );
        // Protocol v1 has no frequency.
        assert_eq!(encode_setup_outputs(1, 125.0, &["timestamp"]), b"timestamp");
    }

    #[test]
    fn golden_setup_reply_and_not_found_in_use() {
        let mut reply = vec![0x01];
        reply.extend_from_slice(b"DOUBLE,VECTOR6D");
        assert_eq!(encode_setup_reply(1, &["DOUBLE", "VECTOR6D"]), reply);
        let r = parse_setup_reply(&reply, &["timestamp", "actual_q"]).unwrap();
        assert_eq!(r.types, [DataType::Double, DataType::Vector6d]);

        let mut nf = vec![0x02];
        nf.extend_from_slice(b"DOUBLE,NOT_FOUND");
        match parse_setup_reply(&nf, &["timestamp", "actual_bogus"]) {
            Err(RtdeError::NotFound { variable }) => assert_eq!(variable, "actual_bogus"),
            other => panic!("expected NOT_FOUND, got {other:?}"),
        }
        let mut iu = vec![0x00];
        iu.extend_from_slice(b"IN_USE");
        let err = parse_setup_reply(&iu, &["input_double_register_24"]).unwrap_err();
        assert!(
            err.to_string().contains("input_double_register_24"),
            "{err}"
        );
    }

    #[test]
    fn golden_data_package_every_type() {
        let values = [
            Value::Bool(true),
            Value::Uint8(0xAB),
            Value::Uint32(0x0102_0304),
            Value::Uint64(0x0102_0304_0506_0708),
            Value::Int32(-2),
            Value::Double(1.5),
            Value::Vector3d([1.0, -2.0, 0.5]),
            Value::Vector6d([0.0, 0.0, 0.0, 0.0, 0.0, 2.0]),
            Value::Vector6Int32([1, -1, 0, 0, 0, 7]),
            Value::Vector6Uint32([1, 2, 3, 4, 5, 0xFFFF_FFFF]),
        ];
        let payload = encode_data_package(3, &values);
        let mut e: Vec<u8> = vec![0x03, 0x01, 0xAB, 0x01, 0x02, 0x03, 0x04];
        e.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8]);
        e.extend_from_slice(&[0xFF, 0xFF, 0xFF, 0xFE]);
        e.extend_from_slice(&[0x3F, 0xF8, 0, 0, 0, 0, 0, 0]);
        e.extend_from_slice(&[0x3F, 0xF0, 0, 0, 0, 0, 0, 0]);
        e.extend_from_slice(&[0xC0, 0x00, 0, 0, 0, 0, 0, 0]);
        e.extend_from_slice(&[0x3F, 0xE0, 0, 0, 0, 0, 0, 0]);
        e.extend_from_slice(&[0u8; 40]);
        e.extend_from_slice(&[0x40, 0x00, 0, 0, 0, 0, 0, 0]);
        e.extend_from_slice(&[0, 0, 0, 1, 0xFF, 0xFF, 0xFF, 0xFF]);
        e.extend_from_slice(&[0u8; 12]);
        e.extend_from_slice(&[0, 0, 0, 7]);
        e.extend_from_slice(&[0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, 4, 0, 0, 0, 5]);
        e.extend_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF]);
        assert_eq!(payload, e);
        let types: Vec<DataType> = values.iter().map(|v| v.data_type()).collect();
        let (id, back) = decode_data_package(&payload, &types).unwrap();
        assert_eq!(id, 3);
        assert_eq!(back, values);
        // A package one byte short is an error, not a panic.
        assert!(decode_data_package(&payload[..payload.len() - 1], &types).is_err());
        for t in &types {
            assert_eq!(DataType::from_name(t.name()), Some(*t));
        }
    }

    #[test]
    fn golden_text_message_and_controller_version() {
        let p = encode_text_message("hi", "tr", level::INFO);
        assert_eq!(p, [2, b'h', b'i', 2, b't', b'r', 3]);
        assert_eq!(
            parse_text_message(&p).unwrap(),
            ("hi".into(), "tr".into(), 3)
        );
        assert_eq!(
            encode_packet(kind::GET_URCONTROL_VERSION, &[]).unwrap(),
            [0, 3, 0x76]
        );
        assert_eq!(encode_packet(kind::START, &[]).unwrap(), [0, 3, 0x53]);
        assert_eq!(encode_packet(kind::PAUSE, &[]).unwrap(), [0, 3, 0x50]);
    }

    fn stream_of_packets() -> (Vec<u8>, Vec<Packet>) {
        let packets = vec![
            Packet {
                kind: b'V',
                payload: vec![1],
            },
            Packet {
                kind: b'U',
                payload: encode_data_package(1, &[Value::Double(0.25), Value::Int32(7)]),
            },
            Packet {
                kind: b'M',
                payload: encode_text_message("ok", "ctl", level::INFO),
            },
            Packet {
                kind: b'S',
                payload: vec![],
            },
        ];
        let mut bytes = Vec::new();
        for p in &packets {
            bytes.extend(encode_packet(p.kind, &p.payload).unwrap());
        }
        (bytes, packets)
    }

    /// Every complete packet the decoder holds, in order.
    fn complete_packets(dec: &mut FrameDecoder) -> Vec<Packet> {
        let mut got = Vec::new();
        while let Some(p) = dec.next_packet().unwrap() {
            got.push(p);
        }
        got
    }

    #[test]
    fn decoder_survives_split_reads() {
        let (bytes, packets) = stream_of_packets();
        let mut dec = FrameDecoder::new();
        let mut got = Vec::new();
        for b in &bytes {
            dec.push(std::slice::from_ref(b));
            got.extend(complete_packets(&mut dec));
        }
        assert_eq!(got, packets);
        assert_eq!(dec.pending(), 0);
    }

    #[test]
    fn decoder_survives_coalesced_reads() {
        let (bytes, packets) = stream_of_packets();
        let mut dec = FrameDecoder::new();
        dec.push(&bytes);
        dec.push(&bytes[..3]); // start of a fifth packet, incomplete
        assert_eq!(complete_packets(&mut dec), packets);
        assert_eq!(dec.pending(), 3);
    }

    #[test]
    fn decoder_rejects_size_below_header() {
        let mut dec = FrameDecoder::new();
        dec.push(&[0x00, 0x02, b'V']);
        assert!(dec.next_packet().is_err());
    }
}
