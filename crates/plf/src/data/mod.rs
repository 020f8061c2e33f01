//! Passenger, weather and calendar data: typed records and their loaders.
//!
//! Three inputs make a [`Dataset`] for one bus line:
//! - hourly boardings ([`Boardings`], `boardings.rs`), either the CSV `date,hour,passengers` of
//!   the shared data folder or the competition's original text form `yyyymmddhh,count` (no
//!   header);
//! - daily weather ([`WeatherTable`], `weather.rs`: `weather_guangdong_2014.csv`; the English
//!   columns are read and mapped through the fixed code table of [`WeatherCondition`]);
//! - the holiday calendar ([`Calendar`], `calendar.rs`: `calendar_2014.csv`);
//!
//! and `dataset.rs` assembles them and loads a data directory. The CSV files are read with the
//! `csv` crate (quoted fields may hold commas) into serde row structs; `csv_input.rs` holds
//! the reading and field parsing the three loaders share.
//!
//! Policy for imperfect input (nothing is silently guessed):
//! - malformed lines, duplicate keys and unknown weather words are errors naming the source,
//!   the 1-based line, the field and the reason ([`DataError::Parse`](crate::DataError));
//! - hours with no row are *not* filled in: the cleaning step ([`crate::clean`]) drops days
//!   with missing service hours and reports them;
//! - a boarding date without weather or without a calendar row is an error when the dataset
//!   is assembled ([`Dataset::new`]);
//! - weather and calendar rows for dates without boardings are kept (they are harmless and let
//!   a predictor answer for future dates).

mod boardings;
mod calendar;
mod csv_input;
mod dataset;
mod weather;

pub use boardings::{Boardings, HourlyCount};
pub use calendar::{Calendar, DayType};
pub use dataset::Dataset;
pub use weather::{DailyWeather, WeatherCondition, WeatherTable};
