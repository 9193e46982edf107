//! CSV tables through the `csv` crate, the one way every table is read and written.
//!
//! Reading takes a header by name (extra columns are ignored, a UTF-8 byte-order mark and
//! CRLF line ends are accepted, fields may be quoted, spaces around fields are trimmed)
//! into serde row types, and reports a bad row with its line. Writing quotes whatever
//! needs quoting, so a name with a comma or a quote stays one field.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// A table that could not be read: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}, line {line}: {problem}", path.display())]
pub struct TableError {
    pub path: PathBuf,
    pub line: usize,
    pub problem: String,
}

/// One parsed row and the line it started on (the header is line 1).
#[derive(Debug, Clone, PartialEq)]
pub struct Row<T> {
    pub line: usize,
    pub value: T,
}

/// The text up to and including its last newline: a last line a killed writer left
/// without its newline is not part of the table.
pub fn complete_lines(text: &str) -> &str {
    text.rfind('\n').map_or("", |end| &text[..=end])
}

/// The header of `text` (empty for an empty table).
pub fn header(path: &Path, text: &str) -> Result<Vec<String>, TableError> {
    let mut reader = reader(text);
    let header = reader.headers().map_err(|e| TableError {
        path: path.to_path_buf(),
        line: 1,
        problem: format!("cannot read the header: {e}"),
    })?;
    Ok(header.iter().map(str::to_string).collect())
}

/// A reader over `text` without its byte-order mark and with LF line ends (the `csv`
/// crate counts the lines of CRLF text one short, and rows are reported by line).
fn reader(text: &str) -> csv::Reader<std::io::Cursor<Vec<u8>>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(std::io::Cursor::new(
            text.replace("\r\n", "\n").into_bytes(),
        ))
}

/// Parses `text` (the contents of `path`) into rows, after checking that the header has
/// every column of `required`. An empty text is an empty table.
pub fn read_rows<T: DeserializeOwned>(
    path: &Path,
    text: &str,
    required: &[&str],
) -> Result<Vec<Row<T>>, TableError> {
    let error = |line: usize, problem: String| TableError {
        path: path.to_path_buf(),
        line,
        problem,
    };
    if text.trim().is_empty() {
        return Ok(Vec::new());
    }
    let mut reader = reader(text);
    let header = reader
        .headers()
        .map_err(|e| error(1, format!("cannot read the header: {e}")))?
        .clone();
    if let Some(missing) = required.iter().find(|c| !header.iter().any(|h| h == **c)) {
        return Err(error(
            1,
            format!(
                "missing column `{missing}` (need {})",
                required
                    .iter()
                    .map(|c| format!("`{c}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() as usize);
            error(line, format!("unreadable row: {e}"))
        })?;
        let line = record.position().map_or(0, |p| p.line() as usize);
        if record.iter().all(str::is_empty) {
            continue;
        }
        let value = record
            .deserialize(Some(&header))
            .map_err(|e| error(line, describe(&e, &header)))?;
        rows.push(Row { line, value });
    }
    Ok(rows)
}

/// A deserialisation error in terms of the column it is about.
fn describe(e: &csv::Error, header: &csv::StringRecord) -> String {
    match e.kind() {
        csv::ErrorKind::Deserialize { err, .. } => match err.field() {
            Some(i) => format!(
                "column `{}`: {}",
                header.get(i as usize).unwrap_or("?"),
                err.kind()
            ),
            None => err.kind().to_string(),
        },
        _ => e.to_string(),
    }
}

/// Writes `rows` as a table with a header from the row type's field names.
pub fn write_rows<T: Serialize>(rows: impl IntoIterator<Item = T>) -> String {
    let mut writer = csv::Writer::from_writer(Vec::new());
    for row in rows {
        writer
            .serialize(row)
            .expect("serialising a row into memory cannot fail");
    }
    into_string(writer)
}

/// A table of string fields under `header` (for tables whose columns vary).
pub fn write_records<R, F>(header: &[&str], rows: impl IntoIterator<Item = R>) -> String
where
    R: IntoIterator<Item = F>,
    F: AsRef<[u8]>,
{
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer
        .write_record(header)
        .expect("writing into memory cannot fail");
    for row in rows {
        writer
            .write_record(row)
            .expect("writing into memory cannot fail");
    }
    into_string(writer)
}

/// One row without a header (for appending to an open table).
pub fn record_line<T: Serialize>(row: &T) -> String {
    let mut writer = csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(Vec::new());
    writer
        .serialize(row)
        .expect("serialising a row into memory cannot fail");
    into_string(writer)
}

fn into_string(writer: csv::Writer<Vec<u8>>) -> String {
    let bytes = writer
        .into_inner()
        .expect("flushing into memory cannot fail");
    String::from_utf8(bytes).expect("rows of strings are UTF-8")
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    struct Named {
        frame: usize,
        name: String,
    }

    #[test]
    fn quoting_bom_crlf_and_extra_columns_are_read() {
        let path = Path::new("t.csv");
        let text =
            "\u{feff}\"frame\",extra,name\r\n0,x,\"real change, \"\"RC\"\"\"\r\n 1 ,y, b \r\n";
        let rows: Vec<Row<Named>> = read_rows(path, text, &["frame", "name"]).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].value.name, "real change, \"RC\"");
        assert_eq!(rows[1].value.name, "b");
        assert_eq!(rows[1].line, 3);
    }

    #[test]
    fn a_written_name_with_a_comma_and_quotes_reads_back() {
        let rows = [Named {
            frame: 3,
            name: "real change, \"RC\"".into(),
        }];
        let text = write_rows(&rows);
        assert_eq!(text.lines().count(), 2);
        let back: Vec<Row<Named>> = read_rows(Path::new("t.csv"), &text, &[]).unwrap();
        assert_eq!(back[0].value, rows[0]);
        assert_eq!(
            record_line(&rows[0]),
            "3,\"real change, \"\"RC\"\"\"\n".to_string()
        );
    }

    #[test]
    fn a_bad_row_names_its_line_and_column() {
        let path = Path::new("t.csv");
        let err = read_rows::<Named>(path, "frame,name\n0,a\nx,b\n", &[]).unwrap_err();
        assert_eq!(err.line, 3);
        assert!(err.problem.contains("`frame`"), "{err}");
        let err = read_rows::<Named>(path, "name\n", &["frame", "name"]).unwrap_err();
        assert!(err.to_string().contains("missing column `frame`"), "{err}");
    }

    #[test]
    fn a_last_line_without_newline_is_not_complete() {
        assert_eq!(complete_lines("a\n1\n2"), "a\n1\n");
        assert_eq!(complete_lines("a"), "");
    }
}
