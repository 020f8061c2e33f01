//! What the fleet did: the plan log (every plan issued, appended in batches) and trip reports
//! (one per bus and trip, idempotent), and the retention prune that bounds both.

use serde::{Deserialize, Serialize};
use sqlx::any::AnyArguments;
use sqlx::Arguments;

use sqlx::AssertSqlSafe;

use crate::{Store, StoreError};

/// One issued plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanLogEntry {
    pub plan_id: String,
    pub bus_id: String,
    pub issued_at_ms: i64,
    pub route_id: String,
    pub route_version: u64,
    pub vehicle_type: String,
    pub vehicle_type_version: u64,
    pub model_version: u64,
    /// The state the bus sent: trip position (s) and fractions.
    pub position_s: f64,
    pub soc_bat: f64,
    pub soc_sc: f64,
    pub soh: f64,
    /// PLF the model predicted, and the one planned for (observed when the bus sent one).
    pub predicted_plf: f64,
    pub plf_used: f64,
    /// `predicted` or `observed`.
    pub plf_source: String,
    /// The rule sent (absent when none was available).
    pub rule_slope: Option<f64>,
    pub rule_intercept_w: Option<f64>,
    /// `fitted`, `previous_kept` or `unavailable`.
    pub rule_source: String,
    pub expected_cost_usd: f64,
    /// Service time of the request, ms.
    pub latency_ms: f64,
    /// When the bus's trip started, RFC 3339 as the bus sent it (absent in entries logged
    /// before the store's version 3).
    pub trip_start: Option<String>,
    /// What the trip had done when the bus asked (absent when the bus sent no progress).
    pub trip_progress: Option<TripProgressRecord>,
}

/// A trip's running counters as a plan request carried them (`ems_api::TripProgress`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TripProgressRecord {
    /// Seconds on the pure rule so far, s.
    pub fallback_s: f64,
    /// Plans refused so far, all reasons.
    pub rejected_plans: u64,
    /// Plans installed so far.
    pub plans_installed: u64,
    /// Cost so far as driven (aging + electric + penalty), USD.
    pub cost_usd: f64,
}

/// Which plan-log entries or trip reports to read, newest first.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordQuery {
    /// Only this bus's.
    pub bus_id: Option<String>,
    /// Only those from this time on (a plan's issue time, a trip report's arrival), ms.
    pub since_ms: Option<i64>,
    /// Most records returned.
    pub limit: u32,
}

/// One trip report, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TripRecord {
    pub bus_id: String,
    pub trip_id: String,
    pub received_at_ms: i64,
    pub route_id: String,
    pub trip_start: String,
    pub from_s: f64,
    pub to_s: f64,
    pub aging_usd: f64,
    pub electric_usd: f64,
    pub penalty_usd: f64,
    pub settled_usd: f64,
    pub fallback_s: f64,
    pub rejected_plans: u64,
    pub observed_plf: Option<f64>,
    /// The whole report as JSON (what tells a replay from a conflicting re-send).
    pub body: String,
}

/// The outcome of storing a trip report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TripInsert {
    /// Stored now.
    Created,
    /// The same report was stored before (a retry): nothing changed.
    Duplicate,
}

/// Rows removed by a prune.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PruneCounts {
    pub plans: u64,
    pub trips: u64,
    /// Superseded route and vehicle-type versions.
    pub old_versions: u64,
}

const PLAN_COLUMNS: &str = "plan_id, bus_id, issued_at_ms, route_id, route_version, vehicle_type, \
     vehicle_type_version, model_version, position_s, soc_bat, soc_sc, soh, predicted_plf, plf_used, \
     plf_source, rule_slope, rule_intercept_w, rule_source, expected_cost_usd, latency_ms, trip_start, \
     progress_fallback_s, progress_rejected_plans, progress_plans_installed, progress_cost_usd";

const TRIP_COLUMNS: &str = "bus_id, trip_id, received_at_ms, route_id, trip_start, from_s, to_s, \
     aging_usd, electric_usd, penalty_usd, settled_usd, fallback_s, rejected_plans, observed_plf, body";

fn plan_entry(row: &sqlx::any::AnyRow) -> Result<PlanLogEntry, sqlx::Error> {
    use sqlx::Row;
    Ok(PlanLogEntry {
        plan_id: row.try_get(0)?,
        bus_id: row.try_get(1)?,
        issued_at_ms: row.try_get(2)?,
        route_id: row.try_get(3)?,
        route_version: row.try_get::<i64, _>(4)? as u64,
        vehicle_type: row.try_get(5)?,
        vehicle_type_version: row.try_get::<i64, _>(6)? as u64,
        model_version: row.try_get::<i64, _>(7)? as u64,
        position_s: row.try_get(8)?,
        soc_bat: row.try_get(9)?,
        soc_sc: row.try_get(10)?,
        soh: row.try_get(11)?,
        predicted_plf: row.try_get(12)?,
        plf_used: row.try_get(13)?,
        plf_source: row.try_get(14)?,
        rule_slope: row.try_get(15)?,
        rule_intercept_w: row.try_get(16)?,
        rule_source: row.try_get(17)?,
        expected_cost_usd: row.try_get(18)?,
        latency_ms: row.try_get(19)?,
        trip_start: row.try_get(20)?,
        trip_progress: match (
            row.try_get::<Option<f64>, _>(21)?,
            row.try_get::<Option<i64>, _>(22)?,
            row.try_get::<Option<i64>, _>(23)?,
            row.try_get::<Option<f64>, _>(24)?,
        ) {
            (Some(fallback_s), Some(rejected), Some(installed), Some(cost_usd)) => {
                Some(TripProgressRecord {
                    fallback_s,
                    rejected_plans: rejected as u64,
                    plans_installed: installed as u64,
                    cost_usd,
                })
            }
            _ => None,
        },
    })
}

fn trip_record(row: &sqlx::any::AnyRow) -> Result<TripRecord, sqlx::Error> {
    use sqlx::Row;
    Ok(TripRecord {
        bus_id: row.try_get(0)?,
        trip_id: row.try_get(1)?,
        received_at_ms: row.try_get(2)?,
        route_id: row.try_get(3)?,
        trip_start: row.try_get(4)?,
        from_s: row.try_get(5)?,
        to_s: row.try_get(6)?,
        aging_usd: row.try_get(7)?,
        electric_usd: row.try_get(8)?,
        penalty_usd: row.try_get(9)?,
        settled_usd: row.try_get(10)?,
        fallback_s: row.try_get(11)?,
        rejected_plans: row.try_get::<i64, _>(12)? as u64,
        observed_plf: row.try_get(13)?,
        body: row.try_get(14)?,
    })
}

/// `WHERE` clauses of an optional bus and start time on columns `bus` and `time`, newest first.
fn filtered(
    base: &str,
    time: &str,
    bus_id: &Option<String>,
    since_ms: Option<i64>,
    limit: u32,
) -> Result<(String, AnyArguments), StoreError> {
    let mut sql = String::from(base);
    let mut args = AnyArguments::default();
    let mut clauses = Vec::new();
    let mut n = 0;
    let bind_err = |e: sqlx::error::BoxDynError| StoreError::Database(sqlx::Error::Encode(e));
    if let Some(bus) = bus_id {
        n += 1;
        clauses.push(format!("bus_id = ${n}"));
        args.add(bus.clone()).map_err(bind_err)?;
    }
    if let Some(since) = since_ms {
        n += 1;
        clauses.push(format!("{time} >= ${n}"));
        args.add(since).map_err(bind_err)?;
    }
    if !clauses.is_empty() {
        sql.push_str(" WHERE ");
        sql.push_str(&clauses.join(" AND "));
    }
    n += 1;
    sql.push_str(&format!(" ORDER BY {time} DESC LIMIT ${n}"));
    args.add(i64::from(limit)).map_err(bind_err)?;
    Ok((sql, args))
}

impl Store {
    /// Appends a batch of plan-log entries in one transaction (an entry already stored —
    /// same plan id — is skipped).
    pub async fn append_plans(&self, batch: &[PlanLogEntry]) -> Result<(), StoreError> {
        if batch.is_empty() {
            return Ok(());
        }
        let mut tx = self.begin_write().await?;
        for e in batch {
            sqlx::query(AssertSqlSafe(format!(
                "INSERT INTO plan_log ({PLAN_COLUMNS}) VALUES \
                 ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, $18, $19, $20, \
                 $21, $22, $23, $24, $25) \
                 ON CONFLICT (plan_id) DO NOTHING"
            )))
            .bind(&e.plan_id)
            .bind(&e.bus_id)
            .bind(e.issued_at_ms)
            .bind(&e.route_id)
            .bind(e.route_version as i64)
            .bind(&e.vehicle_type)
            .bind(e.vehicle_type_version as i64)
            .bind(e.model_version as i64)
            .bind(e.position_s)
            .bind(e.soc_bat)
            .bind(e.soc_sc)
            .bind(e.soh)
            .bind(e.predicted_plf)
            .bind(e.plf_used)
            .bind(&e.plf_source)
            .bind(e.rule_slope)
            .bind(e.rule_intercept_w)
            .bind(&e.rule_source)
            .bind(e.expected_cost_usd)
            .bind(e.latency_ms)
            .bind(&e.trip_start)
            .bind(e.trip_progress.map(|p| p.fallback_s))
            .bind(e.trip_progress.map(|p| p.rejected_plans as i64))
            .bind(e.trip_progress.map(|p| p.plans_installed as i64))
            .bind(e.trip_progress.map(|p| p.cost_usd))
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Plan-log entries matching `q`, newest first.
    pub async fn plans(&self, q: &RecordQuery) -> Result<Vec<PlanLogEntry>, StoreError> {
        let base = format!("SELECT {PLAN_COLUMNS} FROM plan_log");
        let (sql, args) = filtered(&base, "issued_at_ms", &q.bus_id, q.since_ms, q.limit)?;
        let rows = sqlx::query_with(AssertSqlSafe(sql), args)
            .fetch_all(&self.read)
            .await?;
        Ok(rows.iter().map(plan_entry).collect::<Result<_, _>>()?)
    }

    /// Stores a trip report once per (bus, trip id): a re-sent identical report is a
    /// [`TripInsert::Duplicate`], a re-sent different one a [`StoreError::Conflict`].
    pub async fn put_trip(&self, t: &TripRecord) -> Result<TripInsert, StoreError> {
        let inserted = sqlx::query(AssertSqlSafe(format!(
            "INSERT INTO trip_reports ({TRIP_COLUMNS}) VALUES \
             ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15) \
             ON CONFLICT (bus_id, trip_id) DO NOTHING"
        )))
        .bind(&t.bus_id)
        .bind(&t.trip_id)
        .bind(t.received_at_ms)
        .bind(&t.route_id)
        .bind(&t.trip_start)
        .bind(t.from_s)
        .bind(t.to_s)
        .bind(t.aging_usd)
        .bind(t.electric_usd)
        .bind(t.penalty_usd)
        .bind(t.settled_usd)
        .bind(t.fallback_s)
        .bind(t.rejected_plans as i64)
        .bind(t.observed_plf)
        .bind(&t.body)
        .execute(&self.write)
        .await?
        .rows_affected();
        if inserted == 1 {
            return Ok(TripInsert::Created);
        }
        let (body,): (String,) =
            sqlx::query_as("SELECT body FROM trip_reports WHERE bus_id = $1 AND trip_id = $2")
                .bind(&t.bus_id)
                .bind(&t.trip_id)
                .fetch_one(&self.write)
                .await?;
        if body == t.body {
            Ok(TripInsert::Duplicate)
        } else {
            Err(StoreError::Conflict(format!(
                "trip `{}` of bus `{}` was reported before with other content",
                crate::preview(&t.trip_id),
                crate::preview(&t.bus_id)
            )))
        }
    }

    /// Trip reports matching `q`, newest first.
    pub async fn trips(&self, q: &RecordQuery) -> Result<Vec<TripRecord>, StoreError> {
        let base = format!("SELECT {TRIP_COLUMNS} FROM trip_reports");
        let (sql, args) = filtered(&base, "received_at_ms", &q.bus_id, q.since_ms, q.limit)?;
        let rows = sqlx::query_with(AssertSqlSafe(sql), args)
            .fetch_all(&self.read)
            .await?;
        Ok(rows.iter().map(trip_record).collect::<Result<_, _>>()?)
    }

    /// Deletes plan-log entries and trip reports from before `cutoff_ms`, and route and
    /// vehicle-type versions from before it that a newer version has superseded (the newest
    /// version of each is always kept).
    pub async fn prune(&self, cutoff_ms: i64) -> Result<PruneCounts, StoreError> {
        let mut tx = self.begin_write().await?;
        let plans = sqlx::query("DELETE FROM plan_log WHERE issued_at_ms < $1")
            .bind(cutoff_ms)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        let trips = sqlx::query("DELETE FROM trip_reports WHERE received_at_ms < $1")
            .bind(cutoff_ms)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        let routes = sqlx::query(
            "DELETE FROM routes WHERE created_at_ms < $1 \
             AND version < (SELECT MAX(x.version) FROM routes x WHERE x.route_id = routes.route_id)",
        )
        .bind(cutoff_ms)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        let vehicles = sqlx::query(
            "DELETE FROM vehicle_types WHERE created_at_ms < $1 \
             AND version < (SELECT MAX(x.version) FROM vehicle_types x WHERE x.name = vehicle_types.name)",
        )
        .bind(cutoff_ms)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(PruneCounts {
            plans,
            trips,
            old_versions: routes + vehicles,
        })
    }
}
