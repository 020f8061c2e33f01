-- Version 3: the trip a plan request belongs to and what that trip had done so far, so the
-- dashboard's fleet table shows each bus's current trip (read from the shared store, as the
-- rest of the table, by every replica). Same dialect rules as 0001: one ADD COLUMN per
-- statement (SQLite), nullable columns (entries logged before version 3, and requests from
-- clients that send no progress, have none).

-- `trip_start` of the request, RFC 3339 as the bus sent it.
ALTER TABLE plan_log ADD COLUMN trip_start TEXT;
-- `trip_progress` of the request: all four or none.
ALTER TABLE plan_log ADD COLUMN progress_fallback_s DOUBLE PRECISION;
ALTER TABLE plan_log ADD COLUMN progress_rejected_plans BIGINT;
ALTER TABLE plan_log ADD COLUMN progress_plans_installed BIGINT;
ALTER TABLE plan_log ADD COLUMN progress_cost_usd DOUBLE PRECISION;
