//! Passenger, weather and calendar data: typed records and their loaders.
//!
//! Three inputs make a [`Dataset`] for one bus line:
//! - hourly boardings, either the CSV `date,hour,passengers` of the shared data folder or the
//!   competition's original text form `yyyymmddhh,count` (no header);
//! - daily weather (`weather_guangdong_2014.csv`; the English columns are read and mapped through
//!   the fixed code table of [`WeatherCondition`]);
//! - the holiday calendar (`calendar_2014.csv`).
//!
//! Policy for imperfect input (nothing is silently guessed):
//! - malformed lines, duplicate keys and unknown weather words are errors naming line and reason;
//! - hours with no row are *not* filled in: the cleaning step ([`crate::clean`]) drops days
//!   with missing service hours and reports them;
//! - a boarding date without weather or without a calendar row is an error when the dataset
//!   is assembled ([`Dataset::new`]);
//! - weather and calendar rows for dates without boardings are kept (they are harmless and let
//!   a predictor answer for future dates).

use std::collections::BTreeMap;
use std::path::Path;

use chrono::{Datelike, NaiveDate};
use serde::{Deserialize, Serialize};

use crate::error::{DataError, ParseReason};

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

    /// Parses the CSV form `date,hour,passengers` (header required, ISO dates).
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut lines = Lines::new(text, source_name)?;
        let header = lines.header();
        let expected = "date,hour,passengers";
        if header.trim() != expected {
            return Err(lines.err(
                1,
                ParseReason::BadHeader {
                    expected: expected.into(),
                    found: header.trim().into(),
                },
            ));
        }
        let mut out = Self::new();
        let mut first_line: BTreeMap<(NaiveDate, u8), usize> = BTreeMap::new();
        for (no, line) in lines.by_ref() {
            let f = fields(line, 3).map_err(|r| err(source_name, no, r))?;
            let date = parse_date(f[0]).map_err(|r| err(source_name, no, r))?;
            let hour = parse_hour(f[1]).map_err(|r| err(source_name, no, r))?;
            let passengers = parse_count(f[2]).map_err(|r| err(source_name, no, r))?;
            out.insert_unique(date, hour, passengers, no, &mut first_line, source_name)?;
        }
        Ok(out)
    }

    /// Parses the competition's text form: one `yyyymmddhh,count` per line, no header.
    pub fn from_competition_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut out = Self::new();
        let mut first_line = BTreeMap::new();
        for (i, raw) in text.lines().enumerate() {
            let no = i + 1;
            let line = raw.trim_start_matches('\u{feff}').trim();
            if line.is_empty() {
                continue;
            }
            let f = fields(line, 2).map_err(|r| err(source_name, no, r))?;
            let stamp = f[0];
            let bad_stamp = || ParseReason::BadValue {
                field: "time stamp",
                value: stamp.into(),
                expected: "yyyymmddhh (10 digits)",
            };
            if stamp.len() != 10 || !stamp.bytes().all(|b| b.is_ascii_digit()) {
                return Err(err(source_name, no, bad_stamp()));
            }
            let date = NaiveDate::parse_from_str(&stamp[..8], "%Y%m%d")
                .map_err(|_| err(source_name, no, bad_stamp()))?;
            let hour = parse_hour(&stamp[8..]).map_err(|r| err(source_name, no, r))?;
            let passengers = parse_count(f[1]).map_err(|r| err(source_name, no, r))?;
            out.insert_unique(date, hour, passengers, no, &mut first_line, source_name)?;
        }
        Ok(out)
    }

    /// Parses either form: the CSV form when the first line is its header, else the competition form.
    pub fn from_str_auto(text: &str, source_name: &str) -> Result<Self, DataError> {
        let first = text
            .lines()
            .next()
            .unwrap_or("")
            .trim_start_matches('\u{feff}')
            .trim();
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

/// Weather condition words of the source, with a fixed ordinal code (the feature value).
///
/// The code orders conditions by how much they deter travel: dry conditions first, then
/// showers, then rain by increasing intensity. Codes are fixed; a new word is an error, not a guess.
///
/// | code | word |
/// |---|---|
/// | 0 | sunny |
/// | 1 | cloudy |
/// | 2 | overcast |
/// | 3 | haze |
/// | 4 | shower |
/// | 5 | thundershower |
/// | 6 | light rain |
/// | 7 | light to moderate rain |
/// | 8 | moderate rain |
/// | 9 | moderate to heavy rain |
/// | 10 | heavy rain |
/// | 11 | heavy rain to rainstorm |
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeatherCondition {
    Sunny,
    Cloudy,
    Overcast,
    Haze,
    Shower,
    Thundershower,
    LightRain,
    LightToModerateRain,
    ModerateRain,
    ModerateToHeavyRain,
    HeavyRain,
    HeavyRainToRainstorm,
}

impl WeatherCondition {
    /// All conditions in code order.
    pub const ALL: [WeatherCondition; 12] = [
        Self::Sunny,
        Self::Cloudy,
        Self::Overcast,
        Self::Haze,
        Self::Shower,
        Self::Thundershower,
        Self::LightRain,
        Self::LightToModerateRain,
        Self::ModerateRain,
        Self::ModerateToHeavyRain,
        Self::HeavyRain,
        Self::HeavyRainToRainstorm,
    ];

    /// The English word used in the weather CSV.
    pub fn english(self) -> &'static str {
        match self {
            Self::Sunny => "sunny",
            Self::Cloudy => "cloudy",
            Self::Overcast => "overcast",
            Self::Haze => "haze",
            Self::Shower => "shower",
            Self::Thundershower => "thundershower",
            Self::LightRain => "light rain",
            Self::LightToModerateRain => "light to moderate rain",
            Self::ModerateRain => "moderate rain",
            Self::ModerateToHeavyRain => "moderate to heavy rain",
            Self::HeavyRain => "heavy rain",
            Self::HeavyRainToRainstorm => "heavy rain to rainstorm",
        }
    }

    /// Parses an English word (case-insensitive, surrounding spaces ignored).
    pub fn from_english(word: &str) -> Option<Self> {
        let w = word.trim().to_ascii_lowercase();
        Self::ALL.into_iter().find(|c| c.english() == w)
    }

    /// The ordinal code 0..=11 (see the table above).
    pub fn code(self) -> u8 {
        self as u8
    }

    /// True for any form of rain or shower.
    pub fn is_wet(self) -> bool {
        self >= Self::Shower
    }

    /// The known words, comma-separated (for error messages).
    pub fn known_words() -> String {
        Self::ALL
            .iter()
            .map(|c| c.english())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The weather of one day.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DailyWeather {
    pub weather_day: WeatherCondition,
    pub weather_night: WeatherCondition,
    /// Highest temperature of the day, °C.
    pub temp_high_c: f64,
    /// Lowest temperature of the day, °C.
    pub temp_low_c: f64,
    /// Upper bound of the daytime wind-force range, Beaufort.
    pub wind_force_day: u8,
    /// Upper bound of the night wind-force range, Beaufort.
    pub wind_force_night: u8,
}

/// Daily weather keyed by date.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WeatherTable {
    by_date: BTreeMap<NaiveDate, DailyWeather>,
}

impl WeatherTable {
    /// The weather of a date.
    pub fn get(&self, date: NaiveDate) -> Option<&DailyWeather> {
        self.by_date.get(&date)
    }

    /// Inserts (or replaces) the weather of a date.
    pub fn insert(&mut self, date: NaiveDate, weather: DailyWeather) {
        self.by_date.insert(date, weather);
    }

    /// Number of days.
    pub fn len(&self) -> usize {
        self.by_date.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.by_date.is_empty()
    }

    /// All days, ascending.
    pub fn iter(&self) -> impl Iterator<Item = (NaiveDate, &DailyWeather)> {
        self.by_date.iter().map(|(d, w)| (*d, w))
    }

    /// Parses the weather CSV. Columns are found by name; required: `date`, `weather_day_en`,
    /// `weather_night_en`, `temp_high_c`, `temp_low_c`, `wind_force_max_day`,
    /// `wind_force_max_night`. Other columns (the Chinese originals) are ignored.
    /// Fields must not contain commas (true of the shared file).
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut lines = Lines::new(text, source_name)?;
        let header: Vec<&str> = lines.header().split(',').map(str::trim).collect();
        let col = |name: &str| -> Result<usize, DataError> {
            header
                .iter()
                .position(|h| *h == name)
                .ok_or_else(|| err(source_name, 1, ParseReason::MissingColumn(name.into())))
        };
        let c_date = col("date")?;
        let c_wd = col("weather_day_en")?;
        let c_wn = col("weather_night_en")?;
        let c_th = col("temp_high_c")?;
        let c_tl = col("temp_low_c")?;
        let c_fd = col("wind_force_max_day")?;
        let c_fn = col("wind_force_max_night")?;
        let n = header.len();
        let mut out = Self::default();
        let mut first_line: BTreeMap<NaiveDate, usize> = BTreeMap::new();
        for (no, line) in lines.by_ref() {
            let e = |r| err(source_name, no, r);
            let f = fields(line, n).map_err(e)?;
            let date = parse_date(f[c_date]).map_err(e)?;
            let weather = |s: &str| {
                WeatherCondition::from_english(s)
                    .ok_or_else(|| e(ParseReason::UnknownWeather(s.trim().into())))
            };
            let weather_day = weather(f[c_wd])?;
            let weather_night = weather(f[c_wn])?;
            let temp_high_c = parse_temp(f[c_th], "temp_high_c").map_err(e)?;
            let temp_low_c = parse_temp(f[c_tl], "temp_low_c").map_err(e)?;
            if temp_low_c > temp_high_c {
                return Err(e(ParseReason::Inconsistent(format!(
                    "temp_low_c {temp_low_c} is above temp_high_c {temp_high_c}"
                ))));
            }
            let wind_force_day = parse_wind(f[c_fd], "wind_force_max_day").map_err(e)?;
            let wind_force_night = parse_wind(f[c_fn], "wind_force_max_night").map_err(e)?;
            if let Some(&first) = first_line.get(&date) {
                return Err(e(ParseReason::Duplicate {
                    key: format!("date {date}"),
                    first_line: first,
                }));
            }
            first_line.insert(date, no);
            out.insert(
                date,
                DailyWeather {
                    weather_day,
                    weather_night,
                    temp_high_c,
                    temp_low_c,
                    wind_force_day,
                    wind_force_night,
                },
            );
        }
        Ok(out)
    }

    /// Reads a weather CSV file.
    pub fn load(path: &Path) -> Result<Self, DataError> {
        let text = read(path)?;
        Self::from_csv_str(&text, &path.display().to_string())
    }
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
    /// `is_workday` must agree with `day_type`.
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut lines = Lines::new(text, source_name)?;
        let header: Vec<&str> = lines.header().split(',').map(str::trim).collect();
        let col = |name: &str| -> Result<usize, DataError> {
            header
                .iter()
                .position(|h| *h == name)
                .ok_or_else(|| err(source_name, 1, ParseReason::MissingColumn(name.into())))
        };
        let c_date = col("date")?;
        let c_iso = col("iso_weekday")?;
        let c_type = col("day_type")?;
        let c_work = col("is_workday")?;
        let n = header.len();
        let mut out = Self::default();
        let mut first_line: BTreeMap<NaiveDate, usize> = BTreeMap::new();
        for (no, line) in lines.by_ref() {
            let e = |r| err(source_name, no, r);
            // The note is the last column and is free text: allow commas in it.
            let raw: Vec<&str> = line.splitn(n, ',').collect();
            if raw.len() != n {
                return Err(e(ParseReason::FieldCount {
                    expected: n,
                    found: raw.len(),
                }));
            }
            let date = parse_date(raw[c_date]).map_err(e)?;
            let iso: u32 = raw[c_iso].trim().parse().map_err(|_| {
                e(ParseReason::BadValue {
                    field: "iso_weekday",
                    value: raw[c_iso].trim().into(),
                    expected: "an integer 1 (Monday) ..= 7 (Sunday)",
                })
            })?;
            if iso != date.weekday().number_from_monday() {
                return Err(e(ParseReason::Inconsistent(format!(
                    "iso_weekday {iso} but {date} is weekday {}",
                    date.weekday().number_from_monday()
                ))));
            }
            let day_type = match raw[c_type].trim() {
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
            let is_workday = match raw[c_work].trim() {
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
                    raw[c_type].trim()
                ))));
            }
            if let Some(&first) = first_line.get(&date) {
                return Err(e(ParseReason::Duplicate {
                    key: format!("date {date}"),
                    first_line: first,
                }));
            }
            first_line.insert(date, no);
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

/// Boardings of one line with the weather and calendar that cover every boarding date.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// Bus line number.
    pub line: u32,
    /// Where the data came from (a directory, or "synthetic (seed N)").
    pub source: String,
    boardings: Boardings,
    weather: WeatherTable,
    calendar: Calendar,
}

impl Dataset {
    /// Assembles a dataset; every date with boardings must have weather and a calendar row.
    pub fn new(
        line: u32,
        source: impl Into<String>,
        boardings: Boardings,
        weather: WeatherTable,
        calendar: Calendar,
    ) -> Result<Self, DataError> {
        for date in boardings.dates() {
            if weather.get(date).is_none() {
                return Err(DataError::MissingWeather { date });
            }
            if calendar.get(date).is_none() {
                return Err(DataError::MissingCalendar { date });
            }
        }
        Ok(Self {
            line,
            source: source.into(),
            boardings,
            weather,
            calendar,
        })
    }

    /// Assembles without the coverage check (for generators that guarantee it).
    pub(crate) fn from_parts(
        line: u32,
        source: String,
        boardings: Boardings,
        weather: WeatherTable,
        calendar: Calendar,
    ) -> Self {
        Self {
            line,
            source,
            boardings,
            weather,
            calendar,
        }
    }

    /// File name of a line's boardings inside a data directory.
    pub fn boardings_file_name(line: u32) -> String {
        format!("passenger_line{line}_hourly.csv")
    }

    /// Weather file name inside a data directory.
    pub const WEATHER_FILE: &'static str = "weather_guangdong_2014.csv";
    /// Calendar file name inside a data directory.
    pub const CALENDAR_FILE: &'static str = "calendar_2014.csv";

    /// Loads a data directory laid out like the shared data folder:
    /// `passenger_line{N}_hourly.csv`, `weather_guangdong_2014.csv`, `calendar_2014.csv`.
    pub fn load_dir(dir: &Path, line: u32) -> Result<Self, DataError> {
        let boardings = Boardings::load(&dir.join(Self::boardings_file_name(line)))?;
        let weather = WeatherTable::load(&dir.join(Self::WEATHER_FILE))?;
        let calendar = Calendar::load(&dir.join(Self::CALENDAR_FILE))?;
        Self::new(
            line,
            dir.display().to_string(),
            boardings,
            weather,
            calendar,
        )
    }

    /// The hourly boardings.
    pub fn boardings(&self) -> &Boardings {
        &self.boardings
    }

    /// The daily weather.
    pub fn weather(&self) -> &WeatherTable {
        &self.weather
    }

    /// The calendar.
    pub fn calendar(&self) -> &Calendar {
        &self.calendar
    }
}

// ---------------------------------------------------------------------------------------------
// Parsing helpers.

/// Non-empty lines after the header, numbered from 1 (header = line 1).
struct Lines<'a> {
    source_name: String,
    header: &'a str,
    rest: std::iter::Enumerate<std::str::Lines<'a>>,
}

impl<'a> Lines<'a> {
    fn new(text: &'a str, source_name: &str) -> Result<Self, DataError> {
        let mut it = text.lines().enumerate();
        let header = loop {
            match it.next() {
                None => {
                    return Err(DataError::Empty {
                        source_name: source_name.into(),
                    })
                }
                Some((_, l)) if l.trim().is_empty() => continue,
                Some((_, l)) => break l.trim_start_matches('\u{feff}').trim_end_matches('\r'),
            }
        };
        Ok(Self {
            source_name: source_name.into(),
            header,
            rest: it,
        })
    }

    fn header(&self) -> &'a str {
        self.header
    }

    fn err(&self, line: usize, reason: ParseReason) -> DataError {
        err(&self.source_name, line, reason)
    }
}

impl<'a> Iterator for Lines<'a> {
    type Item = (usize, &'a str);
    fn next(&mut self) -> Option<Self::Item> {
        for (i, l) in self.rest.by_ref() {
            let l = l.trim_end_matches('\r');
            if !l.trim().is_empty() {
                return Some((i + 1, l));
            }
        }
        None
    }
}

fn err(source_name: &str, line: usize, reason: ParseReason) -> DataError {
    DataError::Parse {
        source_name: source_name.into(),
        line,
        reason,
    }
}

fn read(path: &Path) -> Result<String, DataError> {
    std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn fields(line: &str, expected: usize) -> Result<Vec<&str>, ParseReason> {
    let f: Vec<&str> = line.split(',').map(str::trim).collect();
    if f.len() != expected {
        return Err(ParseReason::FieldCount {
            expected,
            found: f.len(),
        });
    }
    Ok(f)
}

fn parse_date(s: &str) -> Result<NaiveDate, ParseReason> {
    NaiveDate::parse_from_str(s.trim(), "%Y-%m-%d").map_err(|_| ParseReason::BadValue {
        field: "date",
        value: s.trim().into(),
        expected: "an ISO date yyyy-mm-dd",
    })
}

fn parse_hour(s: &str) -> Result<u8, ParseReason> {
    match s.trim().parse::<u8>() {
        Ok(h) if h <= 23 => Ok(h),
        _ => Err(ParseReason::BadValue {
            field: "hour",
            value: s.trim().into(),
            expected: "an integer 0..=23",
        }),
    }
}

fn parse_count(s: &str) -> Result<u32, ParseReason> {
    s.trim().parse::<u32>().map_err(|_| ParseReason::BadValue {
        field: "passengers",
        value: s.trim().into(),
        expected: "a non-negative integer count",
    })
}

fn parse_temp(s: &str, field: &'static str) -> Result<f64, ParseReason> {
    match s.trim().parse::<f64>() {
        Ok(t) if t.is_finite() && (-60.0..=60.0).contains(&t) => Ok(t),
        _ => Err(ParseReason::BadValue {
            field,
            value: s.trim().into(),
            expected: "a temperature in °C between -60 and 60",
        }),
    }
}

fn parse_wind(s: &str, field: &'static str) -> Result<u8, ParseReason> {
    match s.trim().parse::<u8>() {
        Ok(f) if f <= 17 => Ok(f),
        _ => Err(ParseReason::BadValue {
            field,
            value: s.trim().into(),
            expected: "a wind force 0..=17 (Beaufort)",
        }),
    }
}
