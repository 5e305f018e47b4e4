-- radlab schema: the review queue of a label version (issue 15): the places
-- where a label is most likely wrong or missing, ranked by score, written
-- by the `review-queue` job (replaced whole on each computation).
CREATE TABLE review_queues (
    label_version_id INTEGER PRIMARY KEY REFERENCES label_versions(id) ON DELETE CASCADE,
    job_id INTEGER,
    computed_us INTEGER NOT NULL,
    scans INTEGER NOT NULL,
    items INTEGER NOT NULL
);

CREATE TABLE review_queue_items (
    id INTEGER PRIMARY KEY,
    label_version_id INTEGER NOT NULL REFERENCES review_queues(label_version_id) ON DELETE CASCADE,
    -- position in the ranking, 0 = most likely wrong
    rank INTEGER NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('radar_only', 'low_lidar_support', 'view_disagreement',
        'track_jump', 'doppler_conflict', 'prediction_conflict', 'lint')),
    timestamp_us INTEGER NOT NULL,
    x REAL NOT NULL,
    y REAL NOT NULL,
    score REAL NOT NULL CHECK (score >= 0.0 AND score <= 1.0),
    reason TEXT NOT NULL,
    box_id TEXT,
    -- the proposed box of a radar_only item (radlab-json box)
    box_json TEXT,
    UNIQUE (label_version_id, rank)
);
CREATE INDEX review_queue_items_kind ON review_queue_items(label_version_id, kind, rank);
