-- The fleet service's store, version 1. One file for SQLite and PostgreSQL: only types and
-- statements both understand (TEXT, BIGINT, DOUBLE PRECISION, composite primary keys,
-- ON CONFLICT), no auto-increment (ids are chosen by the service), no BOOLEAN (SQLite has none),
-- timestamps as BIGINT milliseconds since the Unix epoch (UTC).

-- Every version of every route. A version is never rewritten; the newest one is served.
CREATE TABLE routes (
    route_id       TEXT             NOT NULL,
    version        BIGINT           NOT NULL,
    -- `builtin`, `file` (--routes-dir) or `api` (PUT /v1/routes/{id}).
    source         TEXT             NOT NULL,
    samples        BIGINT           NOT NULL,
    -- JSON arrays of the 1 Hz profile, m/s and rad.
    speed_mps      TEXT             NOT NULL,
    grade_rad      TEXT             NOT NULL,
    -- Stored size of the two arrays, bytes (what the size bound counts).
    bytes          BIGINT           NOT NULL,
    created_at_ms  BIGINT           NOT NULL,
    PRIMARY KEY (route_id, version)
);

-- Every version of every named vehicle type (hess_model::HessParams as JSON).
CREATE TABLE vehicle_types (
    name           TEXT             NOT NULL,
    version        BIGINT           NOT NULL,
    params         TEXT             NOT NULL,
    bytes          BIGINT           NOT NULL,
    created_at_ms  BIGINT           NOT NULL,
    PRIMARY KEY (name, version)
);

-- PLF models: the saved predictor (plf JSON), its training range and validation metrics.
CREATE TABLE plf_models (
    version        BIGINT           NOT NULL PRIMARY KEY,
    name           TEXT             NOT NULL,
    kind           TEXT             NOT NULL,
    line           BIGINT           NOT NULL,
    trained_from   TEXT             NOT NULL,
    trained_to     TEXT             NOT NULL,
    -- JSON object of validation figures, e.g. {"holdout_rmse_pp": 2.9, ...}.
    metrics        TEXT             NOT NULL,
    -- SHA-256 of `predictor`, hex: an identical model registered again keeps its version.
    content_sha256 TEXT             NOT NULL UNIQUE,
    predictor      TEXT             NOT NULL,
    created_at_ms  BIGINT           NOT NULL
);

-- Which model plans are made with: at most one row.
CREATE TABLE active_model (
    slot           BIGINT           NOT NULL PRIMARY KEY CHECK (slot = 1),
    version        BIGINT           NOT NULL REFERENCES plf_models (version),
    activated_at_ms BIGINT          NOT NULL
);

-- Plans issued (best-effort telemetry, written in batches off the request path).
CREATE TABLE plan_log (
    plan_id            TEXT             NOT NULL PRIMARY KEY,
    bus_id             TEXT             NOT NULL,
    issued_at_ms       BIGINT           NOT NULL,
    route_id           TEXT             NOT NULL,
    route_version      BIGINT           NOT NULL,
    vehicle_type       TEXT             NOT NULL,
    vehicle_type_version BIGINT         NOT NULL,
    model_version      BIGINT           NOT NULL,
    -- The state the bus sent.
    position_s         DOUBLE PRECISION NOT NULL,
    soc_bat            DOUBLE PRECISION NOT NULL,
    soc_sc             DOUBLE PRECISION NOT NULL,
    soh                DOUBLE PRECISION NOT NULL,
    predicted_plf      DOUBLE PRECISION NOT NULL,
    plf_used           DOUBLE PRECISION NOT NULL,
    plf_source         TEXT             NOT NULL,
    -- NULL when no rule was available.
    rule_slope         DOUBLE PRECISION,
    rule_intercept_w   DOUBLE PRECISION,
    rule_source        TEXT             NOT NULL,
    expected_cost_usd  DOUBLE PRECISION NOT NULL,
    latency_ms         DOUBLE PRECISION NOT NULL
);
CREATE INDEX plan_log_by_time ON plan_log (issued_at_ms);
CREATE INDEX plan_log_by_bus ON plan_log (bus_id, issued_at_ms);

-- Trip reports, one per (bus, trip): a re-sent report is recognised, never doubled.
CREATE TABLE trip_reports (
    bus_id             TEXT             NOT NULL,
    trip_id            TEXT             NOT NULL,
    received_at_ms     BIGINT           NOT NULL,
    route_id           TEXT             NOT NULL,
    trip_start         TEXT             NOT NULL,
    from_s             DOUBLE PRECISION NOT NULL,
    to_s               DOUBLE PRECISION NOT NULL,
    aging_usd          DOUBLE PRECISION NOT NULL,
    electric_usd       DOUBLE PRECISION NOT NULL,
    penalty_usd        DOUBLE PRECISION NOT NULL,
    settled_usd        DOUBLE PRECISION NOT NULL,
    fallback_s         DOUBLE PRECISION NOT NULL,
    rejected_plans     BIGINT           NOT NULL,
    observed_plf       DOUBLE PRECISION,
    -- The whole report as the service parsed it (JSON), to tell a replay from a conflict.
    body               TEXT             NOT NULL,
    PRIMARY KEY (bus_id, trip_id)
);
CREATE INDEX trip_reports_by_time ON trip_reports (received_at_ms);
