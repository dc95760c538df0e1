//! MAVLink frames in a UDP datagram: split, checked (length, CRC of every message the common
//! dialect defines) and parsed, without losing the original bytes for pass-through.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

/// One frame of a datagram.
#[derive(Debug, Clone)]
pub struct Frame<'a> {
    /// The frame's bytes, exactly as received.
    pub bytes: &'a [u8],
    /// Its header (system, component, sequence).
    pub header: MavHeader,
    /// Protocol version.
    pub version: MavlinkVersion,
    /// The message's id.
    pub message_id: u32,
    /// The message, when the common dialect defines its id.
    pub message: Option<MavMessage>,
    /// Whether it carries a MAVLink 2 signature.
    pub signed: bool,
}

/// Why a datagram was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Not a MAVLink start byte, or a frame cut short.
    Malformed,
    /// A known message whose checksum does not match.
    BadCrc,
    /// A known message whose payload does not parse.
    BadPayload,
}

/// Splits `datagram` into frames. Any bad frame refuses the whole datagram: a datagram is
/// what its sender wrote at once, and forwarding half of it would be worse than none.
pub fn split(datagram: &[u8]) -> Result<Vec<Frame<'_>>, FrameError> {
    let mut frames = Vec::new();
    let mut rest = datagram;
    while !rest.is_empty() {
        let (frame, used) = one(rest)?;
        frames.push(frame);
        rest = &rest[used..];
    }
    if frames.is_empty() {
        return Err(FrameError::Malformed);
    }
    Ok(frames)
}

fn one(b: &[u8]) -> Result<(Frame<'_>, usize), FrameError> {
    let (version, header_len, crc_from) = match b.first() {
        Some(0xFD) => (MavlinkVersion::V2, 10usize, 1usize),
        Some(0xFE) => (MavlinkVersion::V1, 6usize, 1usize),
        _ => return Err(FrameError::Malformed),
    };
    if b.len() < header_len + 2 {
        return Err(FrameError::Malformed);
    }
    let len = b[1] as usize;
    let (seq, sys, comp, msgid, signed) = match version {
        MavlinkVersion::V2 => (
            b[4],
            b[5],
            b[6],
            u32::from_le_bytes([b[7], b[8], b[9], 0]),
            b[2] & 0x01 != 0,
        ),
        MavlinkVersion::V1 => (b[2], b[3], b[4], u32::from(b[5]), false),
    };
    let end = header_len + len + 2 + if signed { 13 } else { 0 };
    if b.len() < end {
        return Err(FrameError::Malformed);
    }
    let payload = &b[header_len..header_len + len];
    let crc = u16::from_le_bytes([b[header_len + len], b[header_len + len + 1]]);
    let known = MavMessage::default_message_from_id(msgid).is_some();
    let message = if known {
        let expected =
            mavlink::calculate_crc(&b[crc_from..header_len + len], MavMessage::extra_crc(msgid));
        if expected != crc {
            return Err(FrameError::BadCrc);
        }
        Some(MavMessage::parse(version, msgid, payload).map_err(|_| FrameError::BadPayload)?)
    } else {
        None // another dialect's message
    };
    let header = MavHeader {
        system_id: u32::from(sys),
        component_id: comp,
        sequence: seq,
    };
    Ok((
        Frame {
            bytes: &b[..end],
            header,
            version,
            message_id: msgid,
            message,
            signed,
        },
        end,
    ))
}

/// MAVLink 2 signing with a link's secret key (<https://mavlink.io/en/guide/message_signing.html>),
/// through mavlink's own `SigningData`: it checks a frame's signature and its timestamp against
/// replay, and signs what the bridge sends.
pub struct Signer {
    incoming: mavlink::SigningData,
    outgoing: mavlink::SigningData,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Signer { .. }") // never the key
    }
}

impl Signer {
    /// A signer with this 32-byte key; `link_id` is the bridge's in what it signs.
    pub fn new(key: [u8; 32], link_id: u8) -> Self {
        let config = |sign| mavlink::SigningConfig::new(key, link_id, sign, false);
        Self {
            incoming: mavlink::SigningData::from_config(config(false)),
            outgoing: mavlink::SigningData::from_config(config(true)),
        }
    }

    /// The key in a file: 64 hexadecimal digits (surrounding white space ignored), or the 32
    /// bytes themselves.
    pub fn key_from_file(path: &std::path::Path) -> Result<[u8; 32], String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let text = String::from_utf8_lossy(&bytes);
        let hex = text.trim();
        if hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            let mut key = [0u8; 32];
            for (i, k) in key.iter_mut().enumerate() {
                *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
            }
            return Ok(key);
        }
        <[u8; 32]>::try_from(bytes.as_slice()).map_err(|_| {
            format!(
                "{}: a signing key is 64 hexadecimal digits or 32 bytes ({} bytes here)",
                path.display(),
                bytes.len()
            )
        })
    }

    /// Whether `frame` is signed with the key, newer than the last of its stream.
    pub fn verify(&self, frame: &Frame<'_>) -> bool {
        if !frame.signed || frame.bytes.len() > mavlink::consts::MAX_FRAME_SIZE {
            return false;
        }
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        raw.as_mut_slice()[..frame.bytes.len()].copy_from_slice(frame.bytes);
        self.incoming.verify_signature(&raw)
    }

    /// A signed MAVLink 2 frame of `message` from `header`.
    pub fn encode(&self, header: MavHeader, message: &MavMessage) -> Vec<u8> {
        let mut raw = mavlink::MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, message);
        self.outgoing.sign_message(&mut raw);
        raw.raw_bytes().to_vec()
    }
}

/// A MAVLink 2 frame of `message` from `header`.
pub fn encode(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut out = Vec::with_capacity(280);
    // Writing into a Vec cannot fail.
    let _ = mavlink::write_v2_msg(&mut out, header, message);
    out
}

/// The type-mask bits that ignore a setpoint's position and velocity: with the acceleration
/// bits and FORCE clear, an acceleration-only setpoint (yaw bits are the caller's).
pub fn position_and_velocity_ignored() -> mavlink::dialects::common::PositionTargetTypemask {
    use mavlink::dialects::common::PositionTargetTypemask as T;
    T::POSITION_TARGET_TYPEMASK_X_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
}

/// The type-mask bits of a velocity setpoint: position and acceleration ignored.
pub fn position_and_acceleration_ignored() -> mavlink::dialects::common::PositionTargetTypemask {
    use mavlink::dialects::common::PositionTargetTypemask as T;
    T::POSITION_TARGET_TYPEMASK_X_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE
}

/// The type-mask bits of a position setpoint: velocity and acceleration ignored.
pub fn velocity_and_acceleration_ignored() -> mavlink::dialects::common::PositionTargetTypemask {
    use mavlink::dialects::common::PositionTargetTypemask as T;
    T::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signing_key_is_64_hex_digits_or_32_bytes_and_anything_else_is_named() {
        let dir = std::env::temp_dir().join(format!("leash-key-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let at = |name: &str, bytes: &[u8]| {
            let p = dir.join(name);
            std::fs::write(&p, bytes).unwrap();
            Signer::key_from_file(&p)
        };
        let hex = format!("{}\n", "0a".repeat(32));
        assert_eq!(at("hex", hex.as_bytes()), Ok([10u8; 32]));
        assert_eq!(at("raw", &[3u8; 32]), Ok([3u8; 32]));
        let short = at("short", b"0a0b").unwrap_err();
        assert!(short.contains("64 hexadecimal digits"), "{short}");
        assert!(Signer::key_from_file(&dir.join("missing")).is_err());
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn what_one_signer_signs_another_with_the_key_verifies_once() {
        let msg = MavMessage::HEARTBEAT(Default::default());
        let header = MavHeader::default();
        let bytes = Signer::new([5u8; 32], 1).encode(header, &msg);
        let frames = split(&bytes).unwrap();
        assert!(frames[0].signed);
        let check = Signer::new([5u8; 32], 2);
        assert!(check.verify(&frames[0]));
        assert!(!check.verify(&frames[0]), "a replay");
        assert!(!Signer::new([6u8; 32], 2).verify(&frames[0]), "another key");
        let plain = encode(header, &msg);
        assert!(!check.verify(&split(&plain).unwrap()[0]), "unsigned");
    }
}
