//! The CSV reading the three loaders share: a `csv` reader over the text, the header with its
//! line number, the data records with theirs, and the field parsers that turn a string into a
//! typed value or a [`ParseReason`] naming the field.
//!
//! Records are deserialised (serde) into row structs of borrowed `&str` fields, found by
//! column name; each field is then parsed here, so that a bad value is reported with its field
//! name, the value and what was expected rather than as a generic deserialisation message.

use std::path::Path;

use chrono::NaiveDate;
use csv::{ReaderBuilder, StringRecord, Trim};
use serde::Deserialize;

use crate::error::{DataError, ParseReason};

/// One CSV input: its name for error messages and its records.
pub(super) struct CsvInput<'a> {
    source_name: &'a str,
    reader: csv::Reader<&'a [u8]>,
    text: &'a [u8],
    /// Byte offsets of the line breaks, to number lines ourselves: the reader positions a
    /// record at the start of the blank lines it skipped before it, not at the record.
    newlines: Vec<usize>,
}

/// A data record and the 1-based line it starts on.
pub(super) struct Line {
    pub no: usize,
    pub record: StringRecord,
}

impl<'a> CsvInput<'a> {
    /// A reader over `text`. Fields are trimmed, records may have any number of fields (the
    /// loaders check the count themselves, to name it in the error), blank lines are skipped and
    /// a leading byte-order mark is ignored.
    pub fn new(text: &'a str, source_name: &'a str) -> Self {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let reader = ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(Trim::All)
            .from_reader(text.as_bytes());
        let newlines = text.match_indices('\n').map(|(i, _)| i).collect();
        Self {
            source_name,
            reader,
            text: text.as_bytes(),
            newlines,
        }
    }

    /// The 1-based line of the record the reader positioned at `byte` (skipping the line
    /// breaks of blank lines before it).
    fn line_at(&self, byte: u64) -> usize {
        let mut byte = usize::try_from(byte).unwrap_or(usize::MAX);
        while matches!(self.text.get(byte), Some(b'\n' | b'\r')) {
            byte += 1;
        }
        self.newlines.partition_point(|&n| n < byte) + 1
    }

    /// The error for a line of this input.
    pub fn err(&self, line: usize, reason: ParseReason) -> DataError {
        err(self.source_name, line, reason)
    }

    /// The next non-blank record, or `None` at the end.
    pub fn next_line(&mut self) -> Result<Option<Line>, DataError> {
        let mut record = StringRecord::new();
        loop {
            match self.reader.read_record(&mut record) {
                Ok(false) => return Ok(None),
                Ok(true) => {}
                Err(e) => {
                    let line = e.position().map_or(0, |p| self.line_at(p.byte()));
                    return Err(self.err(line, ParseReason::Malformed(e.to_string())));
                }
            }
            // A line of spaces is blank too (the reader only skips empty lines).
            if record.iter().all(str::is_empty) {
                continue;
            }
            let no = record.position().map_or(0, |p| self.line_at(p.byte()));
            return Ok(Some(Line { no, record }));
        }
    }

    /// The header: the first non-blank record; [`DataError::Empty`] if there is none.
    pub fn header(&mut self) -> Result<Line, DataError> {
        self.next_line()?.ok_or_else(|| DataError::Empty {
            source_name: self.source_name.into(),
        })
    }

    /// Deserialises a record into a row struct, mapping fields by the header's column names
    /// (or into a tuple by position when there is no header).
    pub fn row<'r, T: Deserialize<'r>>(
        &self,
        line: &'r Line,
        header: Option<&'r StringRecord>,
    ) -> Result<T, DataError> {
        line.record.deserialize(header).map_err(|e| {
            let what = match e.kind() {
                csv::ErrorKind::Deserialize { err, .. } => {
                    let column = match (err.field(), header) {
                        (Some(i), Some(h)) => h
                            .get(i as usize)
                            .map(|name| format!(" in column `{name}`"))
                            .unwrap_or_default(),
                        (Some(i), None) => format!(" in field {}", i + 1),
                        _ => String::new(),
                    };
                    format!("{}{column}", err.kind())
                }
                _ => e.to_string(),
            };
            self.err(line.no, ParseReason::Malformed(what))
        })
    }
}

/// Index of a required column in a header, or [`ParseReason::MissingColumn`].
pub(super) fn column(header: &StringRecord, name: &str) -> Result<usize, ParseReason> {
    header
        .iter()
        .position(|h| h == name)
        .ok_or_else(|| ParseReason::MissingColumn(name.into()))
}

/// Checks that a record has exactly the header's number of fields.
pub(super) fn field_count(record: &StringRecord, expected: usize) -> Result<(), ParseReason> {
    if record.len() == expected {
        Ok(())
    } else {
        Err(ParseReason::FieldCount {
            expected,
            found: record.len(),
        })
    }
}

pub(super) fn err(source_name: &str, line: usize, reason: ParseReason) -> DataError {
    DataError::Parse {
        source_name: source_name.into(),
        line,
        reason,
    }
}

/// Reads a whole file, naming it on failure.
pub(super) fn read(path: &Path) -> Result<String, DataError> {
    std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

pub(super) fn parse_date(s: &str) -> Result<NaiveDate, ParseReason> {
    NaiveDate::parse_from_str(s.trim(), "%Y-%m-%d").map_err(|_| ParseReason::BadValue {
        field: "date",
        value: s.trim().into(),
        expected: "an ISO date yyyy-mm-dd",
    })
}

pub(super) fn parse_hour(s: &str) -> Result<u8, ParseReason> {
    match s.trim().parse::<u8>() {
        Ok(h) if h <= 23 => Ok(h),
        _ => Err(ParseReason::BadValue {
            field: "hour",
            value: s.trim().into(),
            expected: "an integer 0..=23",
        }),
    }
}

pub(super) fn parse_count(s: &str) -> Result<u32, ParseReason> {
    s.trim().parse::<u32>().map_err(|_| ParseReason::BadValue {
        field: "passengers",
        value: s.trim().into(),
        expected: "a non-negative integer count",
    })
}

pub(super) fn parse_temp(s: &str, field: &'static str) -> Result<f64, ParseReason> {
    match s.trim().parse::<f64>() {
        Ok(t) if t.is_finite() && (-60.0..=60.0).contains(&t) => Ok(t),
        _ => Err(ParseReason::BadValue {
            field,
            value: s.trim().into(),
            expected: "a temperature in °C between -60 and 60",
        }),
    }
}

pub(super) fn parse_wind(s: &str, field: &'static str) -> Result<u8, ParseReason> {
    match s.trim().parse::<u8>() {
        Ok(f) if f <= 17 => Ok(f),
        _ => Err(ParseReason::BadValue {
            field,
            value: s.trim().into(),
            expected: "a wind force 0..=17 (Beaufort)",
        }),
    }
}
