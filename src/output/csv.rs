//! CSV files from `#[derive(Serialize)]` row structs: the header is the struct's field names,
//! so the columns cannot drift from the values.

use std::fmt::Write as _;
use std::io::Write;

use serde::{Serialize, Serializer};

/// A float as Rust's `Display` writes it: the shortest text that reads back to the same
/// number, never in exponent form (`0.00008131284199208721`, `150`). The `csv` crate's own
/// float format (`8.131284199208721e-5`, `150.0`) is another text for the same value; the
/// files keep the one they always had.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Shortest(pub f64);

impl Serialize for Shortest {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        // Formatted on the stack: a trace has tens of thousands of rows of 25 floats, and
        // `collect_str` would allocate a String for each.
        let mut buffer = StackText::default();
        if write!(buffer, "{}", self.0).is_ok() {
            serializer.serialize_str(buffer.as_str())
        } else {
            // Longer than the buffer (`Display` writes 1e-300 in full): on the heap.
            serializer.collect_str(&self.0)
        }
    }
}

/// A short text on the stack; writing more than it holds fails.
struct StackText {
    bytes: [u8; 48],
    len: usize,
}

impl Default for StackText {
    fn default() -> Self {
        StackText {
            bytes: [0; 48],
            len: 0,
        }
    }
}

impl StackText {
    fn as_str(&self) -> &str {
        // Only whole `&str`s are ever copied in, so the bytes are UTF-8.
        std::str::from_utf8(&self.bytes[..self.len]).unwrap_or_default()
    }
}

impl std::fmt::Write for StackText {
    fn write_str(&mut self, text: &str) -> std::fmt::Result {
        let end = self.len + text.len();
        let slot = self.bytes.get_mut(self.len..end).ok_or(std::fmt::Error)?;
        slot.copy_from_slice(text.as_bytes());
        self.len = end;
        Ok(())
    }
}

/// Three floats in a row (an axis triple), each as `Shortest`.
pub fn shortest3(values: [f64; 3]) -> [Shortest; 3] {
    values.map(Shortest)
}

/// Writes `rows` as CSV with a header line, RFC 4180 quoting only where a field needs it and
/// `\n` line ends. A file of no rows still has its header (the field names of `R::default()`).
pub fn write_rows<R, W>(out: W, rows: impl IntoIterator<Item = R>) -> std::io::Result<()>
where
    R: Serialize + Default,
    W: Write,
{
    let mut writer = ::csv::WriterBuilder::new()
        .has_headers(true)
        .from_writer(out);
    let mut any = false;
    for row in rows {
        writer.serialize(row).map_err(into_io)?;
        any = true;
    }
    if !any {
        writer
            .write_record(header_of(&R::default())?)
            .map_err(into_io)?;
    }
    writer.flush()
}

/// The header names of a row struct.
fn header_of<R: Serialize>(row: &R) -> std::io::Result<Vec<String>> {
    let mut probe = ::csv::WriterBuilder::new()
        .has_headers(true)
        .from_writer(Vec::new());
    probe.serialize(row).map_err(into_io)?;
    let bytes = probe
        .into_inner()
        .map_err(|error| std::io::Error::other(error.to_string()))?;
    let mut reader = ::csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(bytes.as_slice());
    let header = reader
        .records()
        .next()
        .transpose()
        .map_err(into_io)?
        .unwrap_or_default();
    Ok(header.iter().map(str::to_string).collect())
}

fn into_io(error: ::csv::Error) -> std::io::Error {
    match error.into_kind() {
        ::csv::ErrorKind::Io(error) => error,
        other => std::io::Error::other(format!("{other:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize, Default)]
    struct Row {
        name: String,
        value: Shortest,
        maybe: Option<Shortest>,
        flag: bool,
    }

    #[test]
    fn floats_keep_their_display_text_and_quoting_is_only_where_needed() {
        let mut out = Vec::new();
        let rows = [
            Row {
                name: "plain".into(),
                value: Shortest(0.00008131284199208721),
                maybe: None,
                flag: true,
            },
            Row {
                name: "a, \"quoted\"".into(),
                value: Shortest(150.0),
                maybe: Some(Shortest(-0.5)),
                flag: false,
            },
        ];
        write_rows(&mut out, rows).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "name,value,maybe,flag\nplain,0.00008131284199208721,,true\n\"a, \"\"quoted\"\"\",150,-0.5,false\n"
        );
    }

    #[test]
    fn long_float_texts_are_written_whole() {
        let mut out = Vec::new();
        let row = Row {
            value: Shortest(1e-300),
            ..Row::default()
        };
        write_rows(&mut out, [row]).unwrap();
        let text = String::from_utf8(out).unwrap();
        let field = text.lines().nth(1).unwrap().split(',').nth(1).unwrap();
        assert_eq!(field, 1e-300f64.to_string());
        assert_eq!(field.parse::<f64>().unwrap(), 1e-300);
    }

    #[test]
    fn no_rows_still_give_the_header() {
        let mut out = Vec::new();
        write_rows(&mut out, Vec::<Row>::new()).unwrap();
        assert_eq!(String::from_utf8(out).unwrap(), "name,value,maybe,flag\n");
    }
}
