-- A published model names the run that learned it, for PostgreSQL (see
-- ../20261225000002_published_run.sql).

ALTER TABLE models ADD COLUMN run_id BIGINT REFERENCES runs (id);
CREATE UNIQUE INDEX models_by_run ON models (run_id);
