//! MAVLink FTP (FILE_TRANSFER_PROTOCOL): we serve no files, and say so at once.
//!
//! Ground stations try FTP before the parameter protocol (MAVProxy asks for
//! `@PARAM/param.pck` on every connect, QGC and MAVSDK for component metadata). Silence costs
//! each of them a timeout and an "FTP: request timed out" line; a NAK lets them fall back
//! immediately. Every request gets a NAK with the request's opcode, session and sequence
//! (+1, as the protocol's replies carry) and the error FILENOTFOUND for opening, reading or
//! listing (there is nothing there) or UNKNOWNCOMMAND for anything else. Never
//! NOSESSIONSAVAILABLE: that one tells a client to wait and retry.

use auvpilot_dialect::auvpilot::FILE_TRANSFER_PROTOCOL_DATA;

/// Header offsets of the FTP payload (seq u16, session, opcode, size, req_opcode,
/// burst_complete, padding, offset u32, then data).
const SEQ: usize = 0;
const SESSION: usize = 2;
const OPCODE: usize = 3;
const SIZE: usize = 4;
const REQ_OPCODE: usize = 5;
const DATA: usize = 12;

const OPCODE_NAK: u8 = 129;
const ERR_UNKNOWN_COMMAND: u8 = 7;
const ERR_FILE_NOT_FOUND: u8 = 10;

/// Opcodes that name a file or directory: ListDirectory 3, OpenFileRO 4, ReadFile 5,
/// OpenFileWO 11, CalcFileCRC32 14, BurstReadFile 15, ListDirectoryWithTime 19.
const FILE_OPCODES: [u8; 7] = [3, 4, 5, 11, 14, 15, 19];

/// The NAK for `request`, addressed to `to` (system, component).
pub fn refusal(request: &FILE_TRANSFER_PROTOCOL_DATA, to: (u8, u8)) -> FILE_TRANSFER_PROTOCOL_DATA {
    let asked = &request.payload;
    let seq = u16::from_le_bytes([asked[SEQ], asked[SEQ + 1]]).wrapping_add(1);
    let opcode = asked[OPCODE];
    let mut payload = [0u8; 251];
    payload[SEQ..SEQ + 2].copy_from_slice(&seq.to_le_bytes());
    payload[SESSION] = asked[SESSION];
    payload[OPCODE] = OPCODE_NAK;
    payload[SIZE] = 1;
    payload[REQ_OPCODE] = opcode;
    payload[DATA] = if FILE_OPCODES.contains(&opcode) {
        ERR_FILE_NOT_FOUND
    } else {
        ERR_UNKNOWN_COMMAND
    };
    FILE_TRANSFER_PROTOCOL_DATA {
        target_network: request.target_network,
        target_system: to.0,
        target_component: to.1,
        payload,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(seq: u16, session: u8, opcode: u8) -> FILE_TRANSFER_PROTOCOL_DATA {
        let mut payload = [0u8; 251];
        payload[0..2].copy_from_slice(&seq.to_le_bytes());
        payload[SESSION] = session;
        payload[OPCODE] = opcode;
        FILE_TRANSFER_PROTOCOL_DATA {
            target_network: 0,
            target_system: 1,
            target_component: 1,
            payload,
        }
    }

    #[test]
    fn every_request_gets_a_nak_that_matches_it() {
        let open = refusal(&request(41, 0, 4), (255, 190));
        assert_eq!((open.target_system, open.target_component), (255, 190));
        assert_eq!(u16::from_le_bytes([open.payload[0], open.payload[1]]), 42);
        assert_eq!(open.payload[OPCODE], OPCODE_NAK);
        assert_eq!(open.payload[REQ_OPCODE], 4);
        assert_eq!(
            (open.payload[SIZE], open.payload[DATA]),
            (1, ERR_FILE_NOT_FOUND)
        );
        let terminate = refusal(&request(u16::MAX, 3, 1), (255, 190));
        assert_eq!(
            u16::from_le_bytes([terminate.payload[0], terminate.payload[1]]),
            0
        );
        assert_eq!(terminate.payload[SESSION], 3);
        assert_eq!(terminate.payload[DATA], ERR_UNKNOWN_COMMAND);
    }
}
