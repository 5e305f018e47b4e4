-- radlab schema: the per-vehicle Doppler estimator's uncertainty, stored
-- beside its estimate: the standard deviation of v_long, m/s, from the
-- spread of the pair solutions (null where the estimator gives none).
ALTER TABLE label_boxes ADD COLUMN doppler_v_long_std DOUBLE PRECISION;
