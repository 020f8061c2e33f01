//! Daily weather: the fixed code table of weather words ([`WeatherCondition`]), one day's
//! weather ([`DailyWeather`]) and the table of days read from `weather_guangdong_2014.csv`
//! ([`WeatherTable`]).

use std::collections::BTreeMap;
use std::path::Path;

use chrono::NaiveDate;
use serde::{Deserialize, Serialize};

use super::csv_input::{column, field_count, parse_date, parse_temp, parse_wind, read, CsvInput};
use crate::error::{DataError, ParseReason};

/// The columns the weather CSV must have (in any order, among others).
const REQUIRED_COLUMNS: [&str; 7] = [
    "date",
    "weather_day_en",
    "weather_night_en",
    "temp_high_c",
    "temp_low_c",
    "wind_force_max_day",
    "wind_force_max_night",
];

/// The columns read from one weather row, still as text.
#[derive(Deserialize)]
struct CsvRow<'a> {
    date: &'a str,
    weather_day_en: &'a str,
    weather_night_en: &'a str,
    temp_high_c: &'a str,
    temp_low_c: &'a str,
    wind_force_max_day: &'a str,
    wind_force_max_night: &'a str,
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
    /// `wind_force_max_night`. Other columns (the Chinese originals) are ignored. Fields that
    /// hold a comma must be quoted, as CSV requires.
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, DataError> {
        let mut input = CsvInput::new(text, source_name);
        let header = input.header()?;
        for name in REQUIRED_COLUMNS {
            column(&header.record, name).map_err(|r| input.err(header.no, r))?;
        }
        let mut out = Self::default();
        let mut first_line: BTreeMap<NaiveDate, usize> = BTreeMap::new();
        while let Some(line) = input.next_line()? {
            let e = |r| input.err(line.no, r);
            field_count(&line.record, header.record.len()).map_err(e)?;
            let row: CsvRow = input.row(&line, Some(&header.record))?;
            let date = parse_date(row.date).map_err(e)?;
            let weather = |s: &str| {
                WeatherCondition::from_english(s)
                    .ok_or_else(|| e(ParseReason::UnknownWeather(s.trim().into())))
            };
            let weather_day = weather(row.weather_day_en)?;
            let weather_night = weather(row.weather_night_en)?;
            let temp_high_c = parse_temp(row.temp_high_c, "temp_high_c").map_err(e)?;
            let temp_low_c = parse_temp(row.temp_low_c, "temp_low_c").map_err(e)?;
            if temp_low_c > temp_high_c {
                return Err(e(ParseReason::Inconsistent(format!(
                    "temp_low_c {temp_low_c} is above temp_high_c {temp_high_c}"
                ))));
            }
            let wind_force_day =
                parse_wind(row.wind_force_max_day, "wind_force_max_day").map_err(e)?;
            let wind_force_night =
                parse_wind(row.wind_force_max_night, "wind_force_max_night").map_err(e)?;
            if let Some(&first) = first_line.get(&date) {
                return Err(e(ParseReason::Duplicate {
                    key: format!("date {date}"),
                    first_line: first,
                }));
            }
            first_line.insert(date, line.no);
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
