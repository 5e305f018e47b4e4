-- Files that are slices of a container file: one message of an MCAP bag
-- (a radar scan, a lidar sweep) referenced in place by its position in the
-- bag. The slice's own `files` row (location = the bag's path) carries the
-- size and BLAKE3 of the payload that reading it yields (the PNG of a
-- CompressedImage, the Boreas .bin bytes of a PointCloud2), checked on every
-- read; the container's `files` row carries the bag's size and hash as
-- recorded at ingest (the size is checked on every read).
CREATE TABLE file_slices (
    file_id            BIGINT PRIMARY KEY REFERENCES files (id) ON DELETE CASCADE,
    container_id       BIGINT NOT NULL REFERENCES files (id),
    -- The chunk's records field in the bag (compressed bytes), when the
    -- message lies in a compressed chunk; NULL otherwise.
    chunk_offset       BIGINT,
    chunk_length       BIGINT,
    chunk_uncompressed BIGINT,
    compression        TEXT COLLATE "C"    NOT NULL CHECK (compression IN ('', 'zstd', 'lz4')),
    -- The message's data: an offset into the decompressed chunk records, or
    -- into the bag itself when chunk_offset is NULL.
    data_offset        BIGINT NOT NULL,
    data_length        BIGINT NOT NULL,
    -- How the message's data becomes the payload.
    payload            TEXT COLLATE "C"    NOT NULL CHECK (payload IN ('compressed-image-data', 'pointcloud2-boreas-bin')),
    CHECK ((chunk_offset IS NULL) = (compression = ''))
);
CREATE INDEX file_slices_by_container ON file_slices (container_id);
