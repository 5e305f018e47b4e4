-- radlab schema: users, API tokens and the author of every write.
--
-- Roles, each including the ones before it: viewer (read, export),
-- annotator (drafts, edits), reviewer (review states, publishing),
-- admin (ingest, jobs, runs, imports, schedules, users).
CREATE TABLE users (
    id         INTEGER PRIMARY KEY,
    name       TEXT    NOT NULL UNIQUE CHECK (length(name) BETWEEN 1 AND 64),
    role       TEXT    NOT NULL CHECK (role IN ('viewer', 'annotator', 'reviewer', 'admin')),
    created_us INTEGER NOT NULL
) STRICT;

-- An API token is `rl_<public_id>_<secret>`; only the SHA-256 of the whole
-- token is stored, found by its public id. A read-only token acts as a
-- viewer whatever its user's role. last_used_us is refreshed at most once
-- a minute.
CREATE TABLE api_tokens (
    id           INTEGER PRIMARY KEY,
    public_id    TEXT    NOT NULL UNIQUE,
    user_id      INTEGER NOT NULL REFERENCES users (id) ON DELETE CASCADE,
    sha256       BLOB    NOT NULL CHECK (length(sha256) = 32),
    read_only    INTEGER NOT NULL DEFAULT 0 CHECK (read_only IN (0, 1)),
    created_us   INTEGER NOT NULL,
    expires_us   INTEGER,
    revoked_us   INTEGER,
    last_used_us INTEGER
) STRICT;
CREATE INDEX api_tokens_by_user ON api_tokens (user_id);

-- Who made it. NULL: made before users existed, or by the command line /
-- the simulator without a user.
ALTER TABLE label_versions ADD COLUMN created_by INTEGER REFERENCES users (id) ON DELETE SET NULL;
ALTER TABLE jobs ADD COLUMN created_by INTEGER REFERENCES users (id) ON DELETE SET NULL;
ALTER TABLE schedules ADD COLUMN created_by INTEGER REFERENCES users (id) ON DELETE SET NULL;
ALTER TABLE label_runs ADD COLUMN created_by INTEGER REFERENCES users (id) ON DELETE SET NULL;
ALTER TABLE detection_sets ADD COLUMN created_by INTEGER REFERENCES users (id) ON DELETE SET NULL;

-- Authorship flows down what a write sets off: a schedule's fires make runs
-- on its author's behalf, a run's jobs are its author's, and a job's output
-- version is the job's author's.
CREATE TRIGGER label_runs_author_from_schedule AFTER INSERT ON label_runs
WHEN NEW.created_by IS NULL AND NEW.schedule_id IS NOT NULL
BEGIN
    UPDATE label_runs SET created_by = (SELECT created_by FROM schedules WHERE id = NEW.schedule_id)
    WHERE id = NEW.id;
END;

CREATE TRIGGER jobs_author_from_run AFTER INSERT ON jobs
WHEN NEW.created_by IS NULL AND NEW.run_id IS NOT NULL
BEGIN
    UPDATE jobs SET created_by = (SELECT created_by FROM label_runs WHERE id = NEW.run_id)
    WHERE id = NEW.id;
END;

-- A run's author is recorded after its jobs were inserted (same request):
-- hand it down to them.
CREATE TRIGGER label_runs_author_to_jobs AFTER UPDATE OF created_by ON label_runs
WHEN NEW.created_by IS NOT NULL
BEGIN
    UPDATE jobs SET created_by = NEW.created_by WHERE run_id = NEW.id AND created_by IS NULL;
END;

CREATE TRIGGER label_versions_author_from_job AFTER INSERT ON label_versions
WHEN NEW.created_by IS NULL AND NEW.job_id IS NOT NULL
BEGIN
    UPDATE label_versions SET created_by = (SELECT created_by FROM jobs WHERE id = NEW.job_id)
    WHERE id = NEW.id;
END;
