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
        },
        end,
    ))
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
