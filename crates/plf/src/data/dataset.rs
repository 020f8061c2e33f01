//! One line's [`Dataset`]: boardings with the weather and calendar that cover every boarding
//! date, assembled from parts or loaded from a data directory laid out like the shared folder.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Boardings, Calendar, WeatherTable};
use crate::error::DataError;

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
