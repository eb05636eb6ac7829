//! CDR payloads, byte-compatible with ROS 2.
//!
//! A dynav payload is what a ROS 2 middleware puts on the wire for a message: the 4-byte
//! encapsulation header followed by the message body in plain (XCDR1) CDR. The header is
//! `[0x00, 0x01, options, options]` for little-endian CDR (what dynav writes, and what ROS 2
//! on x86/ARM writes) or `[0x00, 0x00, ..]` for big-endian CDR (decoded too). Alignment of the
//! body counts from the first byte *after* the header. This is the payload zenoh-bridge-ros2dds
//! and rmw_zenoh carry and rosbag2 stores, so a dynav service and a ROS 2 node can read each
//! other's messages unchanged.
//!
//! The body is produced and parsed by [`cdr_encoding`] (the serializer of RustDDS and
//! ros2-client) from the serde derives of [`crate::msg`].
//!
//! Decoding never panics on bad input: short, truncated, garbage or over-long payloads give a
//! [`CdrError`]. Up to 3 zero bytes after the body are accepted, since DDS implementations pad
//! serialized payloads to a multiple of 4 bytes; anything more is refused as
//! [`CdrError::TrailingBytes`], which catches a payload decoded as the wrong type.

use byteorder::{BigEndian, ByteOrder, LittleEndian};
use serde::{de::DeserializeOwned, Serialize};

/// Length of the CDR encapsulation header.
pub const HEADER_LEN: usize = 4;
/// Encapsulation header dynav writes: plain CDR, little-endian, no options.
pub const HEADER_LE: [u8; HEADER_LEN] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of a big-endian plain CDR payload.
pub const HEADER_BE: [u8; HEADER_LEN] = [0x00, 0x00, 0x00, 0x00];
/// Most trailing (zero) padding bytes tolerated after the body.
pub const MAX_TRAILING_PADDING: usize = 3;

/// Byte order of a CDR body, as announced by the encapsulation header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Endianness {
    /// `CDR_LE`, header `[0, 1, _, _]`: what dynav and ROS 2 write.
    Little,
    /// `CDR_BE`, header `[0, 0, _, _]`.
    Big,
}

/// Errors of CDR encoding and decoding.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CdrError {
    /// The payload is shorter than the encapsulation header.
    #[error("CDR payload is {len} bytes long, shorter than the {HEADER_LEN}-byte encapsulation header")]
    TooShort {
        /// Payload length in bytes.
        len: usize,
    },
    /// The encapsulation header names a representation this crate does not decode.
    #[error(
        "unsupported CDR encapsulation {:02x} {:02x}: expected plain CDR, little-endian (00 01) or big-endian (00 00){}",
        .id[0], .id[1], encapsulation_hint(*.id)
    )]
    UnsupportedEncapsulation {
        /// The first two header bytes (the representation identifier).
        id: [u8; 2],
    },
    /// The body ended before the message did.
    #[error("CDR body of {body_len} bytes ends before the end of a {type_name} message")]
    Truncated {
        /// Body length in bytes (payload length less the header).
        body_len: usize,
        /// Rust type that was being decoded.
        type_name: &'static str,
    },
    /// The body's bytes are not a valid encoding of the expected type.
    #[error("CDR body is not a valid {type_name} message: {source}")]
    Malformed {
        /// Rust type that was being decoded.
        type_name: &'static str,
        /// What the CDR decoder found.
        #[source]
        source: cdr_encoding::Error,
    },
    /// Bytes are left after the message (beyond up to 3 zero padding bytes).
    #[error(
        "{trailing} unexpected bytes after the end of a {type_name} message ({consumed} of {body_len} body bytes used): wrong message type?"
    )]
    TrailingBytes {
        /// Number of bytes after the decoded message.
        trailing: usize,
        /// Body bytes the message used.
        consumed: usize,
        /// Body length in bytes.
        body_len: usize,
        /// Rust type that was decoded.
        type_name: &'static str,
    },
    /// The value could not be serialized (e.g. a serde implementation refused it).
    #[error("cannot CDR-encode a {type_name}: {source}")]
    Serialize {
        /// Rust type that was being encoded.
        type_name: &'static str,
        /// What the CDR encoder reported.
        #[source]
        source: cdr_encoding::Error,
    },
}

fn encapsulation_hint(id: [u8; 2]) -> &'static str {
    match id {
        [0x00, 0x02] | [0x00, 0x03] => " (this is parameter-list CDR, PL_CDR, not used for ROS 2 topics)",
        [0x00, 0x06..=0x0b] => " (this is XCDR2, not used by ROS 2 Humble)",
        _ => "",
    }
}

/// Encodes `value` as a little-endian CDR payload: header `[0, 1, 0, 0]` then the body.
///
/// # Errors
/// [`CdrError::Serialize`] if the value's serde implementation fails (never for the message
/// types of [`crate::msg`]).
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    encode_with(value, Endianness::Little)
}

/// Encodes `value` as a CDR payload in the given byte order.
///
/// Big-endian output exists for tests and for talking to big-endian peers; dynav itself
/// always publishes little-endian ([`encode`]).
///
/// # Errors
/// As [`encode`].
pub fn encode_with<T: Serialize>(value: &T, endianness: Endianness) -> Result<Vec<u8>, CdrError> {
    let mut out = Vec::with_capacity(HEADER_LEN + 64);
    let result = match endianness {
        Endianness::Little => {
            out.extend_from_slice(&HEADER_LE);
            // The serializer counts alignment from its own first byte, i.e. after the header.
            cdr_encoding::to_writer::<T, LittleEndian, _>(&mut out, value)
        }
        Endianness::Big => {
            out.extend_from_slice(&HEADER_BE);
            cdr_encoding::to_writer::<T, BigEndian, _>(&mut out, value)
        }
    };
    result.map_err(|source| CdrError::Serialize { type_name: std::any::type_name::<T>(), source })?;
    Ok(out)
}

/// Reads the encapsulation header of a payload.
///
/// # Errors
/// [`CdrError::TooShort`] or [`CdrError::UnsupportedEncapsulation`].
pub fn endianness(payload: &[u8]) -> Result<Endianness, CdrError> {
    match payload {
        [0x00, 0x01, _, _, ..] => Ok(Endianness::Little),
        [0x00, 0x00, _, _, ..] => Ok(Endianness::Big),
        [a, b, _, _, ..] => Err(CdrError::UnsupportedEncapsulation { id: [*a, *b] }),
        _ => Err(CdrError::TooShort { len: payload.len() }),
    }
}

/// Decodes a CDR payload (header + body) into a `T`.
///
/// Accepts little- and big-endian plain CDR; the two option bytes of the header are ignored.
///
/// # Errors
/// [`CdrError::TooShort`], [`CdrError::UnsupportedEncapsulation`], [`CdrError::Truncated`],
/// [`CdrError::Malformed`] or [`CdrError::TrailingBytes`]; never panics on bad input.
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    let endianness = endianness(payload)?;
    let body = &payload[HEADER_LEN..];
    match endianness {
        Endianness::Little => decode_body::<T, LittleEndian>(body),
        Endianness::Big => decode_body::<T, BigEndian>(body),
    }
}

fn decode_body<T: DeserializeOwned, BO: ByteOrder>(body: &[u8]) -> Result<T, CdrError> {
    let type_name = std::any::type_name::<T>();
    let (value, consumed) = cdr_encoding::from_bytes::<T, BO>(body).map_err(|source| match source {
        cdr_encoding::Error::Eof => CdrError::Truncated { body_len: body.len(), type_name },
        source => CdrError::Malformed { type_name, source },
    })?;
    let rest = body.get(consumed..).unwrap_or_default();
    if rest.len() > MAX_TRAILING_PADDING || rest.iter().any(|&b| b != 0) {
        return Err(CdrError::TrailingBytes { trailing: rest.len(), consumed, body_len: body.len(), type_name });
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Sample {
        a: u8,
        b: f64,
        name: String,
        values: Vec<u32>,
        flag: bool,
    }

    fn sample() -> Sample {
        Sample { a: 7, b: -1.5, name: "odd".into(), values: vec![1, 2, 3], flag: true }
    }

    #[test]
    fn round_trip_and_layout() {
        let bytes = encode(&sample()).expect("encode");
        // header, u8, 7 pad (f64 aligned to 8 after the header), f64, string len 4 "odd\0",
        // seq len 3, 3 x u32, bool.
        let mut expected = vec![0, 1, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0];
        expected.extend_from_slice(&(-1.5f64).to_le_bytes());
        expected.extend_from_slice(&[4, 0, 0, 0, b'o', b'd', b'd', 0]);
        expected.extend_from_slice(&[3, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, 1]);
        assert_eq!(bytes, expected);
        let back: Sample = decode(&bytes).expect("decode");
        assert_eq!(back, sample());
    }

    #[test]
    fn big_endian_round_trip() {
        let bytes = encode_with(&sample(), Endianness::Big).expect("encode");
        assert_eq!(&bytes[..4], &HEADER_BE);
        assert_eq!(&bytes[12..20], &(-1.5f64).to_be_bytes());
        assert_eq!(endianness(&bytes).expect("header"), Endianness::Big);
        let back: Sample = decode(&bytes).expect("decode");
        assert_eq!(back, sample());
    }

    #[test]
    fn header_options_are_ignored() {
        let mut bytes = encode(&sample()).expect("encode");
        bytes[3] = 0x03;
        bytes.extend_from_slice(&[0, 0, 0]);
        let back: Sample = decode(&bytes).expect("padding accepted");
        assert_eq!(back, sample());
    }

    #[test]
    fn short_payloads_are_errors() {
        for len in 0..HEADER_LEN {
            let err = decode::<Sample>(&HEADER_LE[..len]).expect_err("too short");
            assert!(matches!(err, CdrError::TooShort { len: l } if l == len), "{err}");
        }
    }

    #[test]
    fn bad_headers_are_errors() {
        let mut bytes = encode(&sample()).expect("encode");
        bytes[1] = 0x07;
        let err = decode::<Sample>(&bytes).expect_err("XCDR2 refused");
        assert!(matches!(err, CdrError::UnsupportedEncapsulation { id: [0, 7] }));
        assert!(err.to_string().contains("XCDR2"), "{err}");
        bytes[0] = 0xff;
        assert!(matches!(decode::<Sample>(&bytes), Err(CdrError::UnsupportedEncapsulation { .. })));
    }

    #[test]
    fn every_truncation_is_an_error() {
        let bytes = encode(&sample()).expect("encode");
        for len in HEADER_LEN..bytes.len() {
            let err = decode::<Sample>(&bytes[..len]).expect_err("truncated");
            assert!(matches!(err, CdrError::Truncated { .. } | CdrError::Malformed { .. }), "len {len}: {err}");
        }
    }

    #[test]
    fn trailing_garbage_is_an_error() {
        let mut bytes = encode(&sample()).expect("encode");
        bytes.push(0xAA);
        assert!(matches!(decode::<Sample>(&bytes), Err(CdrError::TrailingBytes { trailing: 1, .. })));
        let mut bytes = encode(&sample()).expect("encode");
        bytes.extend_from_slice(&[0; 4]);
        assert!(matches!(decode::<Sample>(&bytes), Err(CdrError::TrailingBytes { trailing: 4, .. })));
    }

    #[test]
    fn garbage_never_panics() {
        // A deterministic pseudo-random byte soup, including absurd sequence lengths.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for round in 0..2000 {
            let len = 4 + round % 64;
            let mut bytes: Vec<u8> = (0..len)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    (state >> 24) as u8
                })
                .collect();
            bytes[0] = 0;
            bytes[1] = (round % 2) as u8;
            let _ = decode::<Sample>(&bytes);
        }
        let mut huge = HEADER_LE.to_vec();
        huge.extend_from_slice(&[1, 0, 0, 0, 0, 0, 0, 0]);
        huge.extend_from_slice(&0.0f64.to_le_bytes());
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<Sample>(&huge).is_err());
    }

    #[test]
    fn invalid_utf8_and_bool_are_malformed() {
        let mut bytes = encode(&sample()).expect("encode");
        bytes[24] = 0xff; // first byte of "odd"
        assert!(matches!(decode::<Sample>(&bytes), Err(CdrError::Malformed { .. })));
        let mut bytes = encode(&sample()).expect("encode");
        let last = bytes.len() - 1;
        bytes[last] = 2;
        assert!(matches!(decode::<Sample>(&bytes), Err(CdrError::Malformed { .. })));
    }
}
