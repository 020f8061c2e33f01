//! Loaders: every error names the line and the reason; imperfect input is handled as
//! documented, never guessed.

use chrono::NaiveDate;
use plf::{
    Boardings, Calendar, DataError, Dataset, DayType, ParseReason, WeatherCondition, WeatherTable,
};

fn d(y: i32, m: u32, day: u32) -> NaiveDate {
    NaiveDate::from_ymd_opt(y, m, day).unwrap()
}

/// The (line, reason) of a parse error, or a panic naming what came instead.
fn parse_err(r: Result<impl std::fmt::Debug, DataError>) -> (usize, ParseReason, String) {
    match r {
        Err(e @ DataError::Parse { .. }) => {
            let msg = e.to_string();
            let DataError::Parse { line, reason, .. } = e else {
                unreachable!()
            };
            (line, reason, msg)
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

const WEATHER_HEADER: &str = "date,weather_day,weather_night,weather_day_en,weather_night_en,temp_high_c,temp_low_c,wind_day,wind_night,wind_force_max_day,wind_force_max_night";

#[test]
fn boardings_csv_parses_in_order() {
    let b = Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,7,4108\n2014-08-01,6,1639\n",
        "t.csv",
    )
    .unwrap();
    assert_eq!(b.len(), 2);
    assert_eq!(b.get(d(2014, 8, 1), 6), Some(1639));
    let rows: Vec<u8> = b.iter().map(|r| r.hour).collect();
    assert_eq!(rows, vec![6, 7]);
}

#[test]
fn competition_form_matches_the_csv_form() {
    let a =
        Boardings::from_competition_str("2014080106,1639\n2014080107,4108\n", "stat.txt").unwrap();
    let b = Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,6,1639\n2014-08-01,7,4108\n",
        "t.csv",
    )
    .unwrap();
    assert_eq!(a, b);
    // Auto-detection picks each form.
    assert_eq!(
        Boardings::from_str_auto("2014080106,1639\n2014080107,4108", "x").unwrap(),
        a
    );
    assert_eq!(
        Boardings::from_str_auto(
            "date,hour,passengers\n2014-08-01,6,1639\n2014-08-01,7,4108",
            "x"
        )
        .unwrap(),
        a
    );
}

#[test]
fn boardings_errors_name_line_and_reason() {
    let (line, reason, msg) = parse_err(Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,6,10\n2014-08-01,6,12\n",
        "p.csv",
    ));
    assert_eq!(line, 3);
    assert_eq!(
        reason,
        ParseReason::Duplicate {
            key: "(date 2014-08-01, hour 6)".into(),
            first_line: 2
        }
    );
    assert!(msg.starts_with("p.csv:3: duplicate"), "{msg}");

    let (line, reason, _) = parse_err(Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,24,10\n",
        "p.csv",
    ));
    assert_eq!(line, 2);
    assert!(matches!(
        reason,
        ParseReason::BadValue { field: "hour", .. }
    ));

    let (line, reason, _) = parse_err(Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,6,-3\n",
        "p.csv",
    ));
    assert_eq!(line, 2);
    assert!(matches!(
        reason,
        ParseReason::BadValue {
            field: "passengers",
            ..
        }
    ));

    let (line, reason, _) = parse_err(Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,6\n",
        "p.csv",
    ));
    assert_eq!(line, 2);
    assert_eq!(
        reason,
        ParseReason::FieldCount {
            expected: 3,
            found: 2
        }
    );

    let (line, reason, _) = parse_err(Boardings::from_csv_str(
        "date,hour,passengers\n2014-13-01,6,5\n",
        "p.csv",
    ));
    assert_eq!(line, 2);
    assert!(matches!(
        reason,
        ParseReason::BadValue { field: "date", .. }
    ));

    let (line, reason, _) = parse_err(Boardings::from_csv_str("day,hour,count\n", "p.csv"));
    assert_eq!(line, 1);
    assert!(matches!(reason, ParseReason::BadHeader { .. }));

    assert!(matches!(
        Boardings::from_csv_str("", "p.csv"),
        Err(DataError::Empty { .. })
    ));
}

#[test]
fn competition_form_errors_name_line_and_reason() {
    let (line, reason, _) = parse_err(Boardings::from_competition_str(
        "2014080106,1\n201408010,2\n",
        "s.txt",
    ));
    assert_eq!(line, 2);
    assert!(matches!(
        reason,
        ParseReason::BadValue {
            field: "time stamp",
            ..
        }
    ));
    let (line, reason, _) = parse_err(Boardings::from_competition_str(
        "2014080106,1\n2014080106,2\n",
        "s.txt",
    ));
    assert_eq!(line, 2);
    assert!(matches!(
        reason,
        ParseReason::Duplicate { first_line: 1, .. }
    ));
    let (line, reason, _) = parse_err(Boardings::from_competition_str("2014080125,1\n", "s.txt"));
    assert_eq!(line, 1);
    assert!(matches!(
        reason,
        ParseReason::BadValue { field: "hour", .. }
    ));
}

fn weather_line(date: &str, day: &str, night: &str) -> String {
    format!("{date},x,x,{day},{night},30,22,w,w,3,4")
}

#[test]
fn weather_uses_the_fixed_code_table() {
    let text = format!(
        "{WEATHER_HEADER}\n{}\n{}\n",
        weather_line("2014-08-01", "sunny", "thundershower"),
        weather_line("2014-08-02", "heavy rain to rainstorm", "Light Rain"),
    );
    let w = WeatherTable::from_csv_str(&text, "w.csv").unwrap();
    let a = w.get(d(2014, 8, 1)).unwrap();
    assert_eq!(a.weather_day, WeatherCondition::Sunny);
    assert_eq!(a.weather_night.code(), 5);
    assert_eq!(a.temp_high_c, 30.0);
    assert_eq!(a.wind_force_night, 4);
    let b = w.get(d(2014, 8, 2)).unwrap();
    assert_eq!(b.weather_day.code(), 11);
    assert_eq!(b.weather_night, WeatherCondition::LightRain);
    // Every word of the table round-trips.
    for c in WeatherCondition::ALL {
        assert_eq!(WeatherCondition::from_english(c.english()), Some(c));
    }
}

#[test]
fn unknown_weather_word_is_an_error_naming_line_and_word() {
    let text = format!(
        "{WEATHER_HEADER}\n{}\n{}\n",
        weather_line("2014-08-01", "sunny", "sunny"),
        weather_line("2014-08-02", "snow", "sunny"),
    );
    let (line, reason, msg) = parse_err(WeatherTable::from_csv_str(&text, "w.csv"));
    assert_eq!(line, 3);
    assert_eq!(reason, ParseReason::UnknownWeather("snow".into()));
    assert!(msg.contains("w.csv:3") && msg.contains("`snow`"), "{msg}");
}

#[test]
fn weather_errors_name_line_and_reason() {
    let dup = format!(
        "{WEATHER_HEADER}\n{}\n{}\n",
        weather_line("2014-08-01", "sunny", "sunny"),
        weather_line("2014-08-01", "cloudy", "sunny"),
    );
    let (line, reason, _) = parse_err(WeatherTable::from_csv_str(&dup, "w.csv"));
    assert_eq!(line, 3);
    assert!(matches!(
        reason,
        ParseReason::Duplicate { first_line: 2, .. }
    ));

    let (line, reason, _) = parse_err(WeatherTable::from_csv_str("date,weather_day_en\n", "w.csv"));
    assert_eq!(line, 1);
    assert_eq!(
        reason,
        ParseReason::MissingColumn("weather_night_en".into())
    );

    let hot = format!("{WEATHER_HEADER}\n2014-08-01,x,x,sunny,sunny,abc,22,w,w,3,3\n");
    let (line, reason, _) = parse_err(WeatherTable::from_csv_str(&hot, "w.csv"));
    assert_eq!(line, 2);
    assert!(matches!(
        reason,
        ParseReason::BadValue {
            field: "temp_high_c",
            ..
        }
    ));

    let inverted = format!("{WEATHER_HEADER}\n2014-08-01,x,x,sunny,sunny,20,25,w,w,3,3\n");
    let (_, reason, _) = parse_err(WeatherTable::from_csv_str(&inverted, "w.csv"));
    assert!(matches!(reason, ParseReason::Inconsistent(_)));
}

const CAL_HEADER: &str = "date,weekday,iso_weekday,day_type,is_workday,note";

#[test]
fn calendar_parses_and_checks_consistency() {
    let text = format!(
        "{CAL_HEADER}\n2014-09-28,Sun,7,workday,1,make-up workday (National Day)\n2014-10-01,Wed,3,holiday,0,National Day, golden week\n2014-10-12,Sun,7,weekend,0,\n"
    );
    let c = Calendar::from_csv_str(&text, "c.csv").unwrap();
    assert_eq!(c.get(d(2014, 9, 28)), Some(DayType::Workday));
    assert_eq!(c.get(d(2014, 10, 1)), Some(DayType::Holiday));
    assert_eq!(c.get(d(2014, 10, 12)), Some(DayType::Weekend));

    let wrong_weekday = format!("{CAL_HEADER}\n2014-09-28,Sun,6,workday,1,\n");
    let (line, reason, _) = parse_err(Calendar::from_csv_str(&wrong_weekday, "c.csv"));
    assert_eq!(line, 2);
    assert!(matches!(reason, ParseReason::Inconsistent(_)));

    let contradiction = format!("{CAL_HEADER}\n2014-10-01,Wed,3,holiday,1,\n");
    let (_, reason, _) = parse_err(Calendar::from_csv_str(&contradiction, "c.csv"));
    assert!(matches!(reason, ParseReason::Inconsistent(_)));

    let bad_type = format!("{CAL_HEADER}\n2014-10-01,Wed,3,festival,0,\n");
    let (_, reason, _) = parse_err(Calendar::from_csv_str(&bad_type, "c.csv"));
    assert!(matches!(
        reason,
        ParseReason::BadValue {
            field: "day_type",
            ..
        }
    ));

    let dup = format!("{CAL_HEADER}\n2014-10-12,Sun,7,weekend,0,\n2014-10-12,Sun,7,weekend,0,\n");
    let (line, reason, _) = parse_err(Calendar::from_csv_str(&dup, "c.csv"));
    assert_eq!(line, 3);
    assert!(matches!(reason, ParseReason::Duplicate { .. }));
}

#[test]
fn a_boarding_date_without_weather_or_calendar_is_an_error() {
    let b = Boardings::from_csv_str(
        "date,hour,passengers\n2014-08-01,6,10\n2014-08-02,6,12\n",
        "p.csv",
    )
    .unwrap();
    let w = WeatherTable::from_csv_str(
        &format!(
            "{WEATHER_HEADER}\n{}\n",
            weather_line("2014-08-01", "sunny", "sunny")
        ),
        "w.csv",
    )
    .unwrap();
    let c = Calendar::from_csv_str(
        &format!("{CAL_HEADER}\n2014-08-01,Fri,5,workday,1,\n2014-08-02,Sat,6,weekend,0,\n"),
        "c.csv",
    )
    .unwrap();
    let e = Dataset::new(11, "t", b.clone(), w.clone(), c).unwrap_err();
    assert!(matches!(e, DataError::MissingWeather { date } if date == d(2014, 8, 2)));
    let c1 = Calendar::from_csv_str(&format!("{CAL_HEADER}\n2014-08-01,Fri,5,workday,1,\n"), "c")
        .unwrap();
    let mut w2 = w.clone();
    w2.insert(d(2014, 8, 2), *w.get(d(2014, 8, 1)).unwrap());
    let e = Dataset::new(11, "t", b, w2, c1).unwrap_err();
    assert!(matches!(e, DataError::MissingCalendar { date } if date == d(2014, 8, 2)));
}

#[test]
fn a_missing_data_directory_is_an_io_error_naming_the_file() {
    let e = Dataset::load_dir(std::path::Path::new("/nonexistent/dir"), 11).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("passenger_line11_hourly.csv"), "{msg}");
}

#[test]
fn quoted_fields_may_hold_commas() {
    // CSV quoting: the commas inside quotes are part of the field, in any column.
    let weather = format!(
        "{WEATHER_HEADER}\n2014-08-01,\"小雨,阵雨\",x,\"light rain\",sunny,30,22,\"东北风,3-4级\",w,3,4\n"
    );
    let w = WeatherTable::from_csv_str(&weather, "w.csv").unwrap();
    let day = w.get(d(2014, 8, 1)).unwrap();
    assert_eq!(day.weather_day, WeatherCondition::LightRain);
    assert_eq!(day.wind_force_night, 4);

    let cal = format!("{CAL_HEADER}\n2014-10-01,Wed,3,holiday,0,\"National Day, golden week\"\n");
    let c = Calendar::from_csv_str(&cal, "c.csv").unwrap();
    assert_eq!(c.get(d(2014, 10, 1)), Some(DayType::Holiday));

    let b = Boardings::from_csv_str("date,hour,passengers\n\"2014-08-01\",\"7\",4108\n", "p.csv")
        .unwrap();
    assert_eq!(b.get(d(2014, 8, 1), 7), Some(4108));

    // A comma outside quotes still separates: one field too many is an error naming the line.
    let unquoted =
        format!("{WEATHER_HEADER}\n2014-08-01,小雨,阵雨,x,light rain,sunny,30,22,w,w,3,4\n");
    let (line, reason, _) = parse_err(WeatherTable::from_csv_str(&unquoted, "w.csv"));
    assert_eq!(line, 2);
    assert_eq!(
        reason,
        ParseReason::FieldCount {
            expected: 11,
            found: 12
        }
    );
}

#[test]
fn a_byte_order_mark_and_blank_lines_are_ignored() {
    let b = Boardings::from_str_auto(
        "\u{feff}date,hour,passengers\r\n\r\n2014-08-01,6,1639\r\n   \r\n2014-08-01,7,4108\r\n",
        "p.csv",
    )
    .unwrap();
    assert_eq!(b.len(), 2);
    // Line numbers still count the blank lines.
    let (line, _, _) = parse_err(Boardings::from_csv_str(
        "date,hour,passengers\n\n2014-08-01,6,1639\n\n2014-08-01,6,1\n",
        "p.csv",
    ));
    assert_eq!(line, 5);
}
