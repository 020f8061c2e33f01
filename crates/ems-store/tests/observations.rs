//! The observation tables' contract on both backends (`sqlite::NAME` always, `postgres::NAME`
//! with `EMS_TEST_DATABASE_URL`, as in `store.rs`): idempotent boardings, weather replaced
//! per date, bus loads per bus and hour.

use ems_store::scratch::ScratchDatabase;
use ems_store::{BoardingObservation, BusLoad, IngestCounts, Limits, Store, WeatherObservation};

fn row(date: &str, hour: u8, passengers: u32) -> BoardingObservation {
    BoardingObservation {
        line: 11,
        date: date.into(),
        hour,
        passengers,
    }
}

macro_rules! both_backends {
    ($($name:ident($db:ident) $body:block)*) => {
        mod sqlite {
            use super::*;
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let $db = ScratchDatabase::sqlite();
                    $body
                }
            )*
        }
        mod postgres {
            use super::*;
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                #[ignore = "needs EMS_TEST_DATABASE_URL"]
                async fn $name() {
                    let $db = ScratchDatabase::postgres().await;
                    $body
                }
            )*
        }
    };
}

both_backends! {
    boardings_are_idempotent_on_line_date_hour(db) {
        let store = Store::open(&db.url, Limits::default()).await.unwrap();
        let batch = vec![row("2014-12-08", 7, 4000), row("2014-12-08", 8, 4500)];
        let c = store.put_boardings(&batch, 1).await.unwrap();
        assert_eq!(c, IngestCounts { inserted: 2, replaced: 0, unchanged: 0 });
        let c = store.put_boardings(&batch, 2).await.unwrap();
        assert_eq!(c, IngestCounts { inserted: 0, replaced: 0, unchanged: 2 });
        let c = store.put_boardings(&[row("2014-12-08", 8, 4600)], 3).await.unwrap();
        assert_eq!(c, IngestCounts { inserted: 0, replaced: 1, unchanged: 0 });
        assert_eq!(store.count_boardings(Some(11)).await.unwrap(), 2);
        assert_eq!(store.count_boardings(Some(6)).await.unwrap(), 0);
        let stored = store.boardings(11).await.unwrap();
        assert_eq!(stored, vec![row("2014-12-08", 7, 4000), row("2014-12-08", 8, 4600)]);
    }

    weather_is_one_record_per_date(db) {
        let store = Store::open(&db.url, Limits::default()).await.unwrap();
        let w = |d: &str, t: &str| WeatherObservation { date: d.into(), weather: t.into() };
        store.put_weather(&[w("2014-12-08", "{\"a\":1}")], 1).await.unwrap();
        let c = store.put_weather(&[w("2014-12-08", "{\"a\":2}"), w("2014-12-09", "{}")], 2).await.unwrap();
        assert_eq!(c, IngestCounts { inserted: 1, replaced: 1, unchanged: 0 });
        assert_eq!(store.weather_records().await.unwrap(), vec![w("2014-12-08", "{\"a\":2}"), w("2014-12-09", "{}")]);
    }

    bus_loads_are_kept_per_bus_and_hour(db) {
        let store = Store::open(&db.url, Limits::default()).await.unwrap();
        let load = |plf: f64, source: &str| BusLoad {
            bus_id: "bus-1".into(),
            date: "2014-12-08".into(),
            hour: 8,
            source: source.into(),
            route_id: "r".into(),
            observed_plf: plf,
            received_at_ms: 5,
        };
        store.put_bus_load(&load(0.4, "poll")).await.unwrap();
        store.put_bus_load(&load(0.5, "poll")).await.unwrap();
        store.put_bus_load(&load(0.45, "trip")).await.unwrap();
        let stored = store.bus_loads(Some("bus-1"), 10).await.unwrap();
        assert_eq!(stored, vec![load(0.5, "poll"), load(0.45, "trip")]);
        assert!(store.bus_loads(Some("bus-2"), 10).await.unwrap().is_empty());
        assert_eq!(store.count_bus_loads().await.unwrap(), 2);
    }
}
