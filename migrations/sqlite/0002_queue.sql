-- radlab schema, version 2: job dependencies, label runs, staged label
-- versions, schedules and the new-detections trigger.

-- A version is written in chunks while 'building' (invisible to every read)
-- and becomes 'ready' in the transaction that records its job's success.
ALTER TABLE label_versions ADD COLUMN state TEXT NOT NULL DEFAULT 'ready'
    CHECK (state IN ('building', 'ready'));
CREATE INDEX label_versions_by_job ON label_versions (job_id);

-- One labelling run: a small DAG of jobs over one sequence.
CREATE TABLE label_runs (
    id              INTEGER PRIMARY KEY,
    sequence_id     INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    stages_json     TEXT    NOT NULL,
    params_json     TEXT    NOT NULL DEFAULT '{}',
    idempotency_key TEXT UNIQUE,
    -- The schedule (and fire) that enqueued it, if any.
    schedule_id     INTEGER,
    created_us      INTEGER NOT NULL
) STRICT;

ALTER TABLE jobs ADD COLUMN run_id INTEGER REFERENCES label_runs (id) ON DELETE SET NULL;
ALTER TABLE jobs ADD COLUMN cancel_requested_us INTEGER;
CREATE INDEX jobs_by_run ON jobs (run_id);

-- job_id starts only when every depends_on job succeeded; a dependency that
-- fails or is cancelled fails job_id with the reason.
CREATE TABLE job_dependencies (
    job_id     INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    depends_on INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    PRIMARY KEY (job_id, depends_on)
) STRICT, WITHOUT ROWID;
CREATE INDEX job_dependencies_reverse ON job_dependencies (depends_on, job_id);

-- Cron schedules (croner syntax, 5 or 6 fields, UTC) and / or "relabel
-- when a new detection set arrives" for a list of sequences.
CREATE TABLE schedules (
    id                INTEGER PRIMARY KEY,
    cron              TEXT,
    on_new_detections INTEGER NOT NULL DEFAULT 0 CHECK (on_new_detections IN (0, 1)),
    sequences_json    TEXT    NOT NULL,
    stages_json       TEXT    NOT NULL,
    params_json       TEXT    NOT NULL DEFAULT '{}',
    -- Fires strictly after this instant are still to come.
    cursor_us         INTEGER NOT NULL,
    -- detection_events with id > this one are still to handle.
    detections_cursor INTEGER NOT NULL DEFAULT 0,
    created_us        INTEGER NOT NULL,
    CHECK (cron IS NOT NULL OR on_new_detections = 1)
) STRICT;

-- One row per (schedule, fire): the primary key is what stops two workers
-- from firing the same occurrence twice. fire_key is 'cron:<fire_us>' or
-- 'detections:<event id>'.
CREATE TABLE schedule_fires (
    schedule_id INTEGER NOT NULL REFERENCES schedules (id) ON DELETE CASCADE,
    fire_key    TEXT    NOT NULL,
    fire_us     INTEGER NOT NULL,
    worker      TEXT    NOT NULL,
    runs_json   TEXT    NOT NULL DEFAULT '[]',
    created_us  INTEGER NOT NULL,
    PRIMARY KEY (schedule_id, fire_key)
) STRICT, WITHOUT ROWID;

-- A new detection set arrived for a sequence (filled by the trigger below).
CREATE TABLE detection_events (
    id               INTEGER PRIMARY KEY,
    sequence_id      INTEGER NOT NULL,
    detection_set_id INTEGER NOT NULL,
    created_us       INTEGER NOT NULL
) STRICT;

CREATE TRIGGER detection_sets_arrived AFTER INSERT ON detection_sets
BEGIN
    INSERT INTO detection_events (sequence_id, detection_set_id, created_us)
    VALUES (NEW.sequence_id, NEW.id, NEW.created_us);
END;
