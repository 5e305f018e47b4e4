-- radlab schema: drafts, scan edits with optimistic concurrency, review
-- states and comments (issue 14).
--
-- A draft is a label version (same kind and frame as its parent, which is
-- a published version) that stores only its edits: `draft_boxes` overlays
-- the parent's boxes by `box_id`. Publishing writes the resolved boxes
-- into `label_boxes` of the draft's own id (so every reader of published
-- versions works unchanged) and makes the version immutable.

ALTER TABLE label_versions ADD COLUMN edit_state TEXT NOT NULL DEFAULT 'published'
    CHECK (edit_state IN ('draft', 'published'));
ALTER TABLE label_versions ADD COLUMN published_us INTEGER;
ALTER TABLE label_versions ADD COLUMN published_by INTEGER REFERENCES users (id) ON DELETE SET NULL;

-- A box's stable id within a version lineage (NULL: pipeline output, whose
-- id is derived as '<frame_timestamp_us>.<ordinal>'), and the keyframe mark.
ALTER TABLE label_boxes ADD COLUMN box_id TEXT;
ALTER TABLE label_boxes ADD COLUMN keyframe INTEGER CHECK (keyframe IN (0, 1));

-- One row per edit: a PATCH, an interpolation or split/merge per scan, an
-- undo. `before_json` / `after_json` hold every touched box's state
-- (`[{"box_id", "box": {...} | null}]`) so any edit can be undone.
CREATE TABLE draft_edits (
    id                 INTEGER PRIMARY KEY,
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    user_id            INTEGER REFERENCES users (id) ON DELETE SET NULL,
    user_name          TEXT    NOT NULL,
    created_us         INTEGER NOT NULL,
    action             TEXT    NOT NULL CHECK (action IN ('patch', 'interpolate', 'split', 'merge', 'undo')),
    ops_json           TEXT    NOT NULL,
    before_json        TEXT    NOT NULL,
    after_json         TEXT    NOT NULL,
    undoes             INTEGER REFERENCES draft_edits (id),
    undone_by          INTEGER REFERENCES draft_edits (id)
) STRICT;
CREATE INDEX draft_edits_by_version ON draft_edits (label_version_id, id);

-- The draft's overlay: the current state of every box it touched.
-- `box_json` NULL = deleted. `parent_ordinal` orders a box as in the
-- parent; added boxes (NULL) follow in the order they were added (`seq`).
CREATE TABLE draft_boxes (
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    box_id             TEXT    NOT NULL,
    track_id           TEXT,
    box_json           TEXT,
    parent_ordinal     INTEGER,
    seq                INTEGER NOT NULL,
    PRIMARY KEY (label_version_id, frame_timestamp_us, box_id)
) STRICT, WITHOUT ROWID;
CREATE INDEX draft_boxes_by_track ON draft_boxes (label_version_id, track_id);

-- Revision of each edited scan of a draft: the ETag. No row = revision 0.
CREATE TABLE draft_scan_revisions (
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    revision           INTEGER NOT NULL,
    PRIMARY KEY (label_version_id, frame_timestamp_us)
) STRICT, WITHOUT ROWID;

-- Review states per (version, scan) and per (version, track). No row =
-- unreviewed.
CREATE TABLE scan_reviews (
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    state              TEXT    NOT NULL CHECK (state IN ('accepted', 'rejected', 'needs_fix')),
    user_id            INTEGER REFERENCES users (id) ON DELETE SET NULL,
    user_name          TEXT    NOT NULL,
    updated_us         INTEGER NOT NULL,
    comment            TEXT,
    PRIMARY KEY (label_version_id, frame_timestamp_us)
) STRICT, WITHOUT ROWID;

CREATE TABLE track_reviews (
    label_version_id INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    track_id         TEXT    NOT NULL,
    state            TEXT    NOT NULL CHECK (state IN ('accepted', 'rejected', 'needs_fix')),
    user_id          INTEGER REFERENCES users (id) ON DELETE SET NULL,
    user_name        TEXT    NOT NULL,
    updated_us       INTEGER NOT NULL,
    comment          TEXT,
    PRIMARY KEY (label_version_id, track_id)
) STRICT, WITHOUT ROWID;

-- Comments anchored to a scan and a point (radar frame of that scan, or the
-- lidar frame for lidar versions), optionally to a box.
CREATE TABLE review_comments (
    id                 INTEGER PRIMARY KEY,
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    x                  REAL    NOT NULL,
    y                  REAL    NOT NULL,
    box_id             TEXT,
    text               TEXT    NOT NULL CHECK (length(text) BETWEEN 1 AND 4000),
    user_id            INTEGER REFERENCES users (id) ON DELETE SET NULL,
    user_name          TEXT    NOT NULL,
    created_us         INTEGER NOT NULL
) STRICT;
CREATE INDEX review_comments_by_scan ON review_comments (label_version_id, frame_timestamp_us);
