-- Radar ego velocity per scan, estimated from the scan's Doppler (the
-- `ego-doppler` job). One row per radar scan; a rerun replaces a sequence's
-- rows in one transaction. vx_mps/vy_mps are NULL when the estimator
-- rejected the scan (too few RANSAC inliers). Radar frame: x forward, y right.
CREATE TABLE radar_ego_velocities (
    radar_scan_id  BIGINT PRIMARY KEY REFERENCES radar_scans (id) ON DELETE CASCADE,
    sequence_id    BIGINT NOT NULL REFERENCES sequences (id) ON DELETE CASCADE,
    timestamp_us   BIGINT NOT NULL,
    vx_mps         DOUBLE PRECISION,
    vy_mps         DOUBLE PRECISION,
    inliers        BIGINT NOT NULL,
    measurements   BIGINT NOT NULL,
    method         TEXT COLLATE "C"    NOT NULL,
    job_id         BIGINT,
    created_us     BIGINT NOT NULL,
    CHECK ((vx_mps IS NULL) = (vy_mps IS NULL))
);
CREATE INDEX radar_ego_velocities_by_sequence ON radar_ego_velocities (sequence_id, timestamp_us);
