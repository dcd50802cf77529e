//! One record of the state directory as bytes, without any I/O: a one-line header that names the
//! record, its format version, the payload's length and its CRC-32, then the payload.
//!
//! ```text
//! auvpilot-state 1 params 57 9a3c01f2\n
//! {"CTL_GAMMA":0.35, ...}
//! ```
//!
//! The header makes a file that belongs to something else (a foreign file, another record
//! copied under this name, a newer format) recognisable, and the length and checksum make a
//! torn or bit-rotted one recognisable: [`decode`] says which it is, in words for the log.

/// First word of every record.
pub const MAGIC: &str = "auvpilot-state";
/// The header format this build writes and reads.
pub const VERSION: u32 = 1;

/// Why bytes are not the record they should be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    #[error("not an auvpilot state record (no \"{MAGIC}\" header)")]
    Foreign,
    #[error("format version {found}, this build reads {VERSION}")]
    Version { found: String },
    #[error("record of {found:?}, expected {expected:?}")]
    WrongName { found: String, expected: String },
    #[error("malformed header: {0}")]
    Header(String),
    #[error("truncated or padded: header says {expected} payload bytes, file has {found}")]
    Length { expected: usize, found: usize },
    #[error("checksum mismatch: header says {stored:08x}, payload has {computed:08x}")]
    Checksum { stored: u32, computed: u32 },
}

/// Record names: short, lowercase, file-name safe (they are the file names).
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
}

/// The bytes of record `name` holding `payload`.
pub fn encode(name: &str, payload: &[u8]) -> Vec<u8> {
    let header = format!(
        "{MAGIC} {VERSION} {name} {} {:08x}\n",
        payload.len(),
        crc32fast::hash(payload)
    );
    let mut bytes = Vec::with_capacity(header.len() + payload.len());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(payload);
    bytes
}

/// The payload of record `name` in `bytes`, checked.
pub fn decode<'a>(name: &str, bytes: &'a [u8]) -> Result<&'a [u8], RecordError> {
    let Some(newline) = bytes.iter().take(256).position(|b| *b == b'\n') else {
        return Err(if bytes.starts_with(MAGIC.as_bytes()) {
            RecordError::Header("no end of header line".to_string())
        } else {
            RecordError::Foreign
        });
    };
    let header = std::str::from_utf8(&bytes[..newline]).map_err(|_| RecordError::Foreign)?;
    let payload = &bytes[newline + 1..];
    let fields: Vec<&str> = header.split(' ').collect();
    if fields.first() != Some(&MAGIC) {
        return Err(RecordError::Foreign);
    }
    let [_, version, found_name, length, checksum] = fields[..] else {
        return Err(RecordError::Header(format!(
            "{} fields, expected 5: {header:?}",
            fields.len()
        )));
    };
    if version != VERSION.to_string() {
        return Err(RecordError::Version {
            found: version.to_string(),
        });
    }
    if found_name != name {
        return Err(RecordError::WrongName {
            found: found_name.to_string(),
            expected: name.to_string(),
        });
    }
    let expected: usize = length
        .parse()
        .map_err(|_| RecordError::Header(format!("length {length:?}: not a number")))?;
    let stored = u32::from_str_radix(checksum, 16)
        .map_err(|_| RecordError::Header(format!("checksum {checksum:?}: not hex")))?;
    if payload.len() != expected {
        return Err(RecordError::Length {
            expected,
            found: payload.len(),
        });
    }
    let computed = crc32fast::hash(payload);
    if computed != stored {
        return Err(RecordError::Checksum { stored, computed });
    }
    Ok(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_names_every_kind_of_damage() {
        let bytes = encode("params", b"{\"CTL_GAMMA\":0.35}");
        assert_eq!(decode("params", &bytes), Ok(&b"{\"CTL_GAMMA\":0.35}"[..]));
        assert_eq!(decode("params", &encode("params", b"")), Ok(&b""[..]));

        assert_eq!(
            decode("params", b"[controller]\n"),
            Err(RecordError::Foreign)
        );
        assert_eq!(decode("params", b""), Err(RecordError::Foreign));
        assert!(matches!(
            decode("mission", &bytes),
            Err(RecordError::WrongName { .. })
        ));
        let newer = String::from_utf8(bytes.clone())
            .unwrap()
            .replacen(" 1 ", " 2 ", 1);
        assert!(matches!(
            decode("params", newer.as_bytes()),
            Err(RecordError::Version { .. })
        ));
        // Torn: every strict prefix is refused.
        for cut in 0..bytes.len() {
            assert!(decode("params", &bytes[..cut]).is_err(), "prefix {cut}");
        }
        let mut padded = bytes.clone();
        padded.push(b' ');
        assert!(matches!(
            decode("params", &padded),
            Err(RecordError::Length { .. })
        ));
        // Every single flipped bit of the payload is caught.
        let start = bytes.iter().position(|b| *b == b'\n').unwrap() + 1;
        for at in start..bytes.len() {
            for bit in 0..8 {
                let mut flipped = bytes.clone();
                flipped[at] ^= 1 << bit;
                assert!(decode("params", &flipped).is_err(), "byte {at} bit {bit}");
            }
        }
        let message = decode("params", &padded).unwrap_err().to_string();
        assert!(message.contains("header says"), "{message}");
    }

    #[test]
    fn names_are_file_name_safe() {
        assert!(valid_name("signing_timestamp"));
        assert!(!valid_name(""));
        assert!(!valid_name("../params"));
        assert!(!valid_name("Params"));
        assert!(!valid_name("a.tmp"));
    }
}
