-- Version 2: what comes back from the fleet and the operator (the vehicle-to-cloud loop).
-- Same dialect rules as 0001: types and statements SQLite and PostgreSQL both accept.

-- Hourly boardings per line as an operator's counting or fare system exports them: one row
-- per (line, date, hour); a re-sent row replaces the stored count, it never doubles.
CREATE TABLE observed_boardings (
    line           BIGINT           NOT NULL,
    -- Local date, YYYY-MM-DD; the row covers hour:00..hour:59.
    date           TEXT             NOT NULL,
    hour           BIGINT           NOT NULL,
    passengers     BIGINT           NOT NULL,
    received_at_ms BIGINT           NOT NULL,
    PRIMARY KEY (line, date, hour)
);

-- The daily weather record (or forecast) of a date, JSON validated by the service.
CREATE TABLE observed_weather (
    date           TEXT             NOT NULL PRIMARY KEY,
    weather        TEXT             NOT NULL,
    received_at_ms BIGINT           NOT NULL
);

-- The load a bus measured: its `observed_plf` at a plan poll or in a trip report, per bus and
-- local hour (the latest report of an hour replaces an earlier one from the same source).
CREATE TABLE bus_loads (
    bus_id         TEXT             NOT NULL,
    date           TEXT             NOT NULL,
    hour           BIGINT           NOT NULL,
    -- `poll` (a plan request) or `trip` (a trip report).
    source         TEXT             NOT NULL,
    route_id       TEXT             NOT NULL,
    observed_plf   DOUBLE PRECISION NOT NULL,
    received_at_ms BIGINT           NOT NULL,
    PRIMARY KEY (bus_id, date, hour, source)
);
CREATE INDEX bus_loads_by_time ON bus_loads (received_at_ms);
