//! Ingest of what an operator and the buses observe: `POST /v1/observations/boardings`
//! (hourly boardings per line, JSON or CSV, one or many rows, idempotent on (line, date,
//! hour)), `POST /v1/observations/weather` (the daily weather record or forecast the features
//! need), the loads buses report (`observed_plf` of a plan request or a trip report, stored
//! per bus and hour), and `GET /v1/observations` (what is stored).
//!
//! A batch is checked whole before anything is stored: when any row is bad the answer is 422
//! with every bad row (its 1-based number and field) and the reason, and nothing is stored;
//! otherwise every row is stored in one transaction. A row is bad when its line is not the
//! service's, a number is negative or out of range, its date is in the future (boardings are
//! counted after the hour ends; weather may be a forecast up to [`FORECAST_HORIZON_DAYS`]
//! ahead), its count is far above the line's history ([`MAX_COUNT_FACTOR`] × the highest
//! hourly count known), or it repeats an earlier row's key.

use std::collections::BTreeMap;
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use chrono::{NaiveDate, NaiveDateTime, Timelike};
use ems_api::{
    BoardingRow, ErrorDetail, ObservationAck, ObservationCounts, ObservationRejection, RejectedRow,
    WeatherRow,
};

use crate::error::{echo, ApiError};
use crate::server::AppState;

/// A count above this multiple of the line's highest known hourly count is rejected.
pub const MAX_COUNT_FACTOR: f64 = 3.0;

/// How far ahead a weather forecast may be posted, days.
pub const FORECAST_HORIZON_DAYS: i64 = 7;

/// Most bad rows listed in a rejection.
const MAX_LISTED: usize = 1000;

/// Days of slack on "today" for clients in other time zones than the service.
const CLOCK_SLACK_DAYS: i64 = 1;

fn today() -> NaiveDate {
    chrono::DateTime::<chrono::Utc>::from_timestamp_millis(ems_store::now_ms())
        .unwrap_or_default()
        .date_naive()
}

fn rejection(what: &str, rejected: Vec<RejectedRow>) -> Response {
    let n = rejected.len();
    let body = ObservationRejection {
        error: ErrorDetail {
            code: "rejected_rows".into(),
            message: format!(
                "{n} bad {what} row{}: the batch was rejected whole, nothing was stored",
                if n == 1 { "" } else { "s" }
            ),
            field: Some("rows".into()),
        },
        accepted: false,
        rejected: rejected.into_iter().take(MAX_LISTED).collect(),
    };
    (StatusCode::UNPROCESSABLE_ENTITY, Json(body)).into_response()
}

fn ack(rows: usize, c: ems_store::IngestCounts) -> Response {
    Json(ObservationAck {
        accepted: true,
        rows: rows as u64,
        inserted: c.inserted,
        replaced: c.replaced,
        unchanged: c.unchanged,
    })
    .into_response()
}

fn media(headers: &HeaderMap) -> Option<String> {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<mime::Mime>().ok())
        .map(|m| m.essence_str().to_owned())
}

fn unsupported() -> ApiError {
    ApiError::bad_body(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "unsupported_media_type",
        "expected `Content-Type: application/json` or `text/csv`",
        None,
    )
}

/// JSON: `{"rows": [...]}`, a bare array, or one object.
fn json_rows<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<Vec<T>, ApiError> {
    let value: serde_json::Value = crate::error::parse_json(body)?;
    let list = match value {
        serde_json::Value::Array(a) => a,
        serde_json::Value::Object(mut o) if o.contains_key("rows") => match o.remove("rows") {
            Some(serde_json::Value::Array(a)) => a,
            _ => return Err(ApiError::invalid("rows", "`rows` must be an array")),
        },
        other @ serde_json::Value::Object(_) => vec![other],
        _ => {
            return Err(ApiError::invalid(
                "body",
                "expected a row object, an array of rows or {\"rows\": [...]}",
            ))
        }
    };
    list.into_iter()
        .enumerate()
        .map(|(i, v)| {
            serde_path_to_error::deserialize(v).map_err(|e| {
                let path = e.path().to_string();
                ApiError::invalid(
                    &format!("rows[{i}].{path}"),
                    crate::error::clip_quoted(&format!("row {}: {}", i + 1, e.inner())),
                )
            })
        })
        .collect()
}

/// CSV `line,date,hour,passengers` (or `date,hour,passengers`: the service's line), header
/// required; rows numbered by line (the header is line 1).
fn csv_boardings(text: &str, line: u32) -> Result<Vec<(u64, BoardingRow)>, Vec<RejectedRow>> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .map(|(_, h)| {
            h.trim_start_matches('\u{feff}')
                .split(',')
                .map(|c| c.trim().to_owned())
                .collect()
        })
        .unwrap_or_default();
    let with_line = match header.iter().map(String::as_str).collect::<Vec<_>>()[..] {
        ["line", "date", "hour", "passengers"] => true,
        ["date", "hour", "passengers"] => false,
        _ => {
            return Err(vec![RejectedRow {
                row: 1,
                field: "header".into(),
                reason: format!(
                    "header `{}`: expected line,date,hour,passengers or date,hour,passengers",
                    echo(&header.join(","))
                ),
            }])
        }
    };
    let (mut out, mut bad) = (Vec::new(), Vec::new());
    for (i, l) in lines {
        let no = i as u64 + 1;
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let want = if with_line { 4 } else { 3 };
        if f.len() != want {
            bad.push(RejectedRow {
                row: no,
                field: "row".into(),
                reason: format!("{} fields, expected {want}", f.len()),
            });
            continue;
        }
        let (line_text, rest) = if with_line {
            (f[0].to_owned(), &f[1..])
        } else {
            (line.to_string(), &f[..])
        };
        let mut number = |field: &str, text: &str| match text.parse::<i64>() {
            Ok(n) => Some(n),
            Err(_) => {
                bad.push(RejectedRow {
                    row: no,
                    field: field.into(),
                    reason: format!("`{}` is not a whole number", echo(text)),
                });
                None
            }
        };
        let (Some(l), Some(h), Some(p)) = (
            number("line", &line_text),
            number("hour", rest[1]),
            number("passengers", rest[2]),
        ) else {
            continue;
        };
        out.push((
            no,
            BoardingRow {
                line: l,
                date: rest[0].to_owned(),
                hour: h,
                passengers: p,
            },
        ));
    }
    if bad.is_empty() {
        Ok(out)
    } else {
        Err(bad)
    }
}

/// Checks boardings rows against the service's line, the clock and the line's history.
fn check_boardings(
    rows: &[(u64, BoardingRow)],
    line: u32,
    highest_count: u32,
    today: NaiveDate,
) -> Result<Vec<ems_store::BoardingObservation>, Vec<RejectedRow>> {
    let (mut out, mut bad) = (Vec::new(), Vec::new());
    let mut first: BTreeMap<(NaiveDate, i64), u64> = BTreeMap::new();
    let limit = (f64::from(highest_count) * MAX_COUNT_FACTOR).ceil();
    for (no, r) in rows {
        let mut reject = |field: &str, reason: String| {
            bad.push(RejectedRow {
                row: *no,
                field: field.into(),
                reason,
            })
        };
        if r.line != i64::from(line) {
            reject(
                "line",
                format!("unknown line {}: this service serves line {line}", r.line),
            );
            continue;
        }
        let Ok(date) = NaiveDate::parse_from_str(&r.date, "%Y-%m-%d") else {
            reject(
                "date",
                format!("`{}` is not a date YYYY-MM-DD", echo(&r.date)),
            );
            continue;
        };
        if date > today + chrono::Duration::days(CLOCK_SLACK_DAYS) {
            reject(
                "date",
                format!("{date} is in the future: boardings are posted after the hour ends"),
            );
            continue;
        }
        if !(0..=23).contains(&r.hour) {
            reject("hour", format!("hour {} is not in 0..=23", r.hour));
            continue;
        }
        if r.passengers < 0 {
            reject(
                "passengers",
                format!("negative count {}: a count is >= 0", r.passengers),
            );
            continue;
        }
        if highest_count > 0 && r.passengers as f64 > limit {
            reject(
                "passengers",
                format!(
                    "{} passengers is far above the line's history (at most {MAX_COUNT_FACTOR} × its highest hourly count {highest_count} = {limit} accepted)",
                    r.passengers
                ),
            );
            continue;
        }
        if let Some(earlier) = first.insert((date, r.hour), *no) {
            reject(
                "hour",
                format!(
                    "repeats row {earlier}'s (line, date, hour): send each hour once per batch"
                ),
            );
            continue;
        }
        out.push(ems_store::BoardingObservation {
            line,
            date: date.to_string(),
            hour: r.hour as u8,
            passengers: r.passengers as u32,
        });
    }
    if bad.is_empty() {
        Ok(out)
    } else {
        Err(bad)
    }
}

/// Post hourly boardings of the service's line: JSON (`{"rows": [{"line", "date", "hour",
/// "passengers"}]}`, an array, or one row) or CSV (`Content-Type: text/csv`, header
/// `line,date,hour,passengers` or `date,hour,passengers`). Idempotent on (line, date, hour):
/// a re-sent row replaces the stored one, never doubles. Accepted whole (200, durable) or
/// rejected whole (422 with every bad row). Role: fleet or admin.
#[utoipa::path(post, path = "/v1/observations/boardings", security(("bearer" = [])),
    request_body(content = Vec<BoardingRow>, description = "Rows as JSON, or CSV text with Content-Type text/csv"),
    responses(
        (status = 200, description = "Stored whole", body = ObservationAck),
        (status = 400, description = "Malformed JSON", body = ems_api::ErrorBody),
        (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
        (status = 415, description = "Neither JSON nor CSV", body = ems_api::ErrorBody),
        (status = 422, description = "Rejected whole: every bad row with its reason", body = ObservationRejection),
        (status = 503, description = "Not ready or the store did not answer; retry", body = ems_api::ErrorBody),
    ))]
pub async fn post_boardings(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Response, ApiError> {
    let line = s.config.line;
    let rows: Vec<(u64, BoardingRow)> = match media(&headers).as_deref() {
        Some("application/json") => json_rows::<BoardingRow>(&body)?
            .into_iter()
            .enumerate()
            .map(|(i, r)| (i as u64 + 1, r))
            .collect(),
        Some("text/csv") => {
            let text = std::str::from_utf8(&body)
                .map_err(|_| ApiError::invalid("body", "CSV body is not UTF-8"))?;
            match csv_boardings(text, line) {
                Ok(r) => r,
                Err(bad) => return Ok(rejection("boardings", bad)),
            }
        }
        _ => return Err(unsupported()),
    };
    if rows.is_empty() {
        return Err(ApiError::invalid("rows", "no rows"));
    }
    let live = s.live_dataset().await.map_err(|_| ApiError::not_ready())?;
    let highest = live
        .boardings()
        .iter()
        .map(|r| r.passengers)
        .max()
        .unwrap_or(0);
    let checked = match check_boardings(&rows, line, highest, today()) {
        Ok(c) => c,
        Err(bad) => return Ok(rejection("boardings", bad)),
    };
    let counts = s
        .store
        .put_boardings(&checked, ems_store::now_ms())
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    s.refresh_live()
        .await
        .map_err(|e| ApiError::internal(format!("rebuilding the live dataset: {e:#}")))?;
    Ok(ack(checked.len(), counts))
}

fn check_weather(
    rows: &[(u64, WeatherRow)],
    today: NaiveDate,
) -> Result<Vec<ems_store::WeatherObservation>, Vec<RejectedRow>> {
    let (mut out, mut bad) = (Vec::new(), Vec::new());
    let mut first: BTreeMap<NaiveDate, u64> = BTreeMap::new();
    for (no, r) in rows {
        let mut reject = |field: &str, reason: String| {
            bad.push(RejectedRow {
                row: *no,
                field: field.into(),
                reason,
            })
        };
        let Ok(date) = NaiveDate::parse_from_str(&r.date, "%Y-%m-%d") else {
            reject(
                "date",
                format!("`{}` is not a date YYYY-MM-DD", echo(&r.date)),
            );
            continue;
        };
        let horizon = today + chrono::Duration::days(FORECAST_HORIZON_DAYS + CLOCK_SLACK_DAYS);
        if date > horizon {
            reject(
                "date",
                format!(
                    "{date} is beyond the forecast horizon ({FORECAST_HORIZON_DAYS} days ahead)"
                ),
            );
            continue;
        }
        let condition = |field: &str, text: &str| {
            plf::WeatherCondition::from_english(text).ok_or_else(|| {
                (
                    field.to_owned(),
                    format!(
                        "unknown weather `{}` (known: {})",
                        echo(text),
                        plf::WeatherCondition::known_words()
                    ),
                )
            })
        };
        let parsed = (|| {
            let day = condition("weather_day", &r.weather_day)?;
            let night = condition("weather_night", &r.weather_night)?;
            for (field, t) in [("temp_high_c", r.temp_high_c), ("temp_low_c", r.temp_low_c)] {
                if !(t.is_finite() && (-60.0..=60.0).contains(&t)) {
                    return Err((field.to_owned(), format!("{t} °C is not in [-60, 60]")));
                }
            }
            if r.temp_low_c > r.temp_high_c {
                return Err((
                    "temp_low_c".to_owned(),
                    format!(
                        "temp_low_c {} is above temp_high_c {}",
                        r.temp_low_c, r.temp_high_c
                    ),
                ));
            }
            let wind = |field: &str, w: i64| {
                u8::try_from(w)
                    .ok()
                    .filter(|w| *w <= 17)
                    .ok_or_else(|| (field.to_owned(), format!("wind force {w} is not in 0..=17")))
            };
            Ok(plf::DailyWeather {
                weather_day: day,
                weather_night: night,
                temp_high_c: r.temp_high_c,
                temp_low_c: r.temp_low_c,
                wind_force_day: wind("wind_force_day", r.wind_force_day)?,
                wind_force_night: wind("wind_force_night", r.wind_force_night)?,
            })
        })();
        let w = match parsed {
            Ok(w) => w,
            Err((field, reason)) => {
                reject(&field, reason);
                continue;
            }
        };
        if let Some(earlier) = first.insert(date, *no) {
            reject(
                "date",
                format!("repeats row {earlier}'s date: send each date once per batch"),
            );
            continue;
        }
        out.push(ems_store::WeatherObservation {
            date: date.to_string(),
            weather: serde_json::to_string(&w).unwrap_or_default(),
        });
    }
    if bad.is_empty() {
        Ok(out)
    } else {
        Err(bad)
    }
}

/// A day of the weather table as the wire row of `POST /v1/observations/weather` (what a
/// client of the service posts from a [`plf::WeatherTable`]).
pub fn weather_row(date: NaiveDate, w: &plf::DailyWeather) -> WeatherRow {
    WeatherRow {
        date: date.to_string(),
        weather_day: w.weather_day.english().into(),
        weather_night: w.weather_night.english().into(),
        temp_high_c: w.temp_high_c,
        temp_low_c: w.temp_low_c,
        wind_force_day: i64::from(w.wind_force_day),
        wind_force_night: i64::from(w.wind_force_night),
    }
}

/// Post daily weather records or forecasts: JSON rows (`date`, `weather_day`,
/// `weather_night`, `temp_high_c`, `temp_low_c`, `wind_force_day`, `wind_force_night`) or the
/// weather file's CSV (`Content-Type: text/csv`). A date's record replaces the stored one.
/// Accepted or rejected whole. Role: fleet or admin.
#[utoipa::path(post, path = "/v1/observations/weather", security(("bearer" = [])),
    request_body(content = Vec<WeatherRow>, description = "Rows as JSON, or the weather CSV with Content-Type text/csv"),
    responses(
        (status = 200, description = "Stored whole", body = ObservationAck),
        (status = 400, description = "Malformed JSON", body = ems_api::ErrorBody),
        (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody),
        (status = 415, description = "Neither JSON nor CSV", body = ems_api::ErrorBody),
        (status = 422, description = "Rejected whole: every bad row with its reason", body = ObservationRejection),
    ))]
pub async fn post_weather(
    State(s): State<Arc<AppState>>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Response, ApiError> {
    let rows: Vec<(u64, WeatherRow)> = match media(&headers).as_deref() {
        Some("application/json") => json_rows::<WeatherRow>(&body)?
            .into_iter()
            .enumerate()
            .map(|(i, r)| (i as u64 + 1, r))
            .collect(),
        Some("text/csv") => {
            let text = std::str::from_utf8(&body)
                .map_err(|_| ApiError::invalid("body", "CSV body is not UTF-8"))?;
            match plf::WeatherTable::from_csv_str(text, "body") {
                Ok(table) => table
                    .iter()
                    .enumerate()
                    .map(|(i, (d, w))| (i as u64 + 2, weather_row(d, w)))
                    .collect(),
                Err(plf::DataError::Parse { line, reason, .. }) => {
                    return Ok(rejection(
                        "weather",
                        vec![RejectedRow {
                            row: line as u64,
                            field: "row".into(),
                            reason: crate::error::clip_quoted(&reason.to_string()),
                        }],
                    ))
                }
                Err(e) => return Err(ApiError::invalid("body", e.to_string())),
            }
        }
        _ => return Err(unsupported()),
    };
    if rows.is_empty() {
        return Err(ApiError::invalid("rows", "no rows"));
    }
    let checked = match check_weather(&rows, today()) {
        Ok(c) => c,
        Err(bad) => return Ok(rejection("weather", bad)),
    };
    let counts = s
        .store
        .put_weather(&checked, ems_store::now_ms())
        .await
        .map_err(|e| ApiError::from_store(e, None))?;
    if s.predictor().is_some() {
        s.refresh_live()
            .await
            .map_err(|e| ApiError::internal(format!("rebuilding the live dataset: {e:#}")))?;
    }
    Ok(ack(checked.len(), counts))
}

/// What the store holds of observations, and the retrains since start. Role: viewer or admin.
#[utoipa::path(get, path = "/v1/observations", security(("bearer" = [])), responses(
    (status = 200, description = "Counts", body = ObservationCounts),
    (status = 401, description = "No valid bearer token", body = ems_api::ErrorBody)))]
pub async fn get_counts(
    State(s): State<Arc<AppState>>,
) -> Result<Json<ObservationCounts>, ApiError> {
    let e = |e| ApiError::from_store(e, None);
    let boardings = s
        .store
        .count_boardings(Some(s.config.line))
        .await
        .map_err(e)?;
    let weather = s.store.weather_records().await.map_err(e)?.len() as u64;
    let bus_loads = s.store.count_bus_loads().await.map_err(e)?;
    let (retrains, promoted) = crate::learning::counts(&s);
    Ok(Json(ObservationCounts {
        boardings,
        weather,
        bus_loads,
        retrains,
        promoted,
    }))
}

impl AppState {
    /// Stores a load a bus measured (best effort, off the request path: a plan never waits
    /// for it; a failure is logged).
    pub fn record_bus_load(
        &self,
        bus_id: &str,
        route_id: &str,
        at: NaiveDateTime,
        observed_plf: f64,
        source: &'static str,
    ) {
        let load = ems_store::BusLoad {
            bus_id: bus_id.to_owned(),
            date: at.date().to_string(),
            hour: at.hour() as u8,
            source: source.to_owned(),
            route_id: route_id.to_owned(),
            observed_plf,
            received_at_ms: ems_store::now_ms(),
        };
        let store = self.store.clone();
        tokio::spawn(async move {
            if let Err(e) = store.put_bus_load(&load).await {
                tracing::warn!(error = %e, bus = %load.bus_id, "storing a bus's observed load");
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(line: i64, date: &str, hour: i64, passengers: i64) -> BoardingRow {
        BoardingRow {
            line,
            date: date.into(),
            hour,
            passengers,
        }
    }

    #[test]
    fn every_bad_row_is_named_with_its_reason() {
        let today = NaiveDate::from_ymd_opt(2014, 12, 10).unwrap();
        let rows: Vec<(u64, BoardingRow)> = vec![
            row(11, "2014-12-08", 7, 4000),
            row(6, "2014-12-08", 8, 10),
            row(11, "2014-12-08", 9, -3),
            row(11, "2015-03-01", 9, 10),
            row(11, "2014-12-08", 10, 100_000),
            row(11, "2014-12-08", 7, 4100),
            row(11, "2014-13-08", 7, 1),
            row(11, "2014-12-08", 24, 1),
        ]
        .into_iter()
        .enumerate()
        .map(|(i, r)| (i as u64 + 1, r))
        .collect();
        let bad = check_boardings(&rows, 11, 5000, today).unwrap_err();
        let got: Vec<(u64, &str)> = bad.iter().map(|r| (r.row, r.field.as_str())).collect();
        assert_eq!(
            got,
            [
                (2, "line"),
                (3, "passengers"),
                (4, "date"),
                (5, "passengers"),
                (6, "hour"),
                (7, "date"),
                (8, "hour")
            ]
        );
        assert!(
            bad[0].reason.contains("unknown line 6"),
            "{}",
            bad[0].reason
        );
        assert!(bad[1].reason.contains("negative"), "{}", bad[1].reason);
        assert!(bad[2].reason.contains("future"), "{}", bad[2].reason);
        assert!(bad[3].reason.contains("history"), "{}", bad[3].reason);
        assert!(check_boardings(&rows[..1], 11, 5000, today).is_ok());
    }

    #[test]
    fn csv_rows_are_numbered_by_line() {
        let ok = csv_boardings("date,hour,passengers\n2014-12-08,7,4000\n", 11).unwrap();
        assert_eq!(ok, vec![(2, row(11, "2014-12-08", 7, 4000))]);
        let bad = csv_boardings(
            "line,date,hour,passengers\n11,2014-12-08,7,x\n11,2014-12-08\n",
            11,
        )
        .unwrap_err();
        assert_eq!(
            bad.iter()
                .map(|r| (r.row, r.field.as_str()))
                .collect::<Vec<_>>(),
            [(2, "passengers"), (3, "row")]
        );
        assert_eq!(csv_boardings("a,b\n", 11).unwrap_err()[0].field, "header");
    }
}
