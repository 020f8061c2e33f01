//! Observations that come back to the cloud: hourly boardings per line (idempotent on
//! (line, date, hour): a re-sent row replaces, never doubles), daily weather records (one per
//! date, JSON text the caller validated) and the loads buses measured (per bus and hour).
//! A batch is one transaction: it is stored whole or not at all.

use serde::{Deserialize, Serialize};

use crate::{Store, StoreError};

/// One hour of boardings on a line.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BoardingObservation {
    pub line: u32,
    /// Local date, `YYYY-MM-DD`.
    pub date: String,
    /// Hour of day, 0..=23 (the row covers hour:00..hour:59).
    pub hour: u8,
    /// Boardings (card swipes) on the whole line in that hour.
    pub passengers: u32,
}

/// The weather record of one date: `weather` is JSON text (the caller's format).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WeatherObservation {
    /// `YYYY-MM-DD`.
    pub date: String,
    pub weather: String,
}

/// What a batch did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct IngestCounts {
    /// Rows new to the store.
    pub inserted: u64,
    /// Rows that replaced a stored row with another value.
    pub replaced: u64,
    /// Rows identical to the stored row (a re-send).
    pub unchanged: u64,
}

/// A load a bus measured in an hour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BusLoad {
    pub bus_id: String,
    /// Local date and hour the load was measured in.
    pub date: String,
    pub hour: u8,
    /// `poll` or `trip`.
    pub source: String,
    pub route_id: String,
    /// PLF fraction in [0, 1].
    pub observed_plf: f64,
    pub received_at_ms: i64,
}

impl Store {
    /// Stores a batch of boardings in one transaction (each row replaces the stored row of
    /// its (line, date, hour)).
    pub async fn put_boardings(
        &self,
        rows: &[BoardingObservation],
        at_ms: i64,
    ) -> Result<IngestCounts, StoreError> {
        let mut tx = self.begin_write().await?;
        let mut counts = IngestCounts::default();
        for r in rows {
            let stored: Option<(i64,)> = sqlx::query_as(
                "SELECT passengers FROM observed_boardings WHERE line = $1 AND date = $2 AND hour = $3",
            )
            .bind(i64::from(r.line))
            .bind(&r.date)
            .bind(i64::from(r.hour))
            .fetch_optional(&mut *tx)
            .await?;
            match stored {
                Some((p,)) if p == i64::from(r.passengers) => {
                    counts.unchanged += 1;
                    continue;
                }
                Some(_) => counts.replaced += 1,
                None => counts.inserted += 1,
            }
            sqlx::query(
                "INSERT INTO observed_boardings (line, date, hour, passengers, received_at_ms) \
                 VALUES ($1, $2, $3, $4, $5) ON CONFLICT (line, date, hour) DO UPDATE SET \
                 passengers = excluded.passengers, received_at_ms = excluded.received_at_ms",
            )
            .bind(i64::from(r.line))
            .bind(&r.date)
            .bind(i64::from(r.hour))
            .bind(i64::from(r.passengers))
            .bind(at_ms)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(counts)
    }

    /// Every stored boardings row of `line`, in (date, hour) order.
    pub async fn boardings(&self, line: u32) -> Result<Vec<BoardingObservation>, StoreError> {
        let rows: Vec<(String, i64, i64)> = sqlx::query_as(
            "SELECT date, hour, passengers FROM observed_boardings WHERE line = $1 ORDER BY date, hour",
        )
        .bind(i64::from(line))
        .fetch_all(&self.read)
        .await?;
        rows.into_iter()
            .map(|(date, hour, passengers)| {
                Ok(BoardingObservation {
                    line,
                    date,
                    hour: u8::try_from(hour)
                        .map_err(|_| StoreError::Corrupt(format!("boardings hour {hour}")))?,
                    passengers: u32::try_from(passengers).map_err(|_| {
                        StoreError::Corrupt(format!("boardings count {passengers}"))
                    })?,
                })
            })
            .collect()
    }

    /// Number of stored boardings rows (of `line`, or of every line).
    pub async fn count_boardings(&self, line: Option<u32>) -> Result<u64, StoreError> {
        let (n,): (i64,) = match line {
            Some(l) => {
                sqlx::query_as("SELECT COUNT(*) FROM observed_boardings WHERE line = $1")
                    .bind(i64::from(l))
                    .fetch_one(&self.read)
                    .await?
            }
            None => {
                sqlx::query_as("SELECT COUNT(*) FROM observed_boardings")
                    .fetch_one(&self.read)
                    .await?
            }
        };
        Ok(n as u64)
    }

    /// Stores a batch of weather records in one transaction (a date's record replaces the
    /// stored one).
    pub async fn put_weather(
        &self,
        rows: &[WeatherObservation],
        at_ms: i64,
    ) -> Result<IngestCounts, StoreError> {
        let mut tx = self.begin_write().await?;
        let mut counts = IngestCounts::default();
        for r in rows {
            let stored: Option<(String,)> =
                sqlx::query_as("SELECT weather FROM observed_weather WHERE date = $1")
                    .bind(&r.date)
                    .fetch_optional(&mut *tx)
                    .await?;
            match stored {
                Some((w,)) if w == r.weather => {
                    counts.unchanged += 1;
                    continue;
                }
                Some(_) => counts.replaced += 1,
                None => counts.inserted += 1,
            }
            sqlx::query(
                "INSERT INTO observed_weather (date, weather, received_at_ms) VALUES ($1, $2, $3) \
                 ON CONFLICT (date) DO UPDATE SET weather = excluded.weather, \
                 received_at_ms = excluded.received_at_ms",
            )
            .bind(&r.date)
            .bind(&r.weather)
            .bind(at_ms)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(counts)
    }

    /// Every stored weather record, by date.
    pub async fn weather_records(&self) -> Result<Vec<WeatherObservation>, StoreError> {
        let rows: Vec<(String, String)> =
            sqlx::query_as("SELECT date, weather FROM observed_weather ORDER BY date")
                .fetch_all(&self.read)
                .await?;
        Ok(rows
            .into_iter()
            .map(|(date, weather)| WeatherObservation { date, weather })
            .collect())
    }

    /// Stores a bus's measured load (replacing its earlier report of the same hour and source).
    pub async fn put_bus_load(&self, load: &BusLoad) -> Result<(), StoreError> {
        let mut tx = self.begin_write().await?;
        sqlx::query(
            "INSERT INTO bus_loads (bus_id, date, hour, source, route_id, observed_plf, received_at_ms) \
             VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (bus_id, date, hour, source) DO UPDATE SET \
             route_id = excluded.route_id, observed_plf = excluded.observed_plf, \
             received_at_ms = excluded.received_at_ms",
        )
        .bind(&load.bus_id)
        .bind(&load.date)
        .bind(i64::from(load.hour))
        .bind(&load.source)
        .bind(&load.route_id)
        .bind(load.observed_plf)
        .bind(load.received_at_ms)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Number of stored bus loads.
    pub async fn count_bus_loads(&self) -> Result<u64, StoreError> {
        let (n,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM bus_loads")
            .fetch_one(&self.read)
            .await?;
        Ok(n as u64)
    }

    /// The stored bus loads (of one bus, or all), oldest first, at most `limit`.
    pub async fn bus_loads(
        &self,
        bus_id: Option<&str>,
        limit: u32,
    ) -> Result<Vec<BusLoad>, StoreError> {
        type Row = (String, String, i64, String, String, f64, i64);
        let rows: Vec<Row> =
            match bus_id {
                Some(b) => sqlx::query_as(
                    "SELECT bus_id, date, hour, source, route_id, observed_plf, received_at_ms \
                     FROM bus_loads WHERE bus_id = $1 ORDER BY date, hour, source LIMIT $2",
                )
                .bind(b)
                .bind(i64::from(limit))
                .fetch_all(&self.read)
                .await?,
                None => sqlx::query_as(
                    "SELECT bus_id, date, hour, source, route_id, observed_plf, received_at_ms \
                     FROM bus_loads ORDER BY date, hour, bus_id, source LIMIT $1",
                )
                .bind(i64::from(limit))
                .fetch_all(&self.read)
                .await?,
            };
        rows.into_iter()
            .map(
                |(bus_id, date, hour, source, route_id, observed_plf, received_at_ms)| {
                    Ok(BusLoad {
                        bus_id,
                        date,
                        hour: u8::try_from(hour)
                            .map_err(|_| StoreError::Corrupt(format!("bus load hour {hour}")))?,
                        source,
                        route_id,
                        observed_plf,
                        received_at_ms,
                    })
                },
            )
            .collect()
    }
}
