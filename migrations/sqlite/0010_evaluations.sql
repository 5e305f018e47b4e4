-- Evaluations: a predictions version scored against a reference version.
-- Written by the `evaluate` job; one row per job (a retried job rewrites
-- nothing: INSERT OR IGNORE on job_id).
CREATE TABLE evaluations (
    id                  INTEGER PRIMARY KEY,
    job_id              INTEGER NOT NULL UNIQUE REFERENCES jobs (id) ON DELETE CASCADE,
    reference_version   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    predictions_version INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    kind                TEXT    NOT NULL CHECK (kind IN ('detection', 'tracking', 'both')),
    metrics_json        TEXT    NOT NULL,
    created_us          INTEGER NOT NULL
) STRICT;
CREATE INDEX evaluations_by_reference ON evaluations (reference_version);
CREATE INDEX evaluations_by_predictions ON evaluations (predictions_version);
