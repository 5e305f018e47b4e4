-- radlab schema: stage outputs are reused when nothing they depend on changed.
--
-- A stage's output version records a fingerprint: the BLAKE3 of its job
-- kind, its resolved parameters (the stage config, defaults filled in), its
-- input versions and other inputs (detection sets), the sequence and the
-- code version. A stage whose fingerprint matches a ready version of the
-- sequence answers that version instead of computing a copy.
ALTER TABLE label_versions ADD COLUMN fingerprint TEXT COLLATE "C";
CREATE INDEX label_versions_by_fingerprint ON label_versions (sequence_id, fingerprint);
