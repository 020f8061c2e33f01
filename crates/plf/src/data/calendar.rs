//! The holiday calendar: the kind of each day ([`DayType`]) read from `calendar_2014.csv`
//! ([`Calendar`]), with its weekday and workday flag checked against the date.

use std::collections::BTreeMap;
use std::path::Path;

use chrono::{Datelike, NaiveDate};
use serde::{Deserialize, Serialize};

use super::csv_input::{column, field_count, parse_date, read, CsvInput};
use crate::error::{DataError, ParseReason};

/// The columns the calendar CSV must have (in any order; `weekday` and `note` are optional).
const REQUIRED_COLUMNS: [&str; 4] = ["date", "iso_weekday", "day_type", "is_workday"];

/// The columns read from one calendar row, still as text.
#[derive(Deserialize)]
struct CsvRow<'a> {
    date: &'a str,
    iso_weekday: &'a str,
    day_type: &'a str,
    is_workday: &'a str,
}

/// Kind of day in the calendar.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DayType {
    /// A working day, including make-up working weekend days.
    Workday,
    /// An ordinary Saturday or Sunday.
    Weekend,
    /// A public holiday.
    Holiday,
}

impl DayType {
    /// True for working days.
    pub fn is_workday(self) -> bool {
        self == Self::Workday
    }
}

/// Holiday calendar keyed by date.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Calendar {
    by_date: BTreeMap<NaiveDate, DayType>,
}

impl Calendar {
    /// The day type of a date.
    pub fn get(&self, date: NaiveDate) -> Option<DayType> {
        self.by_date.get(&date).copied()
    }

    /// Inserts (or replaces) a date.
    pub fn insert(&mut self, date: NaiveDate, day_type: DayType) {
        self.by_date.insert(date, day_type);
    }

    /// Number of days.
    pub fn len(&self) -> usize {
        self.by_date.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.by_date.is_empty()
    }

    /// Parses the calendar CSV: columns `date,weekday,iso_weekday,day_type,is_workday,note`
    /// (found by name; `note` may be absent). `iso_weekday` must match the date, and
    /// `is_workday` must agree with `day_type`. The note is free text and not kept: when it is
    /// the last column it may hold unquoted commas (as the shared file's notes do).
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut input = CsvInput::new(text, source_name);
        let header = input.header()?;
        for name in REQUIRED_COLUMNS {
            column(&header.record, name).map_err(|r| input.err(header.no, r))?;
        }
        let n = header.record.len();
        let note_is_last = header.record.get(n - 1) == Some("note");
        let mut out = Self::default();
        let mut first_line: BTreeMap<NaiveDate, usize> = BTreeMap::new();
        while let Some(mut line) = input.next_line()? {
            let e = |r| input.err(line.no, r);
            if note_is_last && line.record.len() > n {
                // The extra fields are the rest of the unquoted note.
                line.record.truncate(n);
            }
            field_count(&line.record, n).map_err(e)?;
            let row: CsvRow = input.row(&line, Some(&header.record))?;
            let date = parse_date(row.date).map_err(e)?;
            let iso: u32 = row.iso_weekday.parse().map_err(|_| {
                e(ParseReason::BadValue {
                    field: "iso_weekday",
                    value: row.iso_weekday.into(),
                    expected: "an integer 1 (Monday) ..= 7 (Sunday)",
                })
            })?;
            if iso != date.weekday().number_from_monday() {
                return Err(e(ParseReason::Inconsistent(format!(
                    "iso_weekday {iso} but {date} is weekday {}",
                    date.weekday().number_from_monday()
                ))));
            }
            let day_type = match row.day_type {
                "workday" => DayType::Workday,
                "weekend" => DayType::Weekend,
                "holiday" => DayType::Holiday,
                other => {
                    return Err(e(ParseReason::BadValue {
                        field: "day_type",
                        value: other.into(),
                        expected: "workday, weekend or holiday",
                    }))
                }
            };
            let is_workday = match row.is_workday {
                "1" => true,
                "0" => false,
                other => {
                    return Err(e(ParseReason::BadValue {
                        field: "is_workday",
                        value: other.into(),
                        expected: "0 or 1",
                    }))
                }
            };
            if is_workday != day_type.is_workday() {
                return Err(e(ParseReason::Inconsistent(format!(
                    "is_workday {} contradicts day_type {}",
                    u8::from(is_workday),
                    row.day_type
                ))));
            }
            if let Some(&first) = first_line.get(&date) {
                return Err(e(ParseReason::Duplicate {
                    key: format!("date {date}"),
                    first_line: first,
                }));
            }
            first_line.insert(date, line.no);
            out.insert(date, day_type);
        }
        Ok(out)
    }

    /// Reads a calendar CSV file.
    pub fn load(path: &Path) -> Result<Self, DataError> {
        let text = read(path)?;
        Self::from_csv_str(&text, &path.display().to_string())
    }
}
