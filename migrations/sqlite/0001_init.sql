-- radlab schema, version 1 (SQLite). Append-only: applied migrations are
-- checksummed by sqlx and must never be edited; add a new file instead.
--
-- Conventions: times are integer microseconds since the Unix epoch (*_us);
-- lengths in metres, angles in radians; every table is STRICT so a wrong
-- type is an error, not a silent coercion.

-- One drive.
CREATE TABLE sequences (
    id               INTEGER PRIMARY KEY,
    name             TEXT    NOT NULL UNIQUE,
    -- Canonical absolute path of the ingested directory: ingesting the same
    -- directory again finds this row instead of making a copy.
    root_path        TEXT    NOT NULL UNIQUE,
    copied           INTEGER NOT NULL CHECK (copied IN (0, 1)),
    start_us         INTEGER,
    end_us           INTEGER,
    -- T_applanix_lidar, T_radar_lidar (4x4 row-major) and the misc scalars.
    calibration_json TEXT    NOT NULL,
    created_us       INTEGER NOT NULL
) STRICT;

-- Every file radlab uses, referenced in place (location = absolute path) or
-- copied into the blob store (location = blob key). The size and BLAKE3 hash
-- are checked before each use: a file that changed since ingest is refused.
CREATE TABLE files (
    id          INTEGER PRIMARY KEY,
    sequence_id INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    rel_path    TEXT    NOT NULL,
    storage     TEXT    NOT NULL CHECK (storage IN ('in-place', 'blob')),
    location    TEXT    NOT NULL,
    size_bytes  INTEGER NOT NULL,
    blake3      TEXT    NOT NULL,
    UNIQUE (sequence_id, rel_path)
) STRICT;

-- GNSS-INS poses per sensor, as in applanix/<sensor>_poses.csv:
-- T_enu_sensor as position + unit quaternion, the ENU velocity and the
-- sensor-frame angular velocity.
CREATE TABLE poses (
    sequence_id INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    sensor      TEXT    NOT NULL,
    t_us        INTEGER NOT NULL,
    x_m REAL NOT NULL, y_m REAL NOT NULL, z_m REAL NOT NULL,
    qw REAL NOT NULL, qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL,
    vx_enu_mps REAL NOT NULL, vy_enu_mps REAL NOT NULL, vz_enu_mps REAL NOT NULL,
    wx_radps REAL NOT NULL, wy_radps REAL NOT NULL, wz_radps REAL NOT NULL,
    PRIMARY KEY (sequence_id, sensor, t_us)
) STRICT, WITHOUT ROWID;

-- One polar radar scan (one PNG). Per-azimuth timestamps and chirp flags
-- stay in the blob; the row time span is kept for range queries.
CREATE TABLE radar_scans (
    id            INTEGER PRIMARY KEY,
    sequence_id   INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    idx           INTEGER NOT NULL,
    timestamp_us  INTEGER NOT NULL,
    file_id       INTEGER NOT NULL REFERENCES files (id),
    num_azimuths  INTEGER NOT NULL,
    num_bins      INTEGER NOT NULL,
    resolution_m  REAL    NOT NULL,
    first_row_us  INTEGER NOT NULL,
    last_row_us   INTEGER NOT NULL,
    UNIQUE (sequence_id, idx),
    UNIQUE (sequence_id, timestamp_us)
) STRICT;

-- One lidar sweep (one .bin file).
CREATE TABLE lidar_frames (
    id           INTEGER PRIMARY KEY,
    sequence_id  INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    idx          INTEGER NOT NULL,
    timestamp_us INTEGER NOT NULL,
    file_id      INTEGER NOT NULL REFERENCES files (id),
    num_points   INTEGER NOT NULL,
    UNIQUE (sequence_id, idx),
    UNIQUE (sequence_id, timestamp_us)
) STRICT;

-- One detector view's boxes for a sequence (lidar frame, Boreas convention).
CREATE TABLE detection_sets (
    id          INTEGER PRIMARY KEY,
    sequence_id INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    view        TEXT    NOT NULL,
    num_boxes   INTEGER NOT NULL,
    created_us  INTEGER NOT NULL,
    UNIQUE (sequence_id, view)
) STRICT;

CREATE TABLE detections (
    detection_set_id   INTEGER NOT NULL REFERENCES detection_sets (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    class      TEXT NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
    l REAL NOT NULL, w REAL NOT NULL, h REAL NOT NULL,
    yaw        REAL NOT NULL,
    score      REAL NOT NULL,
    num_points INTEGER
) STRICT;
CREATE INDEX detections_by_frame ON detections (detection_set_id, frame_timestamp_us);

-- Immutable sets of boxes. Nothing updates a version's boxes after the
-- transaction that created it; a change is a new child version.
CREATE TABLE label_versions (
    id           INTEGER PRIMARY KEY,
    sequence_id  INTEGER NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    kind         TEXT    NOT NULL CHECK (kind IN ('lidar-reference', 'lidar-fused', 'lidar-tracks',
                                                  'lidar-refined', 'radar', 'radar-tracks', 'manual',
                                                  'predictions')),
    frame        TEXT    NOT NULL CHECK (frame IN ('radar', 'lidar')),
    parents_json TEXT    NOT NULL DEFAULT '[]',
    job_id       INTEGER,
    params_json  TEXT    NOT NULL DEFAULT '{}',
    code_version TEXT    NOT NULL,
    creator      TEXT    NOT NULL,
    created_us   INTEGER NOT NULL,
    stats_json   TEXT    NOT NULL DEFAULT '{}'
) STRICT;
CREATE INDEX label_versions_by_sequence ON label_versions (sequence_id, id);

-- The scans / frames a version covers (a scan may have no boxes), with the
-- radar ego velocity used or estimated for it.
CREATE TABLE label_scans (
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    ego_vx_mps REAL,
    ego_vy_mps REAL,
    PRIMARY KEY (label_version_id, frame_timestamp_us)
) STRICT, WITHOUT ROWID;

-- Boxes of a label version, keyed by the scan / frame file timestamp.
CREATE TABLE label_boxes (
    label_version_id   INTEGER NOT NULL REFERENCES label_versions (id) ON DELETE CASCADE,
    frame_timestamp_us INTEGER NOT NULL,
    ordinal            INTEGER NOT NULL,
    track_id   TEXT,
    class      TEXT NOT NULL,
    x REAL NOT NULL, y REAL NOT NULL, z REAL,
    yaw REAL NOT NULL,
    l REAL NOT NULL, w REAL NOT NULL, h REAL,
    vx REAL, vy REAL,
    score      REAL,
    t_us       INTEGER,
    doppler_v_long      REAL,
    doppler_pairs_used  INTEGER,
    doppler_pairs_total INTEGER,
    source     TEXT,
    num_points INTEGER,
    PRIMARY KEY (label_version_id, frame_timestamp_us, ordinal)
) STRICT, WITHOUT ROWID;
CREATE INDEX label_boxes_by_track ON label_boxes (label_version_id, track_id);

-- Durable job queue. A worker claims a row with one atomic UPDATE ... RETURNING
-- and holds a lease it renews; an expired lease makes the job claimable again.
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY,
    kind             TEXT    NOT NULL,
    sequence_id      INTEGER REFERENCES sequences (id) ON DELETE SET NULL,
    params_json      TEXT    NOT NULL DEFAULT '{}',
    status           TEXT    NOT NULL CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    priority         INTEGER NOT NULL DEFAULT 0,
    attempts         INTEGER NOT NULL DEFAULT 0,
    max_attempts     INTEGER NOT NULL DEFAULT 3,
    run_after_us     INTEGER NOT NULL,
    lease_owner      TEXT,
    lease_expires_us INTEGER,
    heartbeat_us     INTEGER,
    progress         REAL    NOT NULL DEFAULT 0,
    message          TEXT    NOT NULL DEFAULT '',
    result_json      TEXT,
    error            TEXT,
    idempotency_key  TEXT UNIQUE,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    created_us       INTEGER NOT NULL,
    started_us       INTEGER,
    finished_us      INTEGER
) STRICT;
CREATE INDEX jobs_claimable ON jobs (status, priority DESC, run_after_us, id);
