//! Hourly boardings of one line ([`Boardings`]) and their two file forms: the CSV
//! `date,hour,passengers` of the shared data folder and the competition's original text
//! `yyyymmddhh,count` (no header).

use std::collections::BTreeMap;
use std::path::Path;

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use super::csv_input::{err, field_count, parse_count, parse_date, parse_hour, read, CsvInput};
use crate::error::{DataError, ParseReason};

/// The columns of the CSV form, in order.
const CSV_COLUMNS: [&str; 3] = ["date", "hour", "passengers"];

/// One row of the CSV form, fields still as text (parsed with typed errors afterwards).
#[derive(Deserialize)]
struct CsvRow<'a> {
    date: &'a str,
    hour: &'a str,
    passengers: &'a str,
}

/// One hour of boardings: the row covers `hour:00..hour:59` local time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HourlyCount {
    pub date: NaiveDate,
    /// Hour of day, 0..=23.
    pub hour: u8,
    /// Card swipes (boardings) on the whole line in that hour.
    pub passengers: u32,
}

/// Hourly boardings of one line, keyed by (date, hour), sorted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Boardings {
    counts: BTreeMap<(NaiveDate, u8), u32>,
}

impl Boardings {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    /// Inserts a count; returns the previous count for that key if there was one.
    pub fn insert(&mut self, date: NaiveDate, hour: u8, passengers: u32) -> Option<u32> {
        self.counts.insert((date, hour), passengers)
    }

    /// Removes a row; returns its count if there was one.
    pub fn remove(&mut self, date: NaiveDate, hour: u8) -> Option<u32> {
        self.counts.remove(&(date, hour))
    }

    /// The count for (date, hour), if there is a row.
    pub fn get(&self, date: NaiveDate, hour: u8) -> Option<u32> {
        self.counts.get(&(date, hour)).copied()
    }

    /// Number of (date, hour) rows.
    pub fn len(&self) -> usize {
        self.counts.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }

    /// All rows in (date, hour) order.
    pub fn iter(&self) -> impl Iterator<Item = HourlyCount> + '_ {
        self.counts
            .iter()
            .map(|(&(date, hour), &passengers)| HourlyCount {
                date,
                hour,
                passengers,
            })
    }

    /// The distinct dates with at least one row, ascending.
    pub fn dates(&self) -> Vec<NaiveDate> {
        let mut out: Vec<NaiveDate> = Vec::new();
        for &(d, _) in self.counts.keys() {
            if out.last() != Some(&d) {
                out.push(d);
            }
        }
        out
    }

    /// First and last date with a row.
    pub fn date_span(&self) -> Option<(NaiveDate, NaiveDate)> {
        let first = self.counts.keys().next()?.0;
        let last = self.counts.keys().next_back()?.0;
        Some((first, last))
    }

    /// The rows of one date, in hour order.
    pub fn day(&self, date: NaiveDate) -> impl Iterator<Item = (u8, u32)> + '_ {
        self.counts
            .range((date, 0)..=(date, u8::MAX))
            .map(|(&(_, h), &c)| (h, c))
    }

    /// Parses the CSV form `date,hour,passengers` (header required, exactly these columns in
    /// this order, ISO dates).
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut input = CsvInput::new(text, source_name);
        let header = input.header()?;
        if header.record.iter().ne(CSV_COLUMNS) {
            return Err(input.err(
                header.no,
                ParseReason::BadHeader {
                    expected: CSV_COLUMNS.join(","),
                    found: header.record.iter().collect::<Vec<_>>().join(","),
                },
            ));
        }
        let mut out = Self::new();
        let mut first_line = BTreeMap::new();
        while let Some(line) = input.next_line()? {
            let e = |r| input.err(line.no, r);
            field_count(&line.record, CSV_COLUMNS.len()).map_err(e)?;
            let row: CsvRow = input.row(&line, Some(&header.record))?;
            let date = parse_date(row.date).map_err(e)?;
            let hour = parse_hour(row.hour).map_err(e)?;
            let passengers = parse_count(row.passengers).map_err(e)?;
            out.insert_unique(
                date,
                hour,
                passengers,
                line.no,
                &mut first_line,
                source_name,
            )?;
        }
        Ok(out)
    }

    /// Parses the competition's text form: one `yyyymmddhh,count` per line, no header.
    pub fn from_competition_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut input = CsvInput::new(text, source_name);
        let mut out = Self::new();
        let mut first_line = BTreeMap::new();
        while let Some(line) = input.next_line()? {
            let e = |r| input.err(line.no, r);
            field_count(&line.record, 2).map_err(e)?;
            let (stamp, count): (&str, &str) = input.row(&line, None)?;
            let bad_stamp = || ParseReason::BadValue {
                field: "time stamp",
                value: stamp.into(),
                expected: "yyyymmddhh (10 digits)",
            };
            if stamp.len() != 10 || !stamp.bytes().all(|b| b.is_ascii_digit()) {
                return Err(e(bad_stamp()));
            }
            let date =
                NaiveDate::parse_from_str(&stamp[..8], "%Y%m%d").map_err(|_| e(bad_stamp()))?;
            let hour = parse_hour(&stamp[8..]).map_err(e)?;
            let passengers = parse_count(count).map_err(e)?;
            out.insert_unique(
                date,
                hour,
                passengers,
                line.no,
                &mut first_line,
                source_name,
            )?;
        }
        Ok(out)
    }

    /// Parses either form: the CSV form when the first non-blank line starts with `date` (its
    /// header), else the competition form.
    pub fn from_str_auto(text: &str, source_name: &str) -> Result<Self, DataError> {
        let first = text
            .lines()
            .map(|l| l.trim_start_matches('\u{feff}').trim())
            .find(|l| !l.is_empty())
            .unwrap_or("");
        if first.starts_with("date") {
            Self::from_csv_str(text, source_name)
        } else {
            Self::from_competition_str(text, source_name)
        }
    }

    /// Reads a boardings file in either form (see [`Boardings::from_str_auto`]).
    pub fn load(path: &Path) -> Result<Self, DataError> {
        let text = read(path)?;
        Self::from_str_auto(&text, &path.display().to_string())
    }

    fn insert_unique(
        &mut self,
        date: NaiveDate,
        hour: u8,
        passengers: u32,
        no: usize,
        first_line: &mut BTreeMap<(NaiveDate, u8), usize>,
        source_name: &str,
    ) -> Result<(), DataError> {
        if let Some(&first) = first_line.get(&(date, hour)) {
            return Err(err(
                source_name,
                no,
                ParseReason::Duplicate {
                    key: format!("(date {date}, hour {hour})"),
                    first_line: first,
                },
            ));
        }
        first_line.insert((date, hour), no);
        self.insert(date, hour, passengers);
        Ok(())
    }
}
